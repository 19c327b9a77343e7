"""SQLModel tables and API shapes: runs, metrics, episodes, artifacts, events (DESIGN.md "Data").

The family habit of the full-stack FastAPI template: ``RunBase`` (shared columns) →
``Run(table=True)`` (the row) → ``RunPublic`` (what the API returns). A run's whole RunConfig is
kept as JSON in ``run.config``; the fields the UI filters and groups by (env, input, n, m, ω, seed,
group) are copied into their own indexed columns when the run is made.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, field_validator
from pydantic import Field as PField
from sqlalchemy import Column, Index, Text, UniqueConstraint
from sqlmodel import Field, SQLModel

from april.config import RunConfig
from april.metrics import CATALOGUE


def utcnow() -> datetime:
    """Now, timezone-aware UTC."""
    return datetime.now(UTC)


class RunStatus(StrEnum):
    """The job state machine: queued → running → succeeded | failed | cancelled (| interrupted)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"
    interrupted = "interrupted"  # the server died under it; re-queued at the next start


TERMINAL = frozenset({RunStatus.succeeded, RunStatus.failed, RunStatus.cancelled})


class RunBase(SQLModel):
    """Columns shared by the table and the API: identity and the denormalised config fields."""

    name: str = Field(max_length=200)
    group: str = Field(default="", max_length=200, index=True)
    env: str = Field(index=True)
    input: str = Field(index=True)
    n: int | None = Field(default=None, index=True)
    m: int | None = Field(default=None, index=True)
    omega: float | None = Field(default=None, index=True)
    seed: int = 0


class Run(RunBase, table=True):
    """One run: its config, where it stands in the queue, its progress and final metrics.

    Ids are AUTOINCREMENT (never reused after a delete: a link, a client or an event naming run 7
    never means a later run)."""

    __table_args__ = {"sqlite_autoincrement": True}

    id: int | None = Field(default=None, primary_key=True)
    config: str = Field(sa_column=Column(Text, nullable=False))  # RunConfig JSON
    status: str = Field(default=RunStatus.queued, index=True)
    created_at: datetime = Field(default_factory=utcnow, index=True)
    started_at: datetime | None = None
    finished_at: datetime | None = None
    error: str | None = Field(default=None, sa_column=Column(Text))
    phase: str = ""
    progress: float = 0.0
    message: str = ""
    executor: str = ""
    worker: str = ""  # pid (local) or task id (ray)
    attempts: int = 0
    cancel_requested: bool = False
    final: str | None = Field(default=None, sa_column=Column(Text))  # JSON dict of final metrics
    heartbeat_at: datetime | None = None
    # The ingestion API (server/api/routes/ingest.py): sha256 of the current attempt's run token (the
    # token itself is only ever in the worker's job), and the last batch sequence number stored.
    token_hash: str | None = None
    ingest_seq: int = Field(default=0, sa_column_kwargs={"server_default": "0"})


class RunPublic(RunBase):
    """A run as the API returns it (config and final metrics parsed)."""

    # every field is in every answer: the schema says so (web/src/api_types.ts has no optional fields)
    model_config = {"json_schema_serialization_defaults_required": True}  # type: ignore[assignment]  # a plain dict where SQLModel declares its own config type

    id: int
    status: RunStatus
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    error: str | None
    phase: str
    progress: float
    message: str
    executor: str
    worker: str
    attempts: int
    cancel_requested: bool
    final: dict[str, float | None] | None
    config: dict[str, Any] | None = Field(
        description="The run's RunConfig; null in lists asked for with config=false."
    )

    @field_validator("final", "config", mode="before")
    @classmethod
    def _parse_json(cls, v: Any) -> Any:
        return json.loads(v) if isinstance(v, str) else v


class RunsPublic(SQLModel):
    """A page of runs and the total count matching the filter."""

    data: list[RunPublic]
    count: int


class MetricPoint(NamedTuple):
    """One metric point, the same order everywhere: sink → store → table → SSE → page."""

    key: str
    step: int
    value: float | None  # None: NaN or inf (JSON has neither)
    t: float  # wall time (unix seconds)


class Metric(SQLModel, table=True):
    """One metric point (key, step, value) of a run; keys are the names in april/metrics.py.

    Stored once: the ``metrics`` event that announced it holds no copy, the row names the event
    (``event_id``) and the event stream reads the points from here (:func:`server.store.crud.events_after`)."""

    # Covering: a run's series are read straight off the index, in key, step order.
    __table_args__ = (Index("ix_metric_cover", "run_id", "key", "step", "value", "wall_time"),)

    id: int | None = Field(default=None, primary_key=True)
    run_id: int = Field(foreign_key="run.id", ondelete="CASCADE")
    key: str
    step: int
    value: float | None  # None: the core reported NaN or inf
    wall_time: float
    event_id: int | None = Field(default=None, index=True)  # the `metrics` event announcing it


