"""Database operations, keyword-only, one transaction each (the full-stack template's crud module).

Writes take a session from :func:`server.store.db.write_session` (the write lock up front); every
state change also appends an :class:`~server.models.Event` in the same transaction, which is what SSE
streams. Every statement is a SQLAlchemy expression that SQLite and PostgreSQL both compile; the few
things the two spell differently (a config field by JSON path, JSON arrays built in SQL) are the
constructs of :mod:`server.store.dialect`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from datetime import UTC, datetime
from typing import Any, NamedTuple

from sqlalchemy import Engine, String, and_, exists, func, insert, or_, type_coerce, update
from sqlalchemy.engine import Connection
from sqlmodel import Session, col, delete, select

from april.config import RLInput, RunConfig
from april.metrics import FIT_KEY_PREFIXES
from server.models import (
    TERMINAL,
    Artifact,
    Episode,
    Event,
    Metric,
    MetricPoint,
    Run,
    RunPublic,
    RunStatus,
    utcnow,
)
from server.store.dialect import index_order_only, json_agg, json_equals, json_row

EXTERNAL_EXECUTOR = "reproduce"  # runs `april reproduce` records itself; never queued
SORTABLE = ("id", "created_at", "started_at", "finished_at", "name", "status", "seed", "n", "m", "omega")


# --- events -----------------------------------------------------------------------------------
def add_event(session: Session, *, run_id: int | None, kind: str, data: dict[str, Any]) -> None:
    """Append one event (the SSE log) in the caller's transaction."""
    session.add(Event(run_id=run_id, kind=kind, data=json.dumps(data), created_at=time.time()))


class StoredEvent(NamedTuple):
    """An event as streamed: id, run, kind and its JSON payload (a ``metrics`` event's points are
    read from the metric rows that name it: ``{"run_id", "points": [[key, step, value, t], …]}``)."""

    id: int
    run_id: int | None
    kind: str
    data: str | None  # None: a `metrics` event none of whose points is left (skip it, keep its id)


def events_after(
    session: Session, *, after_id: int, run_id: int | None = None, limit: int = 1000
) -> list[StoredEvent]:
    """Events with id > ``after_id`` (optionally of one run), oldest first; a ``metrics`` event whose
    points have all been forgotten has ``data`` None."""
    conn = _conn(session)
    q = select(E.c.id, E.c.run_id, E.c.kind, E.c.data).where(E.c.id > after_id)
    if run_id is not None:
        q = q.where(E.c.run_id == run_id)
    rows = conn.execute(q.order_by(E.c.id).limit(limit)).all()
    metric_ids = [r[0] for r in rows if r[2] == "metrics"]
    points: dict[int, str] = {}
    for i in range(0, len(metric_ids), 500):
        chunk = metric_ids[i : i + 500]
        agg = json_agg(json_row(M.c.key, M.c.step, M.c.value, M.c.wall_time), M.c.id)
        q = select(M.c.event_id, agg).where(M.c.event_id.in_(chunk)).group_by(M.c.event_id)
        points.update(conn.execute(q).tuples().all())  # SQLite: off ix_metric_event_id, id order
    out: list[StoredEvent] = []
    for event_id, rid, kind, data in rows:
        if kind == "metrics":
            got = points.get(event_id)
            data = None if got is None else f'{{"run_id":{json.dumps(rid)},"points":{got}}}'
        out.append(StoredEvent(int(event_id), rid, kind, data))
    return out


def last_event_id(session: Session) -> int:
    """The id of the newest event (0 when there is none)."""
    return int(session.exec(select(func.max(Event.id))).one() or 0)


def prune_events(session: Session, *, keep: int) -> int:
    """Delete all but the newest ``keep`` events; return how many went."""
    newest = last_event_id(session)
    result = session.exec(delete(Event).where(col(Event.id) <= newest - keep))  # type: ignore[call-overload]  # SQLModel types exec() for select() only
    return int(result.rowcount or 0)


def _status_event(session: Session, run: Run) -> None:
    add_event(
        session,
        run_id=run.id,
        kind="status",
        data={"run_id": run.id, "status": run.status, "error": run.error, "attempts": run.attempts},
    )


# --- runs -------------------------------------------------------------------------------------
R, E, M, EP = Run.__table__, Event.__table__, Metric.__table__, Episode.__table__  # Core tables


def _conn(db: Session | Connection) -> Connection:
    """The Connection of a Session (its transaction), or the Connection itself."""
    return db.connection() if isinstance(db, Session) else db


def run_columns(cfg: RunConfig) -> dict[str, Any]:
    """The denormalised, filterable columns of a config (n, m, ω only where perception is used)."""
    perceives = cfg.input != RLInput.gt
    p = cfg.perception
    return {
        "name": cfg.name,
        "group": cfg.group,
        "env": str(cfg.env.name),
        "input": str(cfg.input),
        "n": p.n if perceives else None,
        "m": p.m if perceives else None,
        "omega": p.omega if perceives else None,
        "seed": cfg.seed,
    }


