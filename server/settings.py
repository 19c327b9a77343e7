"""Server settings: pydantic-settings read from ``APRIL_*`` environment variables (or a ``.env`` file).

Every field has a default that works on a laptop: the database is ``experiments.db`` at the repo
root, artifacts go to ``artifacts/`` beside it, the API binds 127.0.0.1:8000 and viser 8080.
Binding anything but loopback requires ``APRIL_TOKEN`` (checked by :func:`Settings.check`).
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

REPO_ROOT = Path(__file__).resolve().parent.parent
WEB_DIST = REPO_ROOT / "web" / "dist"
MIN_TOKEN_LENGTH = 16
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "[::1]"})


class Settings(BaseSettings):
    """Everything the server reads from its environment (prefix ``APRIL_``)."""

    model_config = SettingsConfigDict(env_prefix="APRIL_", env_file=".env", extra="ignore")

    database_url: str = Field(
        f"sqlite:///{REPO_ROOT / 'experiments.db'}",
        description="SQLAlchemy URL of the SQLite database (made at first start).",
    )
    artifacts_dir: Path = Field(
        REPO_ROOT / "artifacts", description="Folder for run logs, checkpoints and episode frames."
    )
    host: str = Field("127.0.0.1", description="Bind address; anything but loopback needs a token.")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port of the API and the web UI.")
    viser_port: int = Field(8080, ge=0, le=65535, description="Port of the viser 3-D viewer.")
    viewer: bool = Field(True, description="Start the 3-D viewer (if server.viewer is installed).")
    executor: Literal["local", "ray"] = Field("local", description="Where runs execute.")
    ray_address: str | None = Field(None, description="Ray cluster address for the `ray` executor.")
    concurrency: int = Field(1, ge=1, le=256, description="Runs executing at once (1 on 2 cores).")
    dispatcher: bool = Field(True, description="Run the job dispatcher in this server process.")
    worker_nice: int = Field(
        10,
        ge=0,
        le=19,
        description="How much nicer (Unix niceness, added to the server's own, at most 19) the local "
        "executor's worker processes run than the server: training takes the CPU the dashboard leaves, and "
        "the dashboard answers while runs train (0: the server's priority). See docs/reliability.md.",
    )
    poll_s: float = Field(0.25, gt=0.0, le=10.0, description="Dispatcher poll interval in seconds.")
    cancel_grace_s: float = Field(3.0, ge=0.0, le=60.0, description="SIGTERM→SIGKILL grace on cancel.")
    token: str | None = Field(
        None,
        description=f"API token (at least {MIN_TOKEN_LENGTH} characters); required for every route but "
        "/api/health.",
    )
    cors_origins: list[str] = Field(default_factory=list, description="Allowed CORS origins (none: off).")
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="Host header names answered besides the loopback ones (`*`: any). Empty: loopback names "
        "only when bound to loopback; any host when bound elsewhere (a token is required there).",
    )
    max_body_bytes: int = Field(
        1 << 20, ge=1024, le=1 << 30, description="Largest request body accepted (bigger: 413)."
    )
    web_dist: Path = Field(WEB_DIST, description="Built web UI served at / when the folder exists.")
    threads: int = Field(
        4,
        ge=1,
        le=256,
        description="Threads serving blocking routes (database reads) at once; more only contend.",
    )
    inline_reads: bool = Field(
        True,
        description="Answer the polled reads (runs list, one run, metrics, a compare table already computed) on "
        "the event loop itself instead of a thread: each is one short read transaction (WAL readers never wait "
        "for a writer), and the hand-over to a thread and back cost more CPU than the read (docs/reliability.md, "
        "Load). A new compare table (its bootstrap) is always computed in the thread pool.",
    )
    log_tail_lines: int = Field(40, ge=1, le=10_000, description="Log lines kept in a failed run's error.")
    # --- workers on other machines (the ingestion API, docs/server.md "Workers anywhere") ---------
    public_url: str | None = Field(
        None,
        description="The dashboard's URL as workers reach it (`http://dashboard:8000`); none: "
        "`http://127.0.0.1:<port>` (workers on this machine).",
    )
    worker_reports: Literal["auto", "direct", "http"] = Field(
        "auto",
        description="How workers report: `direct` writes the database file (the local executor's "
        "default), `http` the ingestion API with a run token (the ray executor's workers always do).",
    )
    worker_give_up_s: float = Field(
        60.0,
        gt=0.0,
        le=86_400.0,
        description="How long an HTTP worker retries while the dashboard is away before failing its run.",
    )
    max_upload_bytes: int = Field(
        1 << 30,
        ge=1024,
        le=1 << 40,
        description="Largest file a worker may upload (checkpoints, frames).",
    )
    ray_cpus_per_thread: float = Field(
        1.0,
        gt=0.0,
        le=64.0,
        description="Ray CPUs a run asks for per torch thread (`threads` in its config).",
    )
    ray_gpus_per_run: float = Field(
        0.0,
        ge=0.0,
        le=16.0,
        description="Ray GPUs a run with `device` auto asks for (fractional allowed; "
        "`device=cuda` asks for at least 1; `cpu`: none).",
    )

    @field_validator("token")
    @classmethod
    def _token_long_enough(cls, v: str | None) -> str | None:
        if v is not None and len(v) < MIN_TOKEN_LENGTH:
            raise ValueError(
                f"APRIL_TOKEN is {len(v)} characters: use at least {MIN_TOKEN_LENGTH} "
                "(e.g. `python -c 'import secrets; print(secrets.token_urlsafe(24))'`)"
            )
        return v

    @property
    def db_path(self) -> Path | None:
        """The SQLite file behind ``database_url`` (None for in-memory)."""
        prefix = "sqlite:///"
        if not self.database_url.startswith(prefix) or self.database_url.endswith(":memory:"):
            return None
        return Path(self.database_url.removeprefix(prefix))

    @property
    def loopback(self) -> bool:
        """Whether ``host`` is a loopback address (or ``localhost``)."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def check(self) -> None:
        """Refuse settings that would expose the API: a non-loopback host without a token."""
        if not self.loopback and not self.token:
            raise ValueError(
                f"APRIL_HOST={self.host} is not loopback: set APRIL_TOKEN to a secret so every "
                "route but /api/health requires it, or bind 127.0.0.1"
            )

    def host_allowed(self, host: str) -> bool:
        """Whether a request's ``Host`` name (port stripped) is one this server answers."""
        if host in LOOPBACK_NAMES or host.endswith(".localhost") or _is_loopback_ip(host):
            return True
        if "*" in self.allowed_hosts or host in self.allowed_hosts:
            return True
        return not self.allowed_hosts and not self.loopback  # bound elsewhere: the token guards

    def dashboard_url(self) -> str:
        """Where workers send their reports."""
        if self.public_url:
            return self.public_url.rstrip("/")
        host = self.host if self.loopback and self.host != "localhost" else "127.0.0.1"
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.port}"

    def reports_over_http(self) -> bool:
        """Whether this server's workers use the ingestion API (the ray executor's always do)."""
        return self.executor == "ray" or self.worker_reports == "http"

    def run_dir(self, run_id: int) -> Path:
        """The artifacts folder of one run: ``<artifacts_dir>/<run_id>``."""
        return Path(self.artifacts_dir) / str(run_id)


def _is_loopback_ip(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
