"""One server per database, on either backend (docs/reliability.md, "One owner per database").

- SQLite: the OS file lock on ``<db>.lock`` (:func:`server.lock.acquire_server_lock`).
- PostgreSQL: a session-level advisory lock (``pg_try_advisory_lock``) on a connection of its own,
  held for the server's life. Advisory locks belong to one database of the cluster, and PostgreSQL
  drops a session's locks when its connection ends — a server killed with SIGKILL included, since
  the kernel closes its socket — so, like ``flock``, a lock that can be taken proves its last holder
  gone. The connection's ``application_name`` names the holder, read back from ``pg_stat_activity``
  for the refusal.
"""

from __future__ import annotations

import os
from typing import Any

from sqlalchemy import column, create_engine, func, select, table
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from server.lock import LockHeld, acquire_server_lock

OWNER_LOCK_KEY = 0x4150524C  # "APRL"
# the catalogue views that name a lock's holder
_LOCKS = table("pg_locks", column("pid"), column("locktype"), column("granted"), column("database"),
               column("objid"))  # fmt: skip
_ACTIVITY = table("pg_stat_activity", column("pid"), column("application_name"))
_DATABASES = table("pg_database", column("oid"), column("datname"))


class AdvisoryLock:
    """A held ``pg_try_advisory_lock`` and the connection that holds it; :meth:`release` ends both."""

    def __init__(self, engine: Any, conn: Any) -> None:
        self._engine, self._conn = engine, conn

    @property
    def held(self) -> bool:
        return self._conn is not None

    def release(self) -> None:
        if self._conn is not None:
            try:
                self._conn.execute(select(func.pg_advisory_unlock(OWNER_LOCK_KEY)))
                self._conn.commit()
            except Exception:  # noqa: BLE001 - closing the connection drops the lock anyway
                pass
            finally:
                self._conn.close()
                self._conn = None
                self._engine.dispose()

    def __enter__(self) -> AdvisoryLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _shown(url: str) -> str:
    return make_url(url).render_as_string(hide_password=True)


def acquire_advisory_lock(url: str, label: str) -> AdvisoryLock:
    """The PostgreSQL database's owner lock, or :class:`LockHeld` naming the server that has it."""
    name = f"pid {os.getpid()} ({label})"[:63]  # PostgreSQL keeps 63 bytes of it
    engine = create_engine(url, poolclass=NullPool, connect_args={"application_name": name})
    conn = engine.connect()
    try:
        got = conn.execute(select(func.pg_try_advisory_lock(OWNER_LOCK_KEY))).scalar()
        if got:
            conn.commit()  # the lock is the session's, not the transaction's: it outlives this commit
            return AdvisoryLock(engine, conn)
        this_db = select(_DATABASES.c.oid).where(_DATABASES.c.datname == func.current_database())
        holders = conn.execute(
            select(_ACTIVITY.c.application_name, _ACTIVITY.c.pid)
            .select_from(_LOCKS.join(_ACTIVITY, _ACTIVITY.c.pid == _LOCKS.c.pid))
            .where(_LOCKS.c.locktype == "advisory", _LOCKS.c.granted, _LOCKS.c.objid == OWNER_LOCK_KEY,
                   _LOCKS.c.database == this_db.scalar_subquery())
        ).all()  # fmt: skip
    except BaseException:
        conn.close()
        engine.dispose()
        raise
    conn.close()
    engine.dispose()
    who = ", ".join(f"{app or 'a client'} (backend {pid})" for app, pid in holders) or "another process"
    raise LockHeld(
        f"database {_shown(url)} is already served by {who}: one server per database. Stop that "
        "server, or point APRIL_DATABASE_URL at another database (lock: pg_advisory_lock "
        f"{OWNER_LOCK_KEY})"
    )


def acquire_owner_lock(url: str, db_path: Any, label: str) -> Any:
    """The owner lock of the database at ``url`` (``db_path``: its SQLite file, None otherwise); None
    for an in-memory SQLite database (nobody else can open it)."""
    if url.startswith("postgresql"):
        return acquire_advisory_lock(url, label)
    if db_path is not None:
        return acquire_server_lock(db_path, label)
    return None