class MetricSeries(BaseModel):
    """Columnar points of one key: ``steps[i]`` goes with ``values[i]`` and ``wall_time[i]``."""

    steps: list[int]
    values: list[float | None] = Field(description="null: the core reported NaN or inf at that step.")
    wall_time: list[float]


class Message(BaseModel):
    """An error other than a validation error: what went wrong, in one sentence."""

    detail: str


class MetricsPublic(BaseModel):
    """Metric series of a run by key, the last step seen and whether series were downsampled."""

    run_id: int
    series: dict[str, MetricSeries]
    last_step: int | None
    downsampled: bool


class Episode(SQLModel, table=True):
    """One reported episode: its summary columns plus the full trajectory as JSON."""

    __table_args__ = (
        Index("ix_episode_run_phase_index", "run_id", "phase", "index"),
        {"sqlite_autoincrement": True},
    )

    id: int | None = Field(default=None, primary_key=True)
    run_id: int = Field(foreign_key="run.id", ondelete="CASCADE")
    phase: str
    index: int
    length: int
    success: bool
    data: str = Field(sa_column=Column(Text, nullable=False))  # EpisodeRecord.to_json()
    frames_path: str | None = None  # .npz under the run's artifacts folder
    created_at: datetime = Field(default_factory=utcnow)


class EpisodePublic(BaseModel):
    """An episode as the API returns it; ``trajectory`` is the EpisodeRecord JSON when asked for."""

    id: int
    run_id: int
    phase: str
    index: int
    length: int
    success: bool
    frames_path: str | None
    trajectory: dict[str, Any] | None = None


class Artifact(SQLModel, table=True):
    """A file a run produced (checkpoint, frames, evaluation): path, size and sha256."""

    __table_args__ = (UniqueConstraint("run_id", "name", name="uq_artifact_run_name"),)

    id: int | None = Field(default=None, primary_key=True)
    run_id: int = Field(foreign_key="run.id", ondelete="CASCADE", index=True)
    name: str
    path: str
    size: int
    sha256: str
    created_at: datetime = Field(default_factory=utcnow)


class ArtifactPublic(BaseModel):
    """An artifact's record (the bytes are at ``GET /api/runs/{id}/artifacts/{name}``)."""

    name: str
    size: int
    sha256: str
    created_at: datetime


class Event(SQLModel, table=True):
    """The event log behind SSE: status changes, progress, metric batches. ``id`` is the SSE id,
    AUTOINCREMENT: never reused, so a client resuming after id N never misses a newer event."""

    __table_args__ = {"sqlite_autoincrement": True}

    id: int | None = Field(default=None, primary_key=True)
    run_id: int | None = Field(default=None, index=True)
    kind: str  # "status" | "progress" | "metrics" | "episode" | "artifact"
    data: str = Field(sa_column=Column(Text, nullable=False))
    created_at: float


class SchemaVersion(SQLModel, table=True):
    """One row: the schema version this database has been migrated to."""

    __tablename__ = "schema_version"

    id: int = Field(default=1, primary_key=True)
    version: int


class SweepCreate(BaseModel):
    """A grid over dotted config fields, expanded (cartesian product) into runs sharing ``group``.

    ``grid`` maps a dotted field to its values, e.g. ``{"perception.omega": [0, 0.5, 1],
    "seed": [0, 1, 2]}``; ``base`` is the config every point starts from. ``preset`` instead expands
    a paper table (``table2`` or ``table3``) over ``seeds``. One of the two is needed (the schema
    says so too: issue 35).
    """

    model_config = ConfigDict(
        json_schema_extra={"anyOf": [{"required": ["grid"], "properties": {"grid": {"minProperties": 1}}},
                                     {"required": ["preset"], "properties": {"preset": {"type": "string"}}}]},
    )  # fmt: skip
    group: str = ""
    base: RunConfig = RunConfig()
    grid: dict[str, list[Any]] = {}
    preset: str | None = None
    seeds: list[int] = []
    split: Literal["validation", "test"] | None = PField(
        default=None,
        description="The resets every run's final evaluation reads (april.splits). Default: a grid compares "
        "settings, so `validation` (budget.eval_seed moved there, the episodes capped at its size); a "
        "preset is a paper table, so `test`. `test` keeps the base's evaluation as it is.",
    )


class SweepPublic(BaseModel):
    """The runs a sweep made."""

    group: str
    count: int
    runs: list[RunPublic]


# --- the ingestion API (workers anywhere report over HTTP) --------------------------------------
# A JSON body's integers stay within I-JSON's exact range (RFC 7493 §2.2: ±(2**53 − 1), what every
# JSON reader, a browser's included, holds exactly; a bound beyond it is one a double cannot state, so
# the schema and the validation disagreed at the edge, issue 35). Path and query integers keep int64.
JSON_INT_MAX = 2**53 - 1