def create_run(session: Session, *, cfg: RunConfig) -> Run:
    """Store a validated config as a queued run."""
    run = Run(**run_columns(cfg), config=cfg.model_dump_json())
    session.add(run)
    session.flush()
    _status_event(session, run)
    return run


def ping(db: Session | Connection) -> None:
    """One round trip to the database (the health check)."""
    _conn(db).execute(select(1))


def create_external_run(session: Session, *, cfg: RunConfig, executor: str, worker: str, message: str) -> int:
    """A run another process executes outside the queue (``april reproduce``): stored ``running``
    at attempt 1, with its status event; its id."""
    now = utcnow()
    run = Run(**run_columns(cfg), config=cfg.model_dump_json(), status=RunStatus.running, executor=executor,
              worker=worker, attempts=1, started_at=now, heartbeat_at=now, message=message)  # fmt: skip
    session.add(run)
    session.flush()
    _status_event(session, run)
    return int(run.id or 0)


def get_run(session: Session, *, run_id: int) -> Run | None:
    """One run by id, or None."""
    return session.get(Run, run_id)


def to_public(run: Run) -> RunPublic:
    """The API view of a run row."""
    return RunPublic.model_validate(run, from_attributes=True)


def _page(q: Any, sort: str, descending: bool, offset: int, limit: int) -> Any:
    order = col(getattr(Run, sort))
    q = q.order_by(
        order.desc() if descending else order.asc(), col(Run.id).desc() if descending else col(Run.id)
    )
    return q.offset(offset).limit(limit)


def list_runs(
    session: Session,
    *,
    sort: str = "id",
    descending: bool = True,
    offset: int = 0,
    limit: int = 50,
    **filters: Any,
) -> tuple[list[Run], int]:
    """A filtered, sorted page of runs and the total count. Filters: ``status`` (a list), ``env``,
    ``input``, ``group``, ``n``, ``m``, ``omega``, ``name`` (substring) and ``params``, any config
    field by dotted path (``{"a2c.lr": 0.001}``) through the JSON type (:func:`_run_where`)."""
    conds = _run_where(**filters)
    count = session.exec(select(func.count()).select_from(Run).where(*conds)).one()
    return list(session.exec(_page(select(Run).where(*conds), sort, descending, offset, limit))), int(count)


_PUBLIC_COLUMNS = [c for c in RunPublic.model_fields if c not in ("config", "final")]


def _json_value(v: Any) -> Any:
    if isinstance(v, datetime):
        return v.astimezone(UTC).isoformat().replace("+00:00", "Z")
    return v


# --- the read routes' answers as JSON text (issue 23) ----------------------------------------
# The routes the dashboard polls read with Core statements (compiled once, then cached by
# SQLAlchemy) and build their JSON from the driver's values: no ORM objects, no pydantic round trip.
# ``conn`` is a SQLAlchemy Connection (``engine.connect()`` or ``session.connection()``); every
# statement of one call runs in its one transaction (one snapshot).
_TIME_COLUMNS = frozenset({"created_at", "started_at", "finished_at"})
_TIME_AT = [i for i, c in enumerate(_PUBLIC_COLUMNS) if c in _TIME_COLUMNS]
_BOOL_AT = [i for i, c in enumerate(_PUBLIC_COLUMNS) if c == "cancel_requested"]
# the times as the driver hands them over (SQLite: its text, parsed by _stored_time; PostgreSQL: datetimes)
_RUN_ITEM_COLUMNS = [type_coerce(R.c[c], String) if c in _TIME_COLUMNS else R.c[c] for c in _PUBLIC_COLUMNS]


def _stored_time(v: Any) -> str | None:
    """A DATETIME column as the driver gives it: SQLite's text (SQLAlchemy writes UTC as ``YYYY-MM-DD HH:MM:SS.ffffff``)
    → the API's text, the same as :func:`_json_value` of the parsed value (``…T20:19:46.123456Z``,
    no fraction when it is 0). Any other shape (PostgreSQL's datetime) is formatted the long way."""
    if v is None:
        return None
    if isinstance(v, str) and len(v) == 26 and v[10] == " " and v[19] == "." and v[4] == v[7] == "-":
        return f"{v[:10]}T{v[11:19] if v.endswith('.000000') else v[11:]}Z"
    dt = v if isinstance(v, datetime) else datetime.fromisoformat(str(v))
    return str(_json_value(dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)))


_ITEM_TEXTS: dict[tuple[Any, ...], str] = {}  # a row's stored values → its JSON text (_run_item)
MAX_ITEM_TEXTS = 4096  # then it starts again empty


def _run_item(row: Sequence[Any], config: str | None) -> str:
    """One run row (the public columns, then ``final``) as the JSON text of a RunPublic.

    Memoised on the row's values themselves (and the config text): equal values give equal text, so
    a hit is never stale, and a list of mostly finished runs is mostly hits."""
    key = (*row, config)
    text = _ITEM_TEXTS.get(key)
    if text is None:
        if len(_ITEM_TEXTS) >= MAX_ITEM_TEXTS:
            _ITEM_TEXTS.clear()
        text = _ITEM_TEXTS[key] = _encode_run_item(row, config)
    return text


