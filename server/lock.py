"""OS file locks that prove who owns what: one server per database, one worker per run.

``flock`` locks belong to an open file and the kernel drops them when the holder dies (kill -9,
OOM, a crash), so a lock that can be taken is proof its last holder is gone, with no heartbeat to
guess from and no stale file to clean up.

- :func:`acquire_server_lock` (``<database>.lock``): held by a server for its whole life. A second
  server on the same file is refused before it touches the database.
- :func:`acquire_run_lock` (``<run folder>/.worker.lock``): held by the worker executing a run. The
  server re-queues a run left ``running`` only once this lock can be taken (its worker is gone), and
  a worker starts the core only once it holds it (no two workers ever execute one run).

Each lock file holds its holder's pid and a label, read back to name the holder in an error.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path


class LockHeld(RuntimeError):
    """The lock is held by another live process (the message names it)."""


class FileLock:
    """An exclusive ``flock`` on ``path``; released by :meth:`release` or when the process ends."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self._fd = path, fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None  # type: ignore[assignment]

    def __enter__(self) -> FileLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def holder(path: Path) -> str:
    """What the lock file says about its holder ('pid 123 (april serve …)'), or '' when unreadable."""
    try:
        return Path(path).read_text(errors="replace").strip()[:200]
    except OSError:
        return ""


def try_lock(path: Path, label: str) -> FileLock | None:
    """Take the lock now, writing ``pid <pid> (<label>)`` into the file; None if another holds it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    os.set_inheritable(fd, False)  # a spawned worker must not keep the server's lock alive
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} ({label})\n".encode(), 0)
    return FileLock(path, fd)


def is_locked(path: Path) -> bool:
    """Whether a live process holds the lock on ``path`` (False when the file does not exist)."""
    if not Path(path).exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing drops the probe's shared lock
    return False


def abandoned(path: Path) -> bool:
    """Whether the lock on ``path`` was taken and its holder is gone: the file exists and no live
    process holds it (a process that is killed drops its ``flock``). A missing file is no proof."""
    return Path(path).exists() and not is_locked(path)


def server_lock_path(db_path: Path) -> Path:
    return Path(str(db_path) + ".lock")


def acquire_server_lock(db_path: Path, label: str) -> FileLock:
    """The database's server lock, or :class:`LockHeld` naming the server that has it."""
    path = server_lock_path(db_path)
    lock = try_lock(path, label)
    if lock is None:
        who = holder(path) or "another process"
        raise LockHeld(
            f"database {db_path} is already served by {who}: one server per database file. Stop that "
            f"server, or point APRIL_DATABASE_URL at another file (lock: {path})"
        )
    return lock


def run_lock_path(run_dir: Path) -> Path:
    return Path(run_dir) / ".worker.lock"


def acquire_run_lock(run_dir: Path, label: str, wait_s: float = 0.0) -> FileLock:
    """The run's worker lock, waiting up to ``wait_s`` (a previous worker flushing before it exits);
    :class:`LockHeld` naming the worker that still has it."""
    path = run_lock_path(run_dir)
    deadline = time.monotonic() + wait_s
    while True:
        lock = try_lock(path, label)
        if lock is not None:
            return lock
        if time.monotonic() >= deadline:
            raise LockHeld(f"another worker still executes this run: {holder(path) or 'unknown'}")
        time.sleep(0.1)