# An artifact's name (a file under the run's folder): '/'-separated parts of ASCII letters, digits and
# ``._+=,@-``, none '.', '..' or starting '..', nothing absolute or starting '~', at most 255 characters
# (so no part over a file system's 255 bytes). The schema's pattern is the check itself
# (server.api.routes.artifacts.check_name), so the two cannot disagree (issue 35).
_NAME_PART = r"(?:[A-Za-z0-9_+=,@-][A-Za-z0-9._+=,@-]*|\.[A-Za-z0-9_+=,@-][A-Za-z0-9._+=,@-]*)"
ARTIFACT_NAME_PATTERN = rf"^{_NAME_PART}(?:/{_NAME_PART})*$"
ARTIFACT_NAME_MAX = 255


class EpisodeIn(BaseModel):
    """One reported episode: summary columns, the trajectory JSON, its frames file (a name under the
    run folder, uploaded first through ``PUT …/files/{name}``)."""

    phase: str = PField(max_length=100)
    index: int = PField(ge=0, le=JSON_INT_MAX)
    length: int = PField(ge=0, le=JSON_INT_MAX)
    success: bool
    data: dict[str, Any]
    frames: str | None = PField(default=None, max_length=300)


class ProgressIn(BaseModel):
    """A phase update: phase, fraction done (0-1) and a message."""

    phase: str = PField(max_length=100)
    fraction: float = PField(ge=0.0, le=1.0, allow_inf_nan=False)
    message: str = PField(default="", max_length=2000)


class ArtifactIn(BaseModel):
    """An artifact to record; its bytes were uploaded to ``PUT …/files/{name}`` first."""

    name: str = PField(min_length=1, max_length=ARTIFACT_NAME_MAX, pattern=ARTIFACT_NAME_PATTERN)
    size: int = PField(ge=0)
    sha256: str = PField(min_length=64, max_length=64)


class IngestBatch(BaseModel):
    """What a worker reports in one request. ``seq`` counts the attempt's batches from 1; a batch
    whose ``seq`` was already stored (a retry after a lost reply) is acknowledged and not stored
    again. ``resume_after`` (first batch of a resumed attempt): drop what the run reported past the
    checkpoint's step first, but the fit phases' rows up to ``resume_keep_fits_upto``.
    ``replace_upto``: a point at a step <= it replaces a stored one."""

    seq: int = PField(ge=1, le=JSON_INT_MAX)
    metrics: list[tuple[str, int, float | None, float]] = PField(
        default=[], max_length=100_000, description="MetricPoints: [key, step, value, wall_time]."
    )
    episodes: list[EpisodeIn] = PField(default=[], max_length=1000)
    progress: list[ProgressIn] = PField(default=[], max_length=1000)
    artifacts: list[ArtifactIn] = PField(default=[], max_length=1000)
    resume_after: int | None = PField(default=None, ge=-1, le=JSON_INT_MAX)
    resume_keep_fits_upto: int | None = PField(default=None, ge=-1, le=JSON_INT_MAX)
    replace_upto: int | None = PField(default=None, ge=-1, le=JSON_INT_MAX)


class IngestReply(BaseModel):
    """``stored`` false: this seq was stored before (a retry); ``cancel_requested``: stop the run."""

    seq: int
    stored: bool
    cancel_requested: bool
    dropped: int = 0  # metric points a `resume_after` dropped


class RunStart(BaseModel):
    """What a worker reads first: the run's config and which attempt it executes."""

    run_id: int
    attempt: int
    config: dict[str, Any]
    ingest_seq: int


class RunFile(BaseModel):
    """A file of a run's folder on the dashboard (a worker's resume downloads them)."""

    name: str
    size: int


class FinishIn(BaseModel):
    """A worker's outcome: ``succeeded`` with the final metrics, or ``failed`` with why."""

    status: Literal["succeeded", "failed"]
    final: dict[str, float | None] | None = None
    error: str | None = PField(default=None, max_length=200_000)


# --- the metric catalogue (april.metrics.CATALOGUE): keys, labels and units served to the page ------
MetricKey = Literal[tuple(m.key for m in CATALOGUE)]  # type: ignore[valid-type]  # a Literal built at import from the catalogue


class MetricInfoPublic(BaseModel):
    """One metric key as the dashboard shows it (:class:`april.metrics.MetricInfo`): the value shown is
    the stored one times ``scale``, in ``unit``; ``lower_is_better`` null where neither is better."""

    key: MetricKey
    label: str
    unit: str
    description: str
    lower_is_better: bool | None
    scale: float
    final: bool = PField(description="One point at the end of a run (a key of the run's `final`).")
    curve: bool = PField(description="Offered first as a learning curve on the Compare page.")


class MetricCatalogue(BaseModel):
    """Every metric key the core reports, in the catalogue's order (final summary first)."""

    metrics: list[MetricInfoPublic]