def _encode_run_item(row: Sequence[Any], config: str | None) -> str:
    values = list(row[: len(_PUBLIC_COLUMNS)])
    for i in _TIME_AT:
        values[i] = _stored_time(values[i])
    for i in _BOOL_AT:
        values[i] = bool(values[i])
    head = json.dumps(dict(zip(_PUBLIC_COLUMNS, values, strict=True)))
    final = row[len(_PUBLIC_COLUMNS)]
    return f'{head[:-1]},"final":{final or "null"},"config":{config or "null"}}}'


def _config_path(path: str) -> tuple[str | int, ...]:
    """``a2c.lr`` → ("a2c", "lr"); ``env.camera.extra_azimuths[0]`` → (…, "extra_azimuths", 0)."""
    out: list[str | int] = []
    for part in path.split("."):
        name, *items = part.split("[")
        out += [name, *(int(i.rstrip("]")) for i in items)]
    return tuple(p for p in out if p != "")


def _run_where(
    *,
    status: Sequence[str] = (),
    env: str | None = None,
    input: str | None = None,
    group: str | None = None,
    n: int | None = None,
    m: int | None = None,
    omega: float | None = None,
    name: str | None = None,
    params: dict[str, Any] | None = None,
) -> list[Any]:
    """The runs filters of :func:`list_runs` and :func:`list_runs_json`: conditions over the ``run``
    table's own columns and its config (a field by dotted path, compared as JSON values:
    :func:`server.store.dialect.json_equals`)."""
    conds: list[Any] = []
    if status:
        conds.append(R.c.status.in_([str(s) for s in status]))
    for column, value in (("env", env), ("input", input), ("group", group), ("n", n), ("m", m)):
        if value is not None:
            conds.append(R.c[column] == value)
    if omega is not None:
        conds.append(func.abs(R.c.omega - omega) < 1e-9)
    if name:
        conds.append(R.c.name.icontains(name))  # case-insensitive on both (SQLite's LIKE is, PG's is not)
    for path, value in (params or {}).items():
        conds.append(json_equals(R.c.config, _config_path(path), value))
    return conds


def list_runs_json(
    conn: Any,
    *,
    sort: str = "id",
    descending: bool = True,
    offset: int = 0,
    limit: int = 50,
    config: bool = True,
    **filters: Any,
) -> str:
    """:func:`list_runs` as the JSON text of a :class:`~server.models.RunsPublic`, built without
    ORM objects: the stored config and final JSON are spliced in as they are (``config`` null in
    every item when ``config`` is False: most of a long list's bytes). ``conn``: a Connection, or a
    Session (its connection)."""
    if sort not in SORTABLE:
        raise ValueError(f"sort: {sort!r} is not one of {SORTABLE}")
    conn = _conn(conn)
    conds = _run_where(**filters)
    count = conn.execute(select(func.count()).select_from(R).where(*conds)).scalar()
    cols = [*_RUN_ITEM_COLUMNS, R.c.final, *([R.c.config] if config else [])]
    way = (lambda c: c.desc()) if descending else (lambda c: c.asc())
    q = select(*cols).where(*conds).order_by(way(R.c[sort]), way(R.c.id)).limit(limit).offset(offset)
    rows = conn.execute(q).all()
    items = [_run_item(row, row[-1] if config else None) for row in rows]
    return f'{{"data":[{",".join(items)}],"count":{int(count or 0)}}}'


def run_json(conn: Any, *, run_id: int) -> str | None:
    """One run as the JSON text of a :class:`~server.models.RunPublic` (config included: the same
    item as :func:`list_runs_json`'s), or None when there is no such run."""
    row = (
        _conn(conn).execute(select(*_RUN_ITEM_COLUMNS, R.c.final, R.c.config).where(R.c.id == run_id)).first()
    )
    return None if row is None else _run_item(row, row[-1])


def run_change_mark(conn: Any, *, run_id: int) -> tuple[bool, int | None]:
    """Whether the run exists, and the id of its newest event (None: it has none left).

    Every write of a run's metric rows appends an event of that run in the same transaction
    (:func:`add_metrics`, :func:`forget_after`; :func:`forget_points` only inside
    :func:`add_metrics`), and event ids are AUTOINCREMENT (never reused), so while this id is the
    same the run's metrics are the same; :mod:`server.api.cache` keys the metrics answer on it.
    (Pruning drops the oldest events only: it can take a run's newest event solely together with all
    its older ones, and None is never cached.)"""
    newest = select(func.max(E.c.id)).where(E.c.run_id == run_id).scalar_subquery()
    row = _conn(conn).execute(select(newest).where(R.c.id == run_id)).first()
    if row is None:
        return False, None
    return True, None if row[0] is None else int(row[0])


