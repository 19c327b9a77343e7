"""The ingestion API: a worker anywhere reports its run over HTTP (``server.jobs.http_store``).

Authenticated by the attempt's **run token** (``Authorization: Bearer <run id>.<attempt>.<secret>``),
never by the user token (``server.auth`` lets ``/api/ingest/`` through to these checks):

- no token, a malformed or wrong one → 401; a valid token of another run → 403;
- a token of an earlier attempt (the run was re-queued and handed to another worker) → 409, as is
  any report to a run that is not ``running`` (ended, cancelled, re-queued). Nothing is stored.

A batch is applied in one ``BEGIN IMMEDIATE`` transaction by :func:`server.store.apply_batch`, the
same code a local worker's sink calls; its ``seq`` is recorded in that transaction, so a batch sent
again (its reply was lost) is acknowledged with ``stored: false`` and not stored twice. Files are
streamed into the run's folder (``.part`` then renamed), at most ``APRIL_MAX_UPLOAD_BYTES`` each,
names confined to the folder.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Header, HTTPException, Request
from fastapi.responses import FileResponse
from starlette.requests import ClientDisconnect

from server.api.deps import EngineDep, RunId, SettingsDep
from server.api.routes.artifacts import check_name
from server.models import (
    FinishIn,
    IngestBatch,
    IngestReply,
    MetricPoint,
    ProgressIn,
    Run,
    RunFile,
    RunStart,
    RunStatus,
)
from server.store import (
    ArtifactRow,
    Batch,
    apply_batch,
    crud,
    finish_run,
    parse_run_token,
    run_files,
    token_matches,
)
from server.store.db import Session, read_session, write_session

router = APIRouter(prefix="/ingest/runs/{run_id}", tags=["ingest"])

AuthHeader = Annotated[
    str | None, Header(alias="authorization", description="`Bearer <run token>` (issued per attempt).")
]


def _token(authorization: str | None) -> str:
    if not authorization or not authorization.lower().startswith("bearer "):
        raise HTTPException(401, detail="run token missing: send 'Authorization: Bearer <run token>'",
                            headers={"WWW-Authenticate": "Bearer"})  # fmt: skip
    return authorization[7:].strip()


def authorised(session: Session, run_id: int, authorization: str | None, *, ended_ok: bool = False) -> Run:
    """The run this request's token may report to, or the refusal (401/403/409) saying why."""
    token = _token(authorization)
    parsed = parse_run_token(token)
    wrong = HTTPException(
        401, detail=f"run token wrong for run {run_id}", headers={"WWW-Authenticate": "Bearer"}
    )
    if parsed is None:
        raise wrong
    token_run, attempt = parsed
    if token_run != run_id:
        other = crud.get_run(session, run_id=token_run)
        if other is not None and token_matches(token, other.token_hash):
            raise HTTPException(
                403, detail=f"this token is run {token_run}'s; it may not report to run {run_id}"
            )
        raise wrong
    run = crud.get_run(session, run_id=run_id)
    if run is None:
        raise wrong
    if not token_matches(token, run.token_hash):
        if attempt < run.attempts:
            raise HTTPException(409, detail=f"token of attempt {attempt}, but run {run_id} is at attempt "
                                            f"{run.attempts}: this worker was superseded")  # fmt: skip
        raise wrong
    if run.status != RunStatus.running and not ended_ok:
        raise HTTPException(409, detail=f"run {run_id} is {run.status}: it takes no more reports")
    return run


_INGEST_RUN = re.compile(r"/api/ingest/runs/([0-9]{1,18})(/|$)")


def credential_refusal(request: Request) -> HTTPException | None:
    """For a request to an ingestion route that FastAPI refused before the route ran (a malformed
    body, a bad parameter): the credential's refusal (401/403, an earlier attempt's 409), which
    comes first, so a caller without a valid run token learns nothing about what it sent; None
    when the credential holds (or the path names no run)."""
    m = _INGEST_RUN.match(request.url.path)
    if m is None:
        return None
    with read_session(request.app.state.engine) as session:
        try:
            authorised(session, int(m.group(1)), request.headers.get("authorization"), ended_ok=True)
        except HTTPException as e:
            return e
    return None


def _path_in(run_dir: Path, name: str) -> Path:
    check_name(name)
    path = (run_dir / name).resolve()
    if not path.is_relative_to(run_dir.resolve()) or path == run_dir.resolve():
        raise HTTPException(403, detail=f"file name {name!r} leaves the run's folder; refused")
    return path


@router.get("/start")
def start(run_id: RunId, engine: EngineDep, authorization: AuthHeader = None) -> RunStart:
    """The run's config and the attempt the token's worker executes."""
    import json

    with read_session(engine) as session:
        run = authorised(session, run_id, authorization)
        return RunStart(
            run_id=run_id, attempt=run.attempts, config=json.loads(run.config), ingest_seq=run.ingest_seq
        )


