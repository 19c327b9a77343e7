"""A :class:`~server.store.RunStore` over the dashboard's ingestion API: a worker with no path to its disk.

Every request carries the attempt's run token (``Authorization: Bearer <run id>.<attempt>.<secret>``,
issued by the dispatcher; only its hash is on the dashboard). Batches are numbered (``seq``) and a
batch is retried, unchanged, until the dashboard acknowledges it, so a retry after a lost reply is
stored once. Transport errors and 5xx/408/429 are retried with exponential backoff (0.2 s → 5 s)
for ``give_up_s`` seconds; then, or at once on a refusal (401/403/409/413/422), the store raises
:class:`~server.jobs.sink.ReportError` and the run fails with that message.

The run folder is mirrored: :meth:`prepare_sync` / :meth:`finish_sync` (called by the sink's flush)
upload every file that changed since its last upload — checkpoint, fitted models, reconstructions,
``final.json``, the log (at most every ``log_every_s``) — streamed, never read whole into memory. A
file is opened *before* the flush takes the reports waiting, so the dashboard holds a checkpoint only
once every point reported before it was written there. :meth:`fetch_files` downloads the folder for
a resume on another machine.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any
from urllib.parse import quote

import httpx

from server.jobs.sink import ReportError
from server.models import IngestBatch, IngestReply, RunFile, RunStart
from server.store import ArtifactRow, Batch, run_files

log = logging.getLogger(__name__)
logging.getLogger("httpx").setLevel(logging.WARNING)  # one INFO line per request would drown run.log

RETRIED = frozenset({408, 429, 500, 502, 503, 504})
CHUNK = 1 << 20
LOG_NAME = "run.log"


class HTTPStore:
    """One run's reports to ``dashboard_url`` (``http://host:8000``) with the attempt's run token."""

    def __init__(
        self,
        dashboard_url: str,
        run_id: int,
        token: str,
        run_dir: Path,
        *,
        give_up_s: float = 60.0,
        timeout_s: float = 30.0,
        log_every_s: float = 5.0,
    ) -> None:
        self.url, self.run_id, self.run_dir = dashboard_url.rstrip("/"), run_id, Path(run_dir)
        self.give_up_s, self.log_every_s = give_up_s, log_every_s
        self.client = httpx.Client(base_url=f"{self.url}/api/ingest/runs/{run_id}", timeout=timeout_s,
                                   headers={"Authorization": f"Bearer {token}"})  # fmt: skip
        self.seq = 0
        self.retries = 0  # requests that had to be sent again (the dashboard away, a 5xx)
        self._synced: dict[str, tuple[int, int]] = {}  # name → (mtime_ns, size) last uploaded
        self._log_synced_at = 0.0

    # --- requests ---------------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """Send, retrying while the dashboard is away; raise ReportError on a refusal or when it stays away."""
        content = kwargs.pop("content_factory", None)
        deadline = time.monotonic() + self.give_up_s
        delay = 0.2
        while True:
            try:
                if content is not None:
                    kwargs["content"] = content()
                r = self.client.request(method, path, **kwargs)
            except httpx.TransportError as e:
                why = f"{type(e).__name__}: {e}"
            else:
                if r.is_success:
                    return r
                if r.status_code not in RETRIED:
                    try:
                        detail = r.json().get("detail")
                    except ValueError:
                        detail = r.text[:300]
                    raise ReportError(
                        f"the dashboard refused {method} {path or '/'} of run {self.run_id}: "
                        f"HTTP {r.status_code}: {str(detail)[:1000]}"
                    )
                why = f"HTTP {r.status_code}"
            if time.monotonic() + delay > deadline:
                raise ReportError(
                    f"the dashboard at {self.url} was unreachable for {self.give_up_s:.0f} s (last: {why}); "
                    f"run {self.run_id} cannot report and stops"
                )
            self.retries += 1
            log.warning("run %d: dashboard unreachable (%s); retrying in %.1f s", self.run_id, why, delay)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)

    # --- RunStore ---------------------------------------------------------------------------------
    def start(self) -> RunStart:
        start = RunStart.model_validate(self._request("GET", "/start").json())
        self.seq = start.ingest_seq
        return start

    def fetch_files(self, run_dir: Path) -> list[str]:
        names = [RunFile.model_validate(f).name for f in self._request("GET", "/files").json()]
        for name in names:
            dest = run_dir / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            part = dest.with_name(dest.name + ".part")
            deadline = time.monotonic() + self.give_up_s
            while True:
                try:
                    with self.client.stream("GET", f"/files/{quote(name)}") as r:
                        if not r.is_success:
                            raise ReportError(
                                f"run {self.run_id}: download of {name!r} refused: HTTP {r.status_code}"
                            )
                        with open(part, "wb") as f:
                            for block in r.iter_bytes(CHUNK):
                                f.write(block)
                    break
                except httpx.TransportError as e:
                    if time.monotonic() > deadline:
                        raise ReportError(f"run {self.run_id}: download of {name!r} failed: {e}") from None
                    time.sleep(1.0)
            if name == LOG_NAME and dest.exists():
                # this worker already logs into run.log (its fds append to it): put the earlier
                # attempts' log before what it wrote so far, in the same file
                with open(dest, "r+b") as f:
                    mine = f.read()
                    f.seek(0)
                    f.truncate()
                    f.write(part.read_bytes() + mine)
                part.unlink()
            else:
                os.replace(part, dest)
            st = dest.stat()
            self._synced[name] = (st.st_mtime_ns, st.st_size)
        return names

    def _send(self, body: IngestBatch) -> IngestReply:
        """Send one numbered batch until acknowledged. Anything else is fatal (ReportError): a batch
        put back and merged with newer reports would reuse a seq the dashboard may have stored."""
        try:
            r = self._request("POST", "/batch", content=body.model_dump_json(),
                              headers={"content-type": "application/json"})  # fmt: skip
            reply = IngestReply.model_validate(r.json())
        except ReportError:
            raise
        except Exception as e:
            raise ReportError(
                f"run {self.run_id}: batch {body.seq} not acknowledged: {type(e).__name__}: {e}"
            ) from e
        self.seq = body.seq
        return reply

    def resume(self, after: int, keep_fits_upto: int | None = None) -> int:
        body = IngestBatch(seq=self.seq + 1, resume_after=after, resume_keep_fits_upto=keep_fits_upto)
        return self._send(body).dropped

    def write(self, batch: Batch) -> bool:
        body = IngestBatch(
            seq=self.seq + 1,
            metrics=[tuple(p) for p in batch.metrics],  # type: ignore[misc]  # pydantic validates the tuples
            episodes=batch.episodes, progress=batch.progress,
            artifacts=[{"name": a.name, "size": a.size, "sha256": a.sha256} for a in batch.artifacts],  # type: ignore[misc]  # dicts, validated into ArtifactIn
            replace_upto=batch.replace_upto,
        )  # fmt: skip
        return self._send(body).cancel_requested

    def _upload(self, name: str, f: IO[bytes]) -> dict[str, Any]:
        start = f.tell()

        def chunks() -> Iterator[bytes]:
            f.seek(start)
            while block := f.read(CHUNK):
                yield block

        return self._request("PUT", f"/files/{quote(name)}", content_factory=chunks).json()

    def put_file(self, name: str, path: Path) -> ArtifactRow:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            got = self._upload(name, f)
        self._synced[name] = (st.st_mtime_ns, st.st_size)
        return ArtifactRow(name, name, int(got["size"]), str(got["sha256"]))

    def finish(self, *, final: dict[str, float] | None = None, error: str | None = None) -> None:
        self.sync_log()
        body: dict[str, Any] = {"status": "failed" if error is not None else "succeeded", "error": error}
        if final is not None:
            body["final"] = {k: (float(v) if v == v and abs(float(v)) != float("inf") else None)
                             for k, v in final.items()}  # fmt: skip
        self._request("POST", "/finish", json=body)

    def close(self) -> None:
        self.client.close()

    # --- the run folder, mirrored -----------------------------------------------------------------
    def prepare_sync(self, force_log: bool = False) -> list[tuple[str, IO[bytes], tuple[int, int]]]:
        """Open every file of the run folder changed since its last upload (the log at most every
        ``log_every_s``, or when ``force_log``)."""
        out: list[tuple[str, IO[bytes], tuple[int, int]]] = []
        now = time.monotonic()
        for name, path in run_files(self.run_dir):
            if name == LOG_NAME and not force_log and now - self._log_synced_at < self.log_every_s:
                continue
            try:
                f = open(path, "rb")
            except OSError:
                continue
            st = os.fstat(f.fileno())
            stamp = (st.st_mtime_ns, st.st_size)
            if self._synced.get(name) == stamp:
                f.close()
                continue
            out.append((name, f, stamp))
        return out

    def finish_sync(self, prepared: list[tuple[str, IO[bytes], tuple[int, int]]]) -> None:
        try:
            for name, f, stamp in prepared:
                self._upload(name, f)
                self._synced[name] = stamp
                if name == LOG_NAME:
                    self._log_synced_at = time.monotonic()
        finally:
            self.discard_sync(prepared)

    def discard_sync(self, prepared: list[tuple[str, IO[bytes], tuple[int, int]]]) -> None:
        for _name, f, _stamp in prepared:
            f.close()

    def sync_log(self) -> None:
        """Upload the log now if it changed (before the outcome, so a failure's log is there)."""
        prepared = self.prepare_sync(force_log=True)
        self.discard_sync([p for p in prepared if p[0] != LOG_NAME])
        self.finish_sync([p for p in prepared if p[0] == LOG_NAME])