def list_groups(session: Session) -> list[dict[str, Any]]:
    """Every non-empty run group with its run count and counts by status, by name."""
    rows = session.exec(
        select(Run.group, Run.status, func.count())
        .where(Run.group != "")
        .group_by(col(Run.group), col(Run.status))
    )
    groups: dict[str, dict[str, Any]] = {}
    for name, status, count in rows:
        g = groups.setdefault(name, {"group": name, "count": 0, "by_status": {}})
        g["count"] += int(count)
        g["by_status"][str(status)] = int(count)
    return [groups[k] for k in sorted(groups)]


def split_groups(session: Session, items: Iterable[str]) -> list[str]:
    """Group names from repeated ``group`` parameters; an item with commas is a comma list unless a
    group has exactly that name."""
    out: list[str] = []
    for item in items:
        if "," in item and session.exec(select(Run.id).where(Run.group == item).limit(1)).first() is None:
            out += [g.strip() for g in item.split(",") if g.strip()]
        elif item:
            out.append(item)
    return list(dict.fromkeys(out))


class CompareRun(NamedTuple):
    """What the comparison reads of one run (the columns it groups by, names and aggregates)."""

    id: int
    group: str
    env: str
    input: str
    n: int | None
    m: int | None
    omega: float | None
    seed: int
    name: str
    final: str | None  # JSON text of the final metrics
    status: str


class CompareInputs(NamedTuple):
    """Everything :func:`server.compare.compare_table` reads, read by :func:`compare_inputs` in one
    snapshot: the groups and ids asked for, the succeeded runs (id order) and their
    final-evaluation episodes ``(run_id, index, length)`` (sorted). Hashable: it is itself the key of
    :mod:`server.compare_cache`, and the table is computed from it alone, so key and table cannot
    disagree."""

    groups: tuple[str, ...]
    ids: tuple[int, ...]
    runs: tuple[CompareRun, ...]
    eval_episodes: tuple[tuple[int, int, int], ...]

    def lengths(self) -> dict[int, dict[int, float]]:
        """The final-evaluation episode lengths per run, by episode index."""
        return _lengths_by_run(self.eval_episodes)


_COMPARE_COLUMNS = [R.c[f] for f in CompareRun._fields]


def _lengths_by_run(rows: Iterable[tuple[int, int, int]]) -> dict[int, dict[int, float]]:
    out: dict[int, dict[int, float]] = {}
    for run_id, index, length in rows:
        out.setdefault(int(run_id), {})[int(index)] = float(length)
    return out


def _eval_episodes(conn: Connection, runs: Any) -> tuple[tuple[int, int, int], ...]:
    """The ``eval`` episodes ``(run_id, index, length)`` of ``runs`` (ids, or a subquery selecting them)."""
    q = select(EP.c.run_id, EP.c.index, EP.c.length).where(EP.c.phase == "eval", EP.c.run_id.in_(runs))
    return tuple(sorted((int(r), int(i), int(n)) for r, i, n in conn.execute(q).all()))


def compare_inputs(
    db: Session | Connection, *, groups: Sequence[str] = (), ids: Sequence[int] = ()
) -> CompareInputs:
    """The comparison's inputs for these groups / ids (all succeeded runs if neither): the one read
    of the values the table is computed from (:class:`CompareInputs`)."""
    conn = _conn(db)
    groups, ids = tuple(dict.fromkeys(groups)), tuple(int(i) for i in ids)
    conds = [R.c.status == str(RunStatus.succeeded)]
    if groups:
        conds.append(R.c.group.in_(groups))
    if ids:
        conds.append(R.c.id.in_(ids))
    rows = conn.execute(select(*_COMPARE_COLUMNS).where(*conds).order_by(R.c.id)).all()
    runs = tuple(CompareRun(*r) for r in rows)
    episodes = _eval_episodes(conn, select(R.c.id).where(*conds)) if runs else ()
    return CompareInputs(groups, ids, runs, episodes)


def group_runs(db: Session | Connection, *, group: str) -> list[CompareRun]:
    """Every run of ``group`` (any status), id order: what the sensitivity view reads."""
    rows = _conn(db).execute(select(*_COMPARE_COLUMNS).where(R.c.group == group).order_by(R.c.id)).all()
    return [CompareRun(*r) for r in rows]


def eval_lengths(db: Session | Connection, *, run_ids: Sequence[int]) -> dict[int, dict[int, float]]:
    """The final-evaluation episode lengths stored per run, by episode index."""
    return _lengths_by_run(_eval_episodes(_conn(db), list(run_ids))) if run_ids else {}


def finished_runs_like(session: Session, *, env: str, input: str, limit: int) -> list[Run]:
    """The newest ``limit`` succeeded runs of this env and RL input, not ``april reproduce``'s
    (:mod:`server.estimate`)."""
    q = select(Run).where(Run.status == RunStatus.succeeded, Run.env == env, Run.input == input,
                          Run.executor != EXTERNAL_EXECUTOR)  # fmt: skip
    return list(session.exec(q.order_by(col(Run.id).desc()).limit(limit)).all())


