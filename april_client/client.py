"""The HTTP client: one :class:`Client` per dashboard, typed by the server's own pydantic models.

Every answer is parsed into the model the route declares (``server.models.RunPublic``,
``server.compare.CompareTable``, …), so a change of the API shows here as a validation error, not as a
silently missing column. Errors carry the server's message: :class:`InvalidRequest` (422) names each
field and its reason, :class:`AuthError` (401) says the token is missing or wrong and where it is read.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import httpx
from pydantic import BaseModel, TypeAdapter

from april.config import RunConfig, _merge, _set_path, parse_override
from server.api.routes.claim import ClaimPublic
from server.api.routes.runs import CancelManyResult
from server.compare import CompareTable
from server.models import (
    TERMINAL,
    EpisodePublic,
    MetricCatalogue,
    MetricsPublic,
    RunPublic,
    RunsPublic,
    RunStatus,
    SweepPublic,
)
from server.presets import Preset

if TYPE_CHECKING:
    import pandas as pd

DEFAULT_URL = "http://127.0.0.1:8000"  # `april serve` / `make run`
PAGE = 1000  # the most runs (or episodes) the server gives in one page
M = TypeVar("M", bound=BaseModel)

# The smoke budget: a run through every phase (explore, GP, perception, A2C, evaluation) in seconds.
# Not a result; for trying the client, the notebook and the tests on a shared machine.
SMOKE: dict[str, Any] = {
    "budget.iterations": 2,
    "budget.imagined_per_iter": 16,
    "budget.updates_per_iter": 2,
    "budget.eval_episodes": 3,
    "explore.episodes": 2,
    "explore.perception_episodes": 1,
    "explore.goal_resamples": 0,
    "env.antialias": "none",
    "gp.train_iters": 5,
    "perception.epochs": 1,
    "perception.draw_epochs": 0,
    "threads": 1,
    "device": "cpu",
}



def parse_sse(lines: Iterable[str]) -> Iterator[tuple[str, str | None, Any]]:
    """``text/event-stream`` lines as (event, id, data) dispatches, as they arrive: ``data`` is the
    JSON of the event's data lines, None for a dispatch without data (a keep-alive after a comment)."""
    event, data, eid = "message", [], None
    for line in lines:
        if line == "":
            yield event, eid, (json.loads("\n".join(data)) if data else None)
            event, data, eid = "message", [], None
        elif not line.startswith(":"):
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "event":
                event = value
            elif name == "data":
                data.append(value)
            elif name == "id":
                eid = value


class ClientError(RuntimeError):
    """The dashboard refused a request (or could not be reached): ``status`` and the server's message."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


class InvalidRequest(ClientError):
    """422: ``fields`` maps each refused field (dotted, ``perception.m``) to the server's reason."""

    def __init__(self, message: str, fields: dict[str, str]) -> None:
        super().__init__(message, 422)
        self.fields = fields


class AuthError(ClientError):
    """401: the API token is missing or wrong."""


class NotFound(ClientError):
    """404: no such run (or episode, group)."""


Overrides = Mapping[str, Any] | Sequence[str] | None


