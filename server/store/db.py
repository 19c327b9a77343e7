"""The engine: SQLite (the embedded default) or PostgreSQL, read and write sessions, versioned schema.

Every process (the server and each worker) makes its own engine with :func:`make_engine` from one
URL (``APRIL_DATABASE_URL``): ``sqlite:///…`` or ``postgresql+psycopg://…``. Both give the store the
same two guarantees, each in its dialect's terms:

- **Writes queue, one at a time.** SQLite: :func:`write_session` transactions begin IMMEDIATE, so
  two writers wait on the ``busy_timeout`` instead of failing with "database is locked".
  PostgreSQL: each write transaction first takes the transaction-level advisory lock
  :data:`WRITE_LOCK_KEY`, so writers also go one at a time. That is what keeps the event log's ids
  in commit order on both: a reader that sees event N sees every event below N (the SSE stream's
  resume after an id relies on it; with concurrent writers a PostgreSQL sequence hands out ids in
  one order and commits them in another).
- **A read sees one snapshot.** SQLite in WAL mode (DEFERRED reads never block a writer);
  PostgreSQL reads at REPEATABLE READ (writes at READ COMMITTED, after their lock).

The schema is made once, by :func:`init_db`, before any worker starts. ``schema_version`` holds the
version; :data:`MIGRATIONS` upgrades an older SQLite file in place, so a newer server opens an older
file without losing anything. PostgreSQL support began at version 5: a PostgreSQL database is made
at the current version and has no older versions to migrate (a later migration must be written for
both dialects, in SQLAlchemy expressions).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, event, func, insert, inspect, select, update
from sqlalchemy.engine import Connection
from sqlalchemy.schema import CreateIndex, CreateTable
from sqlmodel import Session, SQLModel, create_engine

from server import models  # noqa: F401  (registers the tables)
from server.models import SchemaVersion

log = logging.getLogger(__name__)

BUSY_TIMEOUT_MS = 30_000
SCHEMA_VERSION = 5
WRITE_LOCK_KEY = 0x41505257  # "APRW": PostgreSQL's transaction-level lock every write takes first


def is_sqlite(engine: Engine | Connection) -> bool:
    return engine.dialect.name == "sqlite"


def make_engine(url: str) -> Engine:
    """An engine for ``url``: SQLite with WAL, a 30 s busy timeout and foreign keys, or PostgreSQL
    (psycopg) with REPEATABLE READ reads and UTC timestamps."""
    # No cap on connections beyond the 20 kept: a sync route's session keeps its connection until its
    # response is serialised, which FastAPI does in the same thread pool; a capped pool let a burst of
    # more clients than connections hold every connection while every thread waited for one, and all
    # requests hung (issue 23). Connections past 20 close when returned.
    if not url.startswith("sqlite"):
        return create_engine(
            url, pool_size=20, max_overflow=-1, pool_pre_ping=True, isolation_level="REPEATABLE READ",
            connect_args={"options": "-c timezone=UTC"},
        )  # fmt: skip
    if url.startswith("sqlite:///") and not url.endswith(":memory:"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url, connect_args={"check_same_thread": False, "timeout": BUSY_TIMEOUT_MS / 1000}, pool_size=20,
        max_overflow=-1,
    )  # fmt: skip

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Autocommit at the driver level: SQLAlchemy's "begin" hook below emits BEGIN itself.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        conn.exec_driver_sql(f"BEGIN {conn.get_execution_options().get('sqlite_begin', 'DEFERRED')}")

    return engine


def writer(engine: Engine) -> Engine:
    """The same engine with write transactions: IMMEDIATE on SQLite (the write lock up front), READ
    COMMITTED on PostgreSQL (each statement sees what the writers before it committed)."""
    if is_sqlite(engine):
        return engine.execution_options(sqlite_begin="IMMEDIATE")
    return engine.execution_options(isolation_level="READ COMMITTED")


def begin_write(conn: Connection) -> None:
    """Take the write lock in ``conn``'s transaction (PostgreSQL; SQLite's BEGIN IMMEDIATE took it)."""
    if is_sqlite(conn):
        return
    conn.execute(select(func.pg_advisory_xact_lock(WRITE_LOCK_KEY)))


@contextmanager
def write_session(engine: Engine) -> Iterator[Session]:
    """A short write transaction: the write lock first (module doc), ``COMMIT`` at the end (rolled
    back on error)."""
    with Session(writer(engine), expire_on_commit=False) as session:
        with session.begin():
            begin_write(session.connection())  # the write lock is held from here on
            yield session


@contextmanager
def read_session(engine: Engine) -> Iterator[Session]:
    """A read-only session (one snapshot, never blocks writers)."""
    with Session(engine, expire_on_commit=False) as session:
        yield session


@contextmanager
def read_connection(engine: Engine) -> Iterator[Connection]:
    """A read-only connection: every statement in it reads one snapshot."""
    with engine.connect() as conn:
        yield conn


# --- schema versions --------------------------------------------------------------------------
def _v2_run_heartbeat_and_episode_frames(conn: Connection) -> None:
    """v2: runs get ``heartbeat_at``; episodes get ``frames_path`` (frames moved to .npz files)."""
    cols = {c["name"] for c in inspect(conn).get_columns("run")}
    if "heartbeat_at" not in cols:
        conn.exec_driver_sql("ALTER TABLE run ADD COLUMN heartbeat_at DATETIME")
    cols = {c["name"] for c in inspect(conn).get_columns("episode")}
    if "frames_path" not in cols:
        conn.exec_driver_sql("ALTER TABLE episode ADD COLUMN frames_path VARCHAR")


def _v3_nullable_value_covering_index(conn: Connection) -> None:
    """v3: ``metric.value`` may be NULL (a NaN or inf the core reported) and the metric index also
    covers value and wall_time, so a run's series are read off the index alone. SQLite cannot relax
    NOT NULL in place, so the table is rebuilt (rows and ids kept)."""
    conn.exec_driver_sql(
        "CREATE TABLE metric_v3 (id INTEGER NOT NULL PRIMARY KEY, run_id INTEGER NOT NULL "
        "REFERENCES run (id) ON DELETE CASCADE, key VARCHAR NOT NULL, step INTEGER NOT NULL, value FLOAT, "
        "wall_time FLOAT NOT NULL)"
    )
    conn.exec_driver_sql(
        "INSERT INTO metric_v3 (id, run_id, key, step, value, wall_time) "
        "SELECT id, run_id, key, step, value, wall_time FROM metric"
    )
    conn.exec_driver_sql("DROP TABLE metric")
    conn.exec_driver_sql("ALTER TABLE metric_v3 RENAME TO metric")
    conn.exec_driver_sql("CREATE INDEX ix_metric_cover ON metric (run_id, key, step, value, wall_time)")


AUTOINCREMENT_TABLES = ("run", "episode", "event")


def _v4_autoincrement_ids(conn: Connection) -> None:
    """v4: run, episode and event ids are AUTOINCREMENT (never reused after a delete). SQLite cannot
    add it in place, so each table is rebuilt from the current model (rows, ids and indexes kept) and
    its sequence starts past every id already handed out, the deleted ones an event still names
    included. Runs with foreign keys off (:func:`init_db`), so rebuilding ``run`` cascades nothing."""
    dialect = conn.dialect
    present = [name for name in AUTOINCREMENT_TABLES if inspect(conn).has_table(name)]
    for name in present:  # a missing one is made by create_all, AUTOINCREMENT already
        table = SQLModel.metadata.tables[name]
        old = {c["name"] for c in inspect(conn).get_columns(name)}  # later versions' columns: defaults
        columns = ", ".join(f'"{c.name}"' for c in table.columns if c.name in old)
        ddl = str(CreateTable(table).compile(dialect=dialect)).strip()
        conn.exec_driver_sql(ddl.replace(f"CREATE TABLE {name} ", f"CREATE TABLE {name}_v4 ", 1))
        conn.exec_driver_sql(f"INSERT INTO {name}_v4 ({columns}) SELECT {columns} FROM {name}")
        conn.exec_driver_sql(f"DROP TABLE {name}")
        conn.exec_driver_sql(f"ALTER TABLE {name}_v4 RENAME TO {name}")
        for index in table.indexes:
            conn.exec_driver_sql(str(CreateIndex(index).compile(dialect=dialect)))
    seen = {
        "run": "SELECT max(id) FROM run",
        "episode": "SELECT max(id) FROM episode",
        "event": "SELECT max(id) FROM event",
    }
    if "event" in present:  # a deleted run is still named by its events
        seen["run"] = (
            "SELECT max(m) FROM (SELECT max(id) AS m FROM run UNION ALL SELECT max(run_id) FROM event "
            "UNION ALL SELECT max(CAST(json_extract(data, '$.run_id') AS INTEGER)) FROM event "
            "WHERE json_valid(data))"
        )
    for name, sql in seen.items():
        if name not in present:
            continue
        top = conn.exec_driver_sql(sql).scalar() or 0
        conn.exec_driver_sql("DELETE FROM sqlite_sequence WHERE name = ?", (name,))
        conn.exec_driver_sql("INSERT INTO sqlite_sequence (name, seq) VALUES (?, ?)", (name, int(top)))
    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
    if broken:
        raise RuntimeError(f"v4 migration: foreign keys broken after the rebuild: {broken[:5]}")


def _v5_metrics_stored_once_and_run_tokens(conn: Connection) -> None:
    """v5: a metric point is stored once. Each ``metric`` row names the ``metrics`` event that
    announced it (``event_id``) and the event keeps only ``{"run_id", "count"}``; the event stream
    reads the points from the table. Runs get ``token_hash`` and ``ingest_seq`` (the ingestion API).
    Existing events are linked to their rows (by run, key and step) and their copies dropped."""
    cols = {c["name"] for c in inspect(conn).get_columns("run")}
    if "token_hash" not in cols:
        conn.exec_driver_sql("ALTER TABLE run ADD COLUMN token_hash VARCHAR")
    if "ingest_seq" not in cols:
        conn.exec_driver_sql("ALTER TABLE run ADD COLUMN ingest_seq INTEGER NOT NULL DEFAULT 0")
    if "event_id" not in {c["name"] for c in inspect(conn).get_columns("metric")}:
        conn.exec_driver_sql("ALTER TABLE metric ADD COLUMN event_id INTEGER")
    conn.exec_driver_sql("CREATE INDEX IF NOT EXISTS ix_metric_event_id ON metric (event_id)")
    if not inspect(conn).has_table("event"):
        return
    rows = conn.exec_driver_sql("SELECT id, run_id, data FROM event WHERE kind = 'metrics'").fetchall()
    for event_id, run_id, raw in rows:
        try:
            data = json.loads(raw)
        except ValueError:
            continue
        points = data.get("points") if isinstance(data, dict) else None
        if not isinstance(points, list):
            continue
        if points:
            conn.exec_driver_sql(
                "UPDATE metric SET event_id = ? WHERE run_id = ? AND key = ? AND step = ? AND event_id IS NULL",
                [(event_id, run_id, p[0], int(p[1])) for p in points],
            )
        slim = {"run_id": data.get("run_id", run_id), "count": len(points)}
        conn.exec_driver_sql("UPDATE event SET data = ? WHERE id = ?", (json.dumps(slim), event_id))


# version → the step that brings a database from version-1 to version.
MIGRATIONS: dict[int, Callable[[Connection], None]] = {
    2: _v2_run_heartbeat_and_episode_frames,
    3: _v3_nullable_value_covering_index,
    4: _v4_autoincrement_ids,
    5: _v5_metrics_stored_once_and_run_tokens,
}


@contextmanager
def _foreign_keys_off(engine: Engine) -> Iterator[Connection]:
    """A connection (IMMEDIATE transactions) with foreign keys off: a table rebuild's DROP TABLE must
    not cascade to the rows that reference it. The pragma only takes effect outside a transaction, so
    it is set on the driver connection before SQLAlchemy begins one, and set back after."""
    with writer(engine).connect() as conn:
        driver = conn.connection.driver_connection
        driver.execute("PRAGMA foreign_keys=OFF")  # type: ignore[union-attr]  # sqlite3's connection (SQLite-only migrations)
        try:
            yield conn
        finally:
            if conn.in_transaction():
                conn.rollback()
            driver.execute("PRAGMA foreign_keys=ON")  # type: ignore[union-attr]  # as above


def schema_version(engine: Engine) -> int | None:
    """The version recorded in the database, or None for a database without the table."""
    with engine.connect() as conn:
        if not inspect(conn).has_table("schema_version"):
            return None
        version = conn.execute(select(SchemaVersion.version).where(SchemaVersion.id == 1)).scalar()
        return None if version is None else int(version)


def init_db(engine: Engine) -> int:
    """Create or upgrade the schema to :data:`SCHEMA_VERSION`; return the version found before (0: new).

    A fresh file gets every table at the current version. An older file is migrated step by step
    (each in its own IMMEDIATE transaction), then any table added since is created.
    """
    found = schema_version(engine)
    with engine.connect() as conn:
        has_runs = inspect(conn).has_table("run")
    if found is None:
        found = 1 if has_runs else 0  # a file from before the version table was v1
    if found > SCHEMA_VERSION:
        raise RuntimeError(
            f"database schema version {found} is newer than this server's {SCHEMA_VERSION}: "
            "upgrade april-lab, or point APRIL_DATABASE_URL at another file"
        )
    if found == 0:
        SQLModel.metadata.create_all(engine)
    elif found < SCHEMA_VERSION and not is_sqlite(engine):
        raise RuntimeError(
            f"database schema version {found} on {engine.dialect.name}: versions before 5 only ever "
            "existed as SQLite files, so there is no migration for it; point APRIL_DATABASE_URL at a new database"
        )
    else:
        for version in range(found + 1, SCHEMA_VERSION + 1):
            with _foreign_keys_off(engine) as conn, conn.begin():
                MIGRATIONS[version](conn)
            log.info("migrated database schema %d → %d", version - 1, version)
        SQLModel.metadata.create_all(engine)  # tables new since `found`; existing ones are kept
    with writer(engine).begin() as conn:
        begin_write(conn)
        table = SchemaVersion.__table__
        if conn.execute(update(table).where(table.c.id == 1).values(version=SCHEMA_VERSION)).rowcount == 0:
            conn.execute(insert(table).values(id=1, version=SCHEMA_VERSION))
    return found