def progress_events(db: Session | Connection, *, run_ids: Sequence[int]) -> list[tuple[int, str, float]]:
    """``(run_id, data, created_at)`` of these runs' progress events, oldest first."""
    q = select(E.c.run_id, E.c.data, E.c.created_at).where(
        E.c.run_id.in_(list(run_ids)), E.c.kind == "progress"
    )
    return [(int(r), d, float(t)) for r, d, t in _conn(db).execute(q.order_by(E.c.id)).all()]


def claim_next_run(session: Session, *, executor: str) -> Run | None:
    """Atomically move the oldest queued run to ``running`` (inside a BEGIN IMMEDIATE session)."""
    run = session.exec(
        select(Run).where(Run.status == RunStatus.queued).order_by(col(Run.id)).limit(1)
    ).first()
    if run is None:
        return None
    run.status = RunStatus.running
    run.started_at = utcnow()
    run.heartbeat_at = run.started_at
    run.attempts += 1
    run.executor = executor
    run.error = None
    session.add(run)
    _status_event(session, run)
    return run


def set_status(
    session: Session,
    *,
    run_id: int,
    status: RunStatus,
    error: str | None = None,
    final: dict[str, float] | None = None,
    worker: str | None = None,
    only_from: Iterable[RunStatus] | None = None,
) -> Run | None:
    """Move a run to ``status`` (only from the states in ``only_from`` if given); None if not moved."""
    run = session.get(Run, run_id)
    if run is None or (only_from is not None and run.status not in set(only_from)):
        return None
    run.status = status
    if error is not None:
        run.error = error
    if final is not None:  # JSON has no NaN or inf: non-finite finals are stored as null
        run.final = json.dumps(
            {k: None if v is None or not math.isfinite(v) else v for k, v in final.items()}
        )
    if worker is not None:
        run.worker = worker
    if status in TERMINAL:
        run.finished_at = utcnow()
    if status == RunStatus.queued:
        run.cancel_requested = False
    session.add(run)
    _status_event(session, run)
    return run


def cancel_flagged(session: Session, *, run_ids: Iterable[int]) -> list[int]:
    """Of these runs, the ones a cancel was requested for."""
    q = select(Run.id).where(col(Run.id).in_(list(run_ids)), Run.cancel_requested == True)  # noqa: E712
    return [int(i) for i in session.exec(q).all() if i is not None]


def set_run_token(session: Session, *, run: Run, token_hash: str) -> None:
    """Give a claimed run's attempt its ingestion token (only the hash is stored) and restart the
    batch sequence: the attempt's worker numbers its batches from 1."""
    run.token_hash = token_hash
    run.ingest_seq = 0
    session.add(run)


def take_batch_seq(session: Session, *, run: Run, seq: int) -> bool:
    """In the caller's write transaction: True (and ``seq`` recorded) when this batch is the next
    one of the run's attempt; False when it was stored before (a retry after a lost reply). One
    conditional UPDATE, so two copies of a batch can never both pass."""
    session.flush()  # the run's pending changes first (set_run_token's reset of the sequence)
    moved = session.connection().execute(
        update(R).where(R.c.id == run.id, R.c.ingest_seq < seq).values(ingest_seq=seq)
    )
    if not moved.rowcount:
        return False
    run.ingest_seq = seq
    return True


def set_worker(session: Session, *, run_id: int, worker: str) -> None:
    """Record which process or task executes a run (a pid, ``ray:<task id>``)."""
    session.exec(update(Run).where(col(Run.id) == run_id).values(worker=worker))  # type: ignore[call-overload]  # SQLModel types exec() for select() only
    add_event(
        session, run_id=run_id, kind="status", data={"run_id": run_id, "status": "running", "worker": worker}
    )


def request_cancel(session: Session, *, run: Run) -> Run:
    """Cancel a queued run now; flag a running one for the dispatcher to stop."""
    if run.status in (RunStatus.queued, RunStatus.interrupted):
        run.status = RunStatus.cancelled
        run.finished_at = utcnow()
        _status_event(session, run)
    elif run.status == RunStatus.running:
        run.cancel_requested = True
        add_event(
            session,
            run_id=run.id,
            kind="status",
            data={"run_id": run.id, "status": run.status, "cancel_requested": True},
        )
    session.add(run)
    return run


def cancel_many(
    session: Session, *, run_ids: Sequence[int] = (), group: str | None = None
) -> tuple[list[int], list[int]]:
    """Cancel every run not yet ended among ``run_ids`` and in ``group``, queued ones first (so
    stopping a running one cannot hand its slot to a run about to be cancelled); (cancelled, skipped)."""
    conds: list[Any] = []
    if run_ids:
        conds.append(col(Run.id).in_(list(run_ids)))
    if group is not None:
        conds.append(Run.group == group)
    if not conds:
        return [], []
    runs = list(session.exec(select(Run).where(*conds).order_by(col(Run.id))))
    live = [r for r in runs if r.status not in TERMINAL]
    live.sort(key=lambda r: r.status == RunStatus.running)  # queued and interrupted first
    for run in live:
        request_cancel(session, run=run)
    return [int(r.id or 0) for r in live], [int(r.id or 0) for r in runs if r not in live]