def _dotted(overrides: Overrides) -> list[tuple[str, Any]]:
    """``{"a2c.lr": 1e-3}`` or ``["a2c.lr=1e-3"]`` (values read as JSON, as ``april train --set``)."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return list(overrides.items())
    return [parse_override(item) for item in overrides]


def config_tree(config: RunConfig | Mapping[str, Any] | None, overrides: Overrides = None) -> dict[str, Any]:
    """The request's config: the fields given (a RunConfig's as set, not its defaults, so a preset
    still lies under them) with the dotted overrides on top. The server validates it."""
    if isinstance(config, RunConfig):
        tree = config.model_dump(mode="json", exclude_unset=True)
    else:
        tree = json.loads(json.dumps(dict(config or {})))
    top: dict[str, Any] = {}
    for path, value in _dotted(overrides):
        _set_path(top, path, value)
    return _merge(tree, top)


def _ids(ids: int | Iterable[int]) -> list[int]:
    return [int(ids)] if isinstance(ids, int) else [int(i) for i in ids]


class Client:
    """A dashboard's HTTP API. ``url`` defaults to ``$APRIL_URL`` (else the local dashboard,
    http://127.0.0.1:8000), ``token`` to ``$APRIL_TOKEN`` (none: a loopback dashboard without one)."""

    def __init__(self, url: str | None = None, token: str | None = None, *, timeout: float = 60.0) -> None:
        self.url = (url or os.environ.get("APRIL_URL") or DEFAULT_URL).rstrip("/")
        self.token = token if token is not None else os.environ.get("APRIL_TOKEN") or None
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r}{', token set' if self.token else ''})"

    # --- the wire ------------------------------------------------------------------------------
    def _fail(self, r: httpx.Response) -> ClientError:
        where = f"{r.request.method} {r.request.url.path}"
        try:
            body = r.json()
        except ValueError:
            body = {"detail": r.text[:500] or r.reason_phrase}
        detail = body.get("detail") if isinstance(body, dict) else body
        if r.status_code == 422 and isinstance(detail, list):
            fields = {str(d.get("field", "body")): str(d.get("reason", d.get("msg", ""))) for d in detail}
            text = "; ".join(f"{f}: {why}" for f, why in fields.items())
            return InvalidRequest(f"{where} refused (422): {text}", fields)
        if r.status_code == 401:
            given = "APRIL_TOKEN (or token=) is not set" if not self.token else "the token given was refused"
            return AuthError(f"{where}: 401 from {self.url}: {detail} ({given})", 401)
        cls = NotFound if r.status_code == 404 else ClientError
        return cls(f"{where}: {r.status_code} from {self.url}: {detail}", r.status_code)

    def _request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        try:
            r = self._http.request(method, path, **kw)
        except httpx.TransportError as e:
            raise ClientError(
                f"cannot reach the dashboard at {self.url} ({type(e).__name__}: {e}); start it with "
                "`april serve`, or set APRIL_URL to where it runs"
            ) from None
        if r.is_error:
            raise self._fail(r)
        return r

    def _get(self, model: type[M], path: str, **params: Any) -> M:
        return model.model_validate_json(self._request("GET", path, params=params).content)

    def _post(self, model: type[M], path: str, body: Any) -> M:
        return model.model_validate_json(self._request("POST", path, json=body).content)

    # --- reading -------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return self._request("GET", "/api/health").json()

    def run(self, run_id: int) -> RunPublic:
        """One run as the server holds it."""
        return self._get(RunPublic, f"/api/runs/{int(run_id)}")

    def list_runs(
        self,
        *,
        group: str | None = None,
        status: str | Sequence[str] | None = None,
        where: Mapping[str, Any] | None = None,
        limit: int | None = None,
        env: str | None = None,
        input: str | None = None,
        name: str | None = None,
        sort: str = "id",
        order: str = "desc",
    ) -> list[RunPublic]:
        """The runs matching the filter (``GET /api/runs``), newest first; ``where`` any config field by
        dotted path (``{"a2c.lr": 0.001}``, compared as JSON); ``limit`` none: every match (in pages)."""
        params: dict[str, Any] = {"sort": sort, "order": order}
        for k, v in {"group": group, "env": env, "input": input, "name": name}.items():
            if v is not None:
                params[k] = v
        if status is not None:
            params["status"] = [status] if isinstance(status, str) else list(status)
        if where:
            params["param"] = [f"{path}={json.dumps(value)}" for path, value in where.items()]
        out: list[RunPublic] = []
        while limit is None or len(out) < limit:
            size = PAGE if limit is None else min(PAGE, limit - len(out))
            page = self._get(RunsPublic, "/api/runs", **params, offset=len(out), limit=size)
            out += page.data
            if len(page.data) < size or len(out) >= page.count:
                break
        return out

    def runs(self, group: str | None = None, status: str | Sequence[str] | None = None,
             where: Mapping[str, Any] | None = None, limit: int | None = None, **filters: Any) -> pd.DataFrame:  # fmt: skip
        """The runs as a frame (:func:`april_client.frames.runs_frame`): one row a run, the Runs page's
        columns first, final metrics, then the config flattened (``perception.omega``, …)."""
        from april_client.frames import runs_frame

        return runs_frame(self.list_runs(group=group, status=status, where=where, limit=limit, **filters))

    def runs_by_id(self, ids: int | Iterable[int]) -> pd.DataFrame:
        """These runs as a frame, in the order given."""
        from april_client.frames import runs_frame

        return runs_frame([self.run(i) for i in _ids(ids)])

    def metrics_series(
        self, run_id: int, keys: str | Sequence[str] | None = None, **params: Any
    ) -> MetricsPublic:
        """``GET /api/runs/{id}/metrics`` (``since_step``, ``max_points`` as there)."""
        if keys is not None:
            params["keys"] = [keys] if isinstance(keys, str) else list(keys)
        return self._get(MetricsPublic, f"/api/runs/{int(run_id)}/metrics", **params)

    def metrics(self, run_id: int, keys: str | Sequence[str] | None = None, **params: Any) -> pd.DataFrame:
        """A run's metric points as a long frame: ``step``, ``key``, ``value``, ``time`` (UTC)."""
        from april_client.frames import metrics_frame

        return metrics_frame(self.metrics_series(run_id, keys, **params))

    def episode_list(
        self, run_id: int, *, phase: str | None = None, trajectory: bool = False
    ) -> list[EpisodePublic]:
        """Every episode the run reported (``phase``: only those), in report order."""
        adapter = TypeAdapter(list[EpisodePublic])
        out: list[EpisodePublic] = []
        params: dict[str, Any] = {"trajectory": trajectory} | ({"phase": phase} if phase else {})
        while True:
            r = self._request("GET", f"/api/runs/{int(run_id)}/episodes", params={**params, "offset": len(out),
                                                                                  "limit": PAGE})  # fmt: skip
            page = adapter.validate_json(r.content)
            out += page
            if len(page) < PAGE:
                return out

    def episodes(self, run_id: int, *, phase: str | None = None, trajectory: bool = False) -> pd.DataFrame:
        """A run's episodes as a frame (id, run_id, phase, index, length, success, frames_path)."""
        from april_client.frames import episodes_frame

        return episodes_frame(self.episode_list(run_id, phase=phase, trajectory=trajectory), trajectory)

    def compare_table(self, groups: str | Sequence[str] = (), ids: Iterable[int] = ()) -> CompareTable:
        """``GET /api/compare``: the table the Compare page draws."""
        groups = [groups] if isinstance(groups, str) else list(groups)
        params: dict[str, Any] = {"group": groups} if groups else {}
        if ids:
            params["ids"] = ",".join(map(str, _ids(ids)))
        return self._get(CompareTable, "/api/compare", **params)

    def compare(self, groups: str | Sequence[str] = (), ids: Iterable[int] = ()) -> pd.DataFrame:
        """The Compare page's table as a frame (:func:`april_client.frames.compare_frame`)."""
        from april_client.frames import compare_frame

        return compare_frame(self.compare_table(groups, ids))

    def claim(
        self,
        a: Iterable[int],
        b: Iterable[int],
        *,
        metric: str | None = None,
        label_a: str = "A",
        label_b: str = "B",
    ) -> ClaimPublic:
        """The claim "A < B" on a final metric (default the average episode length) for two sets of runs paired
        by seed, judged on the server (``GET /api/compare/claim``): difference, 95% interval, verdict."""
        params: dict[str, Any] = {"a": ",".join(map(str, _ids(a))), "b": ",".join(map(str, _ids(b))),
                                  "label_a": label_a, "label_b": label_b}  # fmt: skip
        if metric is not None:
            params["metric"] = metric
        return self._get(ClaimPublic, "/api/compare/claim", **params)

    def catalogue(self) -> MetricCatalogue:
        """Every metric key with its label, unit and which way is better."""
        return self._get(MetricCatalogue, "/api/metrics/catalogue")

    def presets(self) -> list[Preset]:
        """The named recipes, then the paper's rows, as RunConfigs."""
        return TypeAdapter(list[Preset]).validate_json(self._request("GET", "/api/presets").content)

    # --- launching -----------------------------------------------------------------------------
    def launch(
        self, config: RunConfig | Mapping[str, Any] | None = None, *, preset: str | None = None,
        overrides: Overrides = None,
    ) -> int:  # fmt: skip
        """Queue one run; its id. ``preset`` (``quick``, …) lies under ``config`` and ``overrides``
        (dotted: ``{"perception.omega": 0.5}`` or ``["perception.omega=0.5"]``), as in ``april train``.
        A refused config raises :class:`InvalidRequest` naming the field; nothing is stored."""
        body = config_tree(config, overrides) | ({"preset": preset} if preset else {})
        return self._post(RunPublic, "/api/runs", body).id

    def sweep(
        self, grid: Mapping[str, Sequence[Any]], *, base: RunConfig | Mapping[str, Any] | None = None,
        preset: str | None = None, overrides: Overrides = None, group: str = "",
    ) -> list[int]:  # fmt: skip
        """Queue the grid's cartesian product (``{"perception.omega": [0, 1], "seed": [0, 1]}``) as one
        group, all runs or none (``POST /api/sweeps``); their ids. ``base``, ``preset`` and ``overrides``
        as for :meth:`launch` (the preset's config is the server's, ``GET /api/presets``)."""
        tree = config_tree(base, overrides)
        if preset is not None:
            known = {p.id: p for p in self.presets() if p.kind == "recipe"}
            if preset not in known:
                why = f"{preset!r} is unknown; use one of {', '.join(known)}"
                raise InvalidRequest(f"preset: {why} (GET /api/presets)", {"preset": why})
            tree = _merge(known[preset].config.model_dump(mode="json"), tree)
        body = {"group": group, "base": tree, "grid": {k: list(v) for k, v in grid.items()}}
        return [r.id for r in self._post(SweepPublic, "/api/sweeps", body).runs]

    def sweep_table(self, table: str, seeds: Sequence[int] = (0,), group: str = "") -> list[int]:
        """Queue a paper table's rows (``table2``, ``table3``) over seeds; their ids."""
        body = {"group": group, "preset": table, "seeds": list(seeds)}
        return [r.id for r in self._post(SweepPublic, "/api/sweeps", body).runs]

    def cancel(self, ids: int | Iterable[int] = (), *, group: str | None = None) -> CancelManyResult:
        """Cancel runs (queued ones at once, running ones within seconds); ``skipped`` had ended."""
        body: dict[str, Any] = {"ids": _ids(ids)} | ({"group": group} if group else {})
        return self._post(CancelManyResult, "/api/runs/cancel", body)

    # --- waiting -------------------------------------------------------------------------------
    def _events(self, since: int | None) -> Iterator[tuple[str, str | None, Any]]:
        """(event, id, data) from ``GET /api/events`` (status, progress, deleted) as they arrive."""
        params: dict[str, Any] = {"kinds": "status,progress,deleted"} | (
            {"since": since} if since is not None else {}
        )
        timeout = httpx.Timeout(self._http.timeout.connect, read=60.0)  # the server pings every 15 s
        with self._http.stream("GET", "/api/events", params=params, timeout=timeout) as r:
            if r.is_error:
                r.read()
                raise self._fail(r)
            for event, eid, data in parse_sse(r.iter_lines()):
                # an empty dispatch is the server's keep-alive: the caller checks its deadline
                yield (event, eid, data) if data is not None else ("ping", None, None)

    def wait(
        self,
        ids: int | Iterable[int],
        *,
        timeout: float | None = None,
        progress: bool = True,
        file: Any = None,
    ) -> pd.DataFrame:
        """Block until every run has ended (succeeded, failed or cancelled; a deleted run counts as
        ended), with a tqdm bar that moves as the runs report progress: it listens to the server's
        event stream (``GET /api/events``), reconnecting after where it was if the stream drops. The
        ended runs as a frame (:meth:`runs_by_id`). ``timeout`` (s): :class:`TimeoutError` past it."""
        from tqdm import tqdm

        wanted = _ids(ids)
        deadline = None if timeout is None else time.monotonic() + timeout
        done: dict[int, str] = {}
        fraction = dict.fromkeys(wanted, 0.0)
        bar = tqdm(total=len(wanted), unit="run", desc="waiting", disable=not progress, file=file or sys.stderr,
                   bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.2f}/{total} runs [{elapsed}<{remaining}]{postfix}")  # fmt: skip
        last: int | None = None

        shown = [0.0, -1]  # when the bar was last drawn, and how many runs had ended then

        def show(phase: str = "") -> None:
            bar.n = sum(1.0 if i in done else min(fraction[i], 0.999) for i in wanted)
            ended = ", ".join(f"{sum(s == k for s in done.values())} {k}" for k in sorted(set(done.values())))
            bar.set_postfix_str(f"{len(done)}/{len(wanted)} ended" + (f" ({ended})" if ended else "")
                                + (f" · {phase}" if phase else ""), refresh=False)  # fmt: skip
            if len(done) != shown[1] or time.monotonic() - shown[0] >= 1.0:  # at most once a second
                bar.refresh()
                shown[:] = [time.monotonic(), len(done)]

        def ended(run_id: int, status: str) -> None:
            if (
                run_id in fraction
                and run_id not in done
                and status in {str(s) for s in TERMINAL} | {"deleted"}
            ):
                done[run_id] = status

        failures, synced = 0, False
        try:
            while len(done) < len(wanted):
                try:
                    for event, eid, data in self._events(last):
                        if eid is not None:
                            last = int(eid)
                        if event == "ready" and not synced:
                            synced = True
                            for i in wanted:  # the state now; anything later arrives on the stream
                                try:
                                    run = self.run(i)
                                except NotFound:
                                    ended(i, "deleted")
                                    continue
                                fraction[i] = run.progress
                                ended(i, run.status)
                            show()
                        elif event in ("status", "progress", "deleted") and isinstance(data, dict):
                            run_id = int(data.get("run_id") or 0)
                            if event == "progress" and run_id in fraction:
                                fraction[run_id] = max(fraction[run_id], float(data.get("fraction") or 0.0))
                            ended(run_id, "deleted" if event == "deleted" else str(data.get("status")))
                            if (
                                event == "status"
                                and data.get("status") == RunStatus.queued
                                and run_id in fraction
                            ):
                                done.pop(run_id, None)  # retried
                            if run_id in fraction:
                                show(f"#{run_id} {data.get('phase') or data.get('status') or event}")
                        if len(done) == len(wanted):
                            break
                        if deadline is not None and time.monotonic() > deadline:
                            raise TimeoutError(
                                f"runs {sorted(set(wanted) - set(done))} had not ended after {timeout} s"
                            )
                except (httpx.TransportError, httpx.StreamError) as e:
                    # the dashboard restarted (or the link dropped): resume after the last event seen
                    failures += 1
                    if failures > 30 or (deadline is not None and time.monotonic() > deadline):
                        raise ClientError(f"the event stream of {self.url} kept failing: {e}") from None
                    time.sleep(1.0)
        finally:
            bar.close()
        return self.runs_by_id([i for i in wanted if done.get(i) != "deleted"])