@router.post("/batch")
def batch(run_id: RunId, body: IngestBatch, engine: EngineDep, settings: SettingsDep,
          authorization: AuthHeader = None) -> IngestReply:  # fmt: skip
    """Store a batch of metric points, episodes, progress and artifact records (once per ``seq``)."""
    run_dir = settings.run_dir(run_id)
    arts: list[ArtifactRow] = []
    for a in body.artifacts:
        path = _path_in(run_dir, a.name)
        if not path.is_file() or path.stat().st_size != a.size:
            raise HTTPException(409, detail=f"artifact {a.name!r}: upload its {a.size} bytes to "
                                            f"PUT /api/ingest/runs/{run_id}/files/{a.name} first")  # fmt: skip
        arts.append(ArtifactRow(a.name, str(path), a.size, a.sha256))
    for e in body.episodes:
        if e.frames:
            _path_in(run_dir, e.frames)
    with write_session(engine) as session:
        run = authorised(session, run_id, authorization)
        stored = crud.take_batch_seq(session, run=run, seq=body.seq)
        dropped = 0
        if stored:
            if body.resume_after is not None:
                dropped = crud.forget_after(
                    session, run_id=run_id, after=body.resume_after, keep_fits_upto=body.resume_keep_fits_upto
                )
            points = [MetricPoint(k, s, v, t) for k, s, v, t in body.metrics]
            apply_batch(session, run_id=run_id, run_dir=run_dir, batch=Batch(
                seq=body.seq, metrics=points, episodes=body.episodes, artifacts=arts,
                progress=[ProgressIn.model_validate(p) for p in body.progress], replace_upto=body.replace_upto,
            ))  # fmt: skip
        return IngestReply(
            seq=body.seq, stored=stored, cancel_requested=bool(run.cancel_requested), dropped=dropped
        )


@router.put("/files/{name:path}")
async def put_file(run_id: RunId, name: str, request: Request, engine: EngineDep, settings: SettingsDep,
                   authorization: AuthHeader = None) -> dict[str, Any]:  # fmt: skip
    """Stream a file into the run's folder (``name`` relative to it, e.g. ``policy.pt``,
    ``episodes/eval-0.npz``); replaces an older one atomically. Returns its size and sha256."""
    import anyio

    def check() -> None:
        with read_session(engine) as session:
            authorised(session, run_id, authorization)

    await anyio.to_thread.run_sync(check)
    run_dir = settings.run_dir(run_id)
    path = _path_in(run_dir, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(f"{path.name}.{secrets.token_hex(4)}.part")
    digest, size = hashlib.sha256(), 0
    try:
        with open(part, "wb") as f:
            async for block in request.stream():
                size += len(block)
                if size > settings.max_upload_bytes:
                    raise HTTPException(413, detail=f"file {name!r} is over {settings.max_upload_bytes} bytes "
                                                    "(APRIL_MAX_UPLOAD_BYTES)")  # fmt: skip
                digest.update(block)
                f.write(block)
        os.replace(part, path)
    except (
        ClientDisconnect
    ):  # the guard cut a chunked body past the limit (it answered 413), or the worker went
        raise HTTPException(400, detail=f"upload of {name!r} interrupted; nothing stored") from None
    finally:
        if part.exists():
            part.unlink()
    return {"name": name, "size": size, "sha256": digest.hexdigest()}


@router.get("/files")
def list_files(
    run_id: RunId, engine: EngineDep, settings: SettingsDep, authorization: AuthHeader = None
) -> list[RunFile]:
    """The run folder's files a resumed attempt downloads first (not the episode frames)."""
    with read_session(engine) as session:
        authorised(session, run_id, authorization)
    return [RunFile(name=n, size=p.stat().st_size) for n, p in run_files(settings.run_dir(run_id))]


@router.get("/files/{name:path}", response_class=FileResponse)
def get_file(run_id: RunId, name: str, engine: EngineDep, settings: SettingsDep,
             authorization: AuthHeader = None) -> FileResponse:  # fmt: skip
    """One file of the run's folder (a resume's checkpoint, its fitted models, its log so far)."""
    with read_session(engine) as session:
        authorised(session, run_id, authorization)
    path = _path_in(settings.run_dir(run_id), name)
    if not path.is_file():
        raise HTTPException(404, detail=f"run {run_id} has no file {name!r}")
    return FileResponse(path, media_type="application/octet-stream")


@router.post("/finish")
def finish(
    run_id: RunId, body: FinishIn, engine: EngineDep, authorization: AuthHeader = None
) -> dict[str, Any]:
    """The worker's outcome; sent again after a lost reply, the same outcome is acknowledged."""
    with write_session(engine) as session:
        run = authorised(session, run_id, authorization, ended_ok=True)
        if run.status != RunStatus.running:
            if run.status == body.status:
                return {"run_id": run_id, "status": run.status}
            raise HTTPException(409, detail=f"run {run_id} is {run.status}: it takes no more reports")
        finish_run(session, run_id=run_id, final=body.final if body.status == "succeeded" else None,
                   error=body.error or "failed" if body.status == "failed" else None)  # fmt: skip
        return {"run_id": run_id, "status": body.status}