def retry_run(session: Session, *, run: Run) -> Run:
    """Re-queue a finished run (it resumes from its last checkpoint)."""
    run.status = RunStatus.queued
    run.cancel_requested = False
    run.finished_at = None
    run.error = None
    session.add(run)
    _status_event(session, run)
    return run


def interrupt_orphans(
    session: Session,
    *,
    worker_alive: Callable[[int], bool] | None = None,
    only: Iterable[int] | None = None,
    alive_out: list[int] | None = None,
) -> list[int]:
    """Runs left ``running`` by a dead server become ``interrupted``, then ``queued`` (resume);
    returns their ids. A run for which ``worker_alive(id)`` holds (its worker still runs) is left
    alone and its id appended to ``alive_out``.

    Runs another process executes outside the queue (executor ``reproduce``: ``april reproduce``
    writes them itself, see :mod:`server.reproduce_store`) are not the server's and stay as they are.
    ``only`` limits the pass to these ids.
    """
    ids: list[int] = []
    alive = alive_out if alive_out is not None else []
    q = select(Run).where(
        col(Run.status).in_([RunStatus.running, RunStatus.interrupted]), Run.executor != EXTERNAL_EXECUTOR
    )
    if only is not None:
        q = q.where(col(Run.id).in_(list(only)))
    for run in session.exec(q):
        if worker_alive is not None and worker_alive(int(run.id or 0)):
            alive.append(int(run.id or 0))
            continue
        if run.status == RunStatus.running:
            run.status = RunStatus.interrupted
            _status_event(session, run)
        run.status = RunStatus.queued
        run.cancel_requested = False
        session.add(run)
        _status_event(session, run)
        ids.append(int(run.id or 0))
    return ids


GONE_EXTERNAL = (
    "the april reproduce process that ran this row is gone (killed or crashed: its run lock is free); "
    "the metrics, episodes and artifacts it wrote are kept"
)


def fail_gone_external(session: Session, *, gone: Callable[[int], bool]) -> list[int]:
    """Runs ``april reproduce`` left ``running`` (executor ``reproduce``) whose process is provably
    gone — ``gone(id)``: its run lock file exists and no process holds it — become ``failed`` with
    :data:`GONE_EXTERNAL` as the error; returns their ids. A run whose lock cannot be seen (another
    machine's disk) is left as it is: not provably gone."""
    q = select(Run.id).where(col(Run.status) == RunStatus.running, Run.executor == EXTERNAL_EXECUTOR)
    ids = [int(run_id) for run_id in session.exec(q).all() if run_id is not None and gone(int(run_id))]
    for run_id in ids:
        set_status(
            session,
            run_id=run_id,
            status=RunStatus.failed,
            error=GONE_EXTERNAL,
            only_from=[RunStatus.running],
        )
    return ids


def delete_run(session: Session, *, run: Run) -> None:
    """Delete a run and its metrics, episodes, artifacts and events (files are the caller's)."""
    for table in (Metric, Episode, Artifact, Event):
        session.exec(delete(table).where(table.run_id == run.id))  # type: ignore[call-overload]  # SQLModel types exec() for select() only
    session.delete(run)
    # named by the run's id like its other events: a client streaming this run hears it (and its
    # stream ends there: server.events.EventHub.stream); the all-runs stream as before
    add_event(session, run_id=run.id, kind="deleted", data={"run_id": run.id})


def update_progress(session: Session, *, run_id: int, phase: str, fraction: float, message: str) -> None:
    """Record a run's phase and progress (and its heartbeat). The stored fraction never goes down: a
    resumed attempt (from the last checkpoint) reports from 0 again until it passes where the run was."""
    stored = session.exec(select(Run.progress).where(col(Run.id) == run_id)).first()
    fraction = max(float(fraction), float(stored or 0.0))
    session.exec(
        update(Run)  # type: ignore[call-overload]  # SQLModel types exec() for select() only
        .where(col(Run.id) == run_id)
        .values(phase=phase, progress=fraction, message=message, heartbeat_at=utcnow())
    )
    add_event(
        session,
        run_id=run_id,
        kind="progress",
        data={"run_id": run_id, "phase": phase, "fraction": fraction, "message": message},
    )


