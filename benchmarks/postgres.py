"""A real PostgreSQL server for a test run and ``april bench server``, made from the machine's
binaries in a temporary folder: ``initdb`` then ``pg_ctl start`` on a free loopback port, trust
authentication for the ``postgres`` role, stopped and removed at the end.

PostgreSQL refuses to run as root (``initdb: cannot be run as root``), and ``.ci/run`` runs as root
on a fresh machine. Run as root, the server runs as an unprivileged account instead: ``nobody``
(present on every Debian and Ubuntu system; ``APRIL_PG_USER`` names another). Its folder is made
under the system temp dir (world-traversable, unlike pytest's ``/tmp/pytest-of-root``, which is 0700)
and handed to that account; each binary is started with ``subprocess``'s ``user=``/``group=`` (a
setuid/setgid in the child), so nothing needs ``su``, ``sudo`` or ``runuser``. Not root: it runs as
the current user. Clients connect over TCP on 127.0.0.1, so root's test process needs no access to
the server's socket folder.

Where the binaries are missing or the server does not start, :class:`PostgresUnavailable` says why
(the tests that need it then fail with that reason; ``scripts/setup-system.sh`` installs the
binaries).
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path
from typing import Any

# PostgreSQL 15 here (/usr/lib/postgresql/15/bin, linked from /usr/local/bin); any recent one works.
SEARCH = ("/usr/local/bin", *sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True), "/usr/bin")
FAST = {"fsync": "off", "synchronous_commit": "off", "full_page_writes": "off"}  # tests: no durability needed


class PostgresUnavailable(RuntimeError):
    """PostgreSQL cannot be started here (the message says why and what to do)."""


def binary(name: str) -> str:
    for folder in SEARCH:
        path = Path(folder) / name
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    found = shutil.which(name)
    if found:
        return found
    raise PostgresUnavailable(
        f"PostgreSQL's {name} is not installed (looked in {', '.join(SEARCH)} and PATH): run "
        "scripts/setup-system.sh as root (apt-get install postgresql), or put the binaries on PATH"
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresServer:
    """One PostgreSQL server in a temporary folder (module doc); a context manager."""

    def __init__(self, settings: dict[str, str] | None = None) -> None:
        self.settings = dict(FAST if settings is None else settings)
        self.port = 0
        self.root: Path | None = None
        self._as: dict[str, Any] = {}
        self._names = itertools.count(1)

    # --- running the binaries as the right account ---------------------------------------------
    def _account(self) -> dict[str, Any]:
        if os.geteuid() != 0:
            return {}
        name = os.environ.get("APRIL_PG_USER", "nobody")
        try:
            pw = pwd.getpwnam(name)
        except KeyError:
            raise PostgresUnavailable(
                f"running as root, PostgreSQL needs an unprivileged account to run as, and {name!r} does "
                "not exist: create one (useradd --system april-pg) and set APRIL_PG_USER=april-pg"
            ) from None
        return {"user": pw.pw_uid, "group": pw.pw_gid, "extra_groups": []}

    def _run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        assert self.root is not None
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LC_ALL": "C", "LANG": "C", "TZ": "UTC"}
        try:
            done = subprocess.run(args, cwd=self.root, env=env, capture_output=True, text=True, timeout=timeout,
                                  **self._as)  # fmt: skip
        except (OSError, subprocess.TimeoutExpired) as e:
            raise PostgresUnavailable(f"{Path(args[0]).name} could not run: {e}") from e
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip()[-1500:]
            raise PostgresUnavailable(f"{Path(args[0]).name} exited {done.returncode}: {tail}")
        return done

    # --- lifecycle -----------------------------------------------------------------------------------
    def start(self) -> PostgresServer:
        initdb, pg_ctl = binary("initdb"), binary("pg_ctl")
        self._as = self._account()
        self.root = Path(tempfile.mkdtemp(prefix="april-pg-", dir=tempfile.gettempdir()))
        if self._as:
            os.chown(self.root, self._as["user"], self._as["group"])
        os.chmod(self.root, 0o700)
        data = self.root / "data"
        self._run(
            initdb, "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-instructions"
        )
        self.port = _free_port()
        opts = [f"-p {self.port}", f"-k {self.root}", "-c listen_addresses=127.0.0.1", "-c max_connections=200",
                *(f"-c {k}={v}" for k, v in self.settings.items())]  # fmt: skip
        try:
            self._run(pg_ctl, "-D", str(data), "-l", str(self.root / "server.log"), "-o", " ".join(opts),
                      "-w", "-t", "60", "start")  # fmt: skip
        except PostgresUnavailable as e:
            raise PostgresUnavailable(f"{e}\n--- server.log ---\n{self.log_tail()}") from None
        return self

    def log_tail(self, chars: int = 2000) -> str:
        try:
            return (self.root / "server.log").read_text(errors="replace")[-chars:] if self.root else ""
        except OSError:
            return ""

    def stop(self) -> None:
        if self.root is None:
            return
        try:
            if self.port:
                self._run(binary("pg_ctl"), "-D", str(self.root / "data"), "-m", "immediate", "-w", "stop")
        except PostgresUnavailable:
            pass
        finally:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None

    def __enter__(self) -> PostgresServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- databases -----------------------------------------------------------------------------------
    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{database}"

    def create_database(self, prefix: str = "april") -> str:
        """A fresh, empty database; its SQLAlchemy URL."""
        import psycopg

        name = f"{prefix}_{os.getpid()}_{next(self._names)}"
        with psycopg.connect(
            f"host=127.0.0.1 port={self.port} user=postgres dbname=postgres", autocommit=True
        ) as c:
            c.execute(f'CREATE DATABASE "{name}" TEMPLATE template0')
        return self.url(name)

    def drop_database(self, url: str) -> None:
        import psycopg

        name = url.rsplit("/", 1)[1]
        with psycopg.connect(
            f"host=127.0.0.1 port={self.port} user=postgres dbname=postgres", autocommit=True
        ) as c:
            c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
