"""OS file locks that prove who owns what: one server per database, one worker per run.

``flock`` locks belong to an open file and the kernel drops them when the holder dies (kill -9,
OOM, a crash), so a lock that can be taken is proof its last holder is gone, with no heartbeat to
guess from and no stale file to clean up.

- :func:`acquire_server_lock`: held by a server for its whole life. A second server on the same
  database *file* is refused before it touches the database, whatever name it reaches the file by
  (a symlink, a hard link, a bind mount, ``/./``): the lock is ``flock`` on the database file
  itself, so it belongs to the file's inode, not to a path. Beside it ``<real path>.lock`` (the
  symlinks resolved) holds the owner's pid and label for the error message; where a second name
  leads elsewhere (a hard link in another folder) the owner's pid is read from ``/proc/locks``.
  SQLite's own locks are POSIX ``fcntl`` locks, which on Linux never conflict with ``flock``.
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
    """An exclusive ``flock`` on ``path`` (a server's: and on its database file); released by
    :meth:`release` or when the process ends."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self._fds = path, [fd]

    @property
    def held(self) -> bool:
        return bool(self._fds)

    def release(self) -> None:
        while self._fds:
            fd = self._fds.pop()
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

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
    """The label file beside the database, its symlinks resolved (``a/link.db`` → ``b/x.db.lock``)."""
    return Path(os.path.realpath(db_path) + ".lock")


def flock_holders(fd: int) -> list[int]:
    """The pids ``/proc/locks`` names as holding a ``flock`` on the file open as ``fd`` (Linux;
    [] where it cannot be read)."""
    st = os.fstat(fd)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    pids = []
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return []
    for line in lines:
        parts = line.split()
        if "->" in parts:  # a waiter, not a holder
            continue
        if len(parts) >= 6 and parts[1] == "FLOCK" and parts[5].lower() == dev:
            pids.append(int(parts[4]))
    return pids


def acquire_server_lock(db_path: Path, label: str) -> FileLock:
    """The database file's server lock, or :class:`LockHeld` naming the server that has it (module
    doc: the lock is on the file, however it is named)."""
    db_path = Path(db_path)
    path = server_lock_path(db_path)
    real = Path(os.path.realpath(db_path))
    real.parent.mkdir(parents=True, exist_ok=True)
    # the database file itself (an empty file is a new SQLite database): its inode is the owner's
    db_fd = os.open(real, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(db_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        pids = flock_holders(db_fd)
        os.close(db_fd)
        named = holder(path)
        if pids and not named.startswith(f"pid {pids[0]} "):
            named = f"pid {pids[0]}"  # reached by another name (a hard link): its label file is elsewhere
        same = "" if str(real) == str(db_path) else f" (the file {real})"
        raise LockHeld(
            f"database {db_path}{same} is already served by {named or 'another process'}: one server per "
            "database file. Stop that server, or point APRIL_DATABASE_URL at another file"
        ) from None
    except BaseException:
        os.close(db_fd)
        raise
    lock = try_lock(path, label)
    if lock is None:  # the database is another file now (replaced) but its old owner lives on
        os.close(db_fd)
        raise LockHeld(
            f"database {db_path} is already served by {holder(path) or 'another process'}: one server per "
            f"database file. Stop that server, or point APRIL_DATABASE_URL at another file (lock: {path})"
        )
    lock._fds.append(db_fd)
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