# --- metrics ----------------------------------------------------------------------------------
def add_metrics(
    session: Session,
    *,
    run_id: int,
    points: Sequence[MetricPoint],
    replace_upto: int | None = None,
) -> int:
    """Insert :class:`~server.models.MetricPoint` s (key, step, value, t) in one statement and
    announce them as one ``metrics`` event; return the event's id (0 when there were no points).

    A point is stored once: the event holds ``{"run_id", "count"}`` and each row names the event
    (``metric.event_id``); :func:`events_after` reads the points back from the rows. A non-finite
    value (a diverged loss) is stored and streamed as null: JSON has no NaN or inf. With
    ``replace_upto`` (a resumed attempt), a point at a step <= it replaces a stored point of the same
    key and step, which also leaves the event that announced the old one."""
    if not points:
        return 0
    rows = [
        MetricPoint(str(k), int(s), float(v) if v is not None and math.isfinite(v) else None, float(t))
        for k, s, v, t in points
    ]
    if replace_upto is not None:
        redone = sorted({(p.key, p.step) for p in rows if p.step <= replace_upto})
        if redone:
            forget_points(session, run_id=run_id, points=redone)
    event = Event(run_id=run_id, kind="metrics", data=json.dumps({"run_id": run_id, "count": len(rows)}),
                  created_at=time.time())  # fmt: skip
    session.add(event)
    session.flush()
    session.connection().execute(
        insert(M),
        [{"run_id": run_id, "key": p.key, "step": p.step, "value": p.value, "wall_time": p.t,
          "event_id": event.id} for p in rows],
    )  # fmt: skip
    return int(event.id or 0)


def _drop_empty_metric_events(session: Session, *, run_id: int) -> None:
    """Delete a run's ``metrics`` events none of whose points is left in the table."""
    announced = exists().where(M.c.event_id == E.c.id)
    session.connection().execute(delete(E).where(E.c.run_id == run_id, E.c.kind == "metrics", ~announced))


def forget_points(session: Session, *, run_id: int, points: Sequence[tuple[str, int]]) -> int:
    """Delete a run's metric rows at these (key, step); the events that announced them no longer
    carry them (an event left empty goes). Return how many rows went."""
    conn = session.connection()
    gone = 0
    for key, step in points:
        result = conn.execute(delete(M).where(M.c.run_id == run_id, M.c.key == key, M.c.step == int(step)))
        gone += int(result.rowcount or 0)
    if gone:
        _drop_empty_metric_events(session, run_id=run_id)
    return gone


def forget_after(session: Session, *, run_id: int, after: int, keep_fits_upto: int | None = None) -> int:
    """Before a resumed attempt, in the caller's write transaction: delete a run's metric rows with
    step > ``after`` and its episodes, make the event log agree (emptied ``metrics`` events and the
    ``episode`` events go), and append a ``status`` event with ``resumed_after_step`` telling live
    clients to cut their series the same way. Return how many metric rows went.

    ``keep_fits_upto``: the fit phases' rows (``april.metrics.FIT_KEY_PREFIXES``) at steps <= it stay
    (:func:`april.pipeline.resume_keeps`: the attempt reuses those fits and will not report them)."""
    conn = session.connection()
    gone_q = delete(M).where(M.c.run_id == run_id, M.c.step > int(after))
    if keep_fits_upto is not None:  # substr, not LIKE: SQLite's LIKE ignores case
        fit = or_(*(func.substr(M.c.key, 1, len(pre)) == pre for pre in FIT_KEY_PREFIXES))
        gone_q = gone_q.where(~and_(M.c.step <= int(keep_fits_upto), fit))
    gone = conn.execute(gone_q)
    conn.execute(delete(EP).where(EP.c.run_id == run_id))
    conn.execute(delete(E).where(E.c.run_id == run_id, E.c.kind == "episode"))
    _drop_empty_metric_events(session, run_id=run_id)
    add_event(session, run_id=run_id, kind="status",
              data={"run_id": run_id, "status": "running", "resumed_after_step": int(after),
                    **({} if keep_fits_upto is None else {"kept_fits_upto": int(keep_fits_upto)})})  # fmt: skip
    return int(gone.rowcount or 0)


def read_metrics_json(
    engine: Engine | Any,
    *,
    run_id: int,
    keys: Sequence[str] = (),
    since_step: int | None = None,
    max_points: int | None = None,
) -> tuple[str, int | None, bool]:
    """A run's series as the JSON text of ``{key: {"steps", "values", "wall_time"}}``, the last step
    and whether any series was downsampled.

    The database builds each array itself (:class:`server.store.dialect.json_agg`), so 100k points cost
    no Python object per point, and in both the rows reach the aggregate in the covering index's order
    ``(key, step, value, wall_time)``, read off ``ix_metric_cover`` without a sort (ties at one step come
    in the same order on both). SQLite's GROUP BY scans that index by itself (an ordered subquery would
    add a temporary B-tree: measured 210 against 115 ms). PostgreSQL's aggregate takes the order of an
    ordered subquery (an ``ORDER BY`` inside each of the three aggregates sorts each group three times:
    98 against 60 ms), and :func:`server.store.dialect.index_order_only` keeps the planner on the index:
    a run's freshly written rows are estimated ~100× too few until autovacuum's ANALYZE, and the plan it
    then picks sorts 100k rows on disk (130-200 ms against 60). Values are rendered as the database
    writes numbers (SQLite: 15 significant digits; PostgreSQL: shortest exact). A series longer than
    ``max_points`` is strided down (every k-th point; the last is kept).
    ``engine``: an Engine, or a Connection to read in its transaction.
    """
    pts = select(M.c.key, M.c.step, M.c.value, M.c.wall_time).where(M.c.run_id == run_id)
    if keys:
        pts = pts.where(M.c.key.in_(list(keys)))
    if since_step is not None:
        pts = pts.where(M.c.step > since_step)
    if engine.dialect.name == "postgresql":
        pts = pts.order_by(M.c.key, M.c.step, M.c.value, M.c.wall_time)
    p = pts.subquery()  # SQLite: no order, so it is flattened into the GROUP BY over the index
    q = (
        select(
            p.c.key,
            json_agg(p.c.step),
            json_agg(p.c.value),
            json_agg(p.c.wall_time),
            func.max(p.c.step),
            func.count(),
        )  # fmt: skip
        .group_by(p.c.key)
        .order_by(p.c.key)
    )
    if isinstance(engine, Engine):
        with engine.connect() as conn, index_order_only(conn):
            rows = conn.execute(q).all()
    else:  # a Connection: read in its transaction
        with index_order_only(engine):
            rows = engine.execute(q).all()
    parts, downsampled = [], False
    for key, steps, values, wall, _last, n in rows:
        if max_points and n > max_points:  # only long series are parsed, strided and re-encoded
            stride = -(-n // max_points)
            cols = [json.loads(c) for c in (steps, values, wall)]
            cut = [c[: n - 1 : stride] + c[-1:] for c in cols]
            steps, values, wall = (json.dumps(c, separators=(",", ":")) for c in cut)
            downsampled = True
        parts.append(f'{json.dumps(key)}:{{"steps":{steps},"values":{values},"wall_time":{wall}}}')
    last = max((r[4] for r in rows), default=None)
    return "{" + ",".join(parts) + "}", last, downsampled


def read_metrics(
    engine: Engine,
    *,
    run_id: int,
    keys: Sequence[str] = (),
    since_step: int | None = None,
    max_points: int | None = None,
) -> tuple[dict[str, dict[str, list[float]]], bool]:
    """:func:`read_metrics_json`, parsed: ``({key: {"steps", "values", "wall_time"}}, downsampled)``."""
    text_, _last, downsampled = read_metrics_json(
        engine, run_id=run_id, keys=keys, since_step=since_step, max_points=max_points
    )
    return json.loads(text_), downsampled


def metric_keys(session: Session, *, run_id: int) -> list[str]:
    """The distinct metric keys a run has reported."""
    return list(
        session.exec(select(Metric.key).where(Metric.run_id == run_id).distinct().order_by(Metric.key))
    )


# --- episodes and artifacts -------------------------------------------------------------------
def add_episodes(session: Session, *, run_id: int, rows: Sequence[dict[str, Any]]) -> None:
    """Insert reported episodes (``phase, index, length, success, data`` JSON text, ``frames_path``)
    and announce them as one ``episode`` event."""
    if not rows:
        return
    for row in rows:
        session.add(Episode(run_id=run_id, **row))
    phases = sorted({str(r["phase"]) for r in rows})
    add_event(
        session, run_id=run_id, kind="episode", data={"run_id": run_id, "count": len(rows), "phases": phases}
    )


def get_episode(session: Session, *, episode_id: int, run_id: int | None = None) -> Episode | None:
    """One episode (of run ``run_id`` when given), or None (also for an episode of another run)."""
    e = session.get(Episode, episode_id)
    return e if e is not None and (run_id is None or e.run_id == run_id) else None


def list_episodes(
    session: Session, *, run_id: int, phase: str | None = None, offset: int = 0, limit: int = 100
) -> list[Episode]:
    """A run's episodes in report order, optionally of one phase."""
    q = select(Episode).where(Episode.run_id == run_id)
    if phase:
        q = q.where(Episode.phase == phase)
    return list(session.exec(q.order_by(col(Episode.id)).offset(offset).limit(limit)))


def upsert_artifact(session: Session, *, run_id: int, name: str, path: str, size: int, sha256: str) -> None:
    """Record (or replace) a run's artifact by name."""
    art = session.exec(select(Artifact).where(Artifact.run_id == run_id, Artifact.name == name)).first()
    if art is None:
        art = Artifact(run_id=run_id, name=name, path=path, size=size, sha256=sha256)
    else:
        art.path, art.size, art.sha256, art.created_at = path, size, sha256, utcnow()
    session.add(art)
    add_event(session, run_id=run_id, kind="artifact", data={"run_id": run_id, "name": name, "size": size})


def list_artifacts(session: Session, *, run_id: int) -> list[Artifact]:
    """A run's artifacts by name."""
    return list(session.exec(select(Artifact).where(Artifact.run_id == run_id).order_by(Artifact.name)))


def get_artifact(session: Session, *, run_id: int, name: str) -> Artifact | None:
    """One artifact of a run by name, or None."""
    return session.exec(select(Artifact).where(Artifact.run_id == run_id, Artifact.name == name)).first()
