"""Metric names (the contract) and the Sink protocol through which the core reports.

The core never knows who listens: it calls ``sink.metric``, ``sink.episode``, ``sink.artifact`` and
``sink.progress``. The server's sink writes them to SQLite; :class:`ConsoleSink` draws a progress
bar; :class:`FileSink` writes JSON lines into a run folder. Database keys and chart ids are the
constants below, so renaming one is a visible, reviewed change.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

log = logging.getLogger(__name__)

# --- phases of the APRiL loop (CleanRL-style named phases; shown on the page) ----------------
PHASE_EXPLORE = "explore"
PHASE_FIT_GP = "fit_gp"
PHASE_FIT_PERCEPTION = "fit_perception"
PHASE_IMAGINE = "imagine"
PHASE_RELABEL = "relabel"
PHASE_UPDATE = "update"
PHASE_EVALUATE = "evaluate"
PHASE_DONE = "done"  # the run's last report: fraction 1, the final message
PHASES = (
    PHASE_EXPLORE,
    PHASE_FIT_GP,
    PHASE_FIT_PERCEPTION,
    PHASE_IMAGINE,
    PHASE_RELABEL,
    PHASE_UPDATE,
    PHASE_EVALUATE,
)

# --- the run's progress: one mapping (phase, fraction of that phase) → fraction of the run --------
# Shares are the measured cost of each phase (issue 22: a perceived run spends about a quarter of its
# time exploring — rendering — and a third fitting the auto-encoder; a gt run is mostly its loop).
# ``PHASE_LOOP`` is the RL loop: imagine, relabel and update (and any fine-tune inside it) share it.
PHASE_LOOP = "loop"
LOOP_PHASES = frozenset({PHASE_IMAGINE, PHASE_RELABEL, PHASE_UPDATE})
Shares = tuple[tuple[str, float], ...]  # the phases in the order the run visits them, with their share
SHARES_PERCEIVED: Shares = (
    (PHASE_EXPLORE, 0.25), (PHASE_FIT_GP, 0.02), (PHASE_FIT_PERCEPTION, 0.35), (PHASE_LOOP, 0.30),
    (PHASE_EVALUATE, 0.08),
)  # fmt: skip
SHARES_GT: Shares = (
    (PHASE_EXPLORE, 0.05), (PHASE_FIT_GP, 0.05), (PHASE_FIT_PERCEPTION, 0.0), (PHASE_LOOP, 0.85),
    (PHASE_EVALUATE, 0.05),
)  # fmt: skip
SHARES_LATENT: Shares = SHARES_PERCEIVED  # one loop (april.pipeline.run): the same phases in the same order


def run_fraction(shares: Shares, phase: str, fraction: float) -> float:
    """The run's fraction done when ``phase`` is ``fraction`` (0-1) done: the shares of the phases
    before it plus its own share times ``fraction``. ``done`` is 1; an unknown phase adds nothing."""
    if phase == PHASE_DONE:
        return 1.0
    key = PHASE_LOOP if phase in LOOP_PHASES else phase
    f = min(max(float(fraction), 0.0), 1.0) if fraction == fraction else 0.0  # NaN → 0
    before = 0.0
    for name, share in shares:
        if name == key:
            return min(before + share * f, 1.0)
        before += share
    return min(before, 1.0) if key == PHASE_EVALUATE else 0.0


class Progress:
    """One run's progress bar, told to its sink: a phase's own fraction (0-1) as the run's
    (:func:`run_fraction` over the run's ``shares``), never below what it told last — the bar only
    moves forward (a fine-tune of the auto-encoder inside the loop, or a resumed phase, holds it
    where it is). :func:`april.pipeline.run` makes one per run and hands it to the phases; a fit run
    on its own (a benchmark) takes none."""

    def __init__(self, sink: Sink, shares: Shares = SHARES_PERCEIVED) -> None:
        self.sink, self.shares, self.floor = sink, shares, 0.0

    def __call__(self, phase: str, fraction: float, message: str = "") -> None:
        f = max(run_fraction(self.shares, phase, fraction), self.floor)
        self.floor = f
        self.sink.progress(phase, f, message)

    def of(self, phase: str) -> PhaseProgress:
        """One phase's reports, ``(its fraction, message)``: what a fit that knows no phases is given."""
        return lambda fraction, message: self(phase, fraction, message)


PhaseProgress = Callable[[float, str], None]  # one phase's report: its own fraction (0-1), a message


def eta_seconds(elapsed_s: float, fraction: float) -> float | None:
    """Seconds left if the rest goes at the pace so far (elapsed × (1 − f) / f); None before 1%."""
    if not (fraction == fraction) or fraction < 0.01 or elapsed_s < 0:
        return None
    return max(elapsed_s * (1.0 - min(fraction, 1.0)) / fraction, 0.0)


def fmt_duration(seconds: float | None) -> str:
    """Seconds → "42 s", "3 m 05 s", "2 h 04 m" (the dashboard's format); "–" when unknown."""
    if seconds is None or not (seconds == seconds) or seconds < 0 or seconds == float("inf"):
        return "–"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    m = s // 60
    if m < 60:
        return f"{m} m {s % 60:02d} s"
    return f"{m // 60} h {m % 60:02d} m"


# --- metric keys ------------------------------------------------------------------------------
# GP dynamics
GP_FIT_S = "gp/fit_s"
GP_NLL = "gp/train_nll"
GP_RMSE_M = "gp/rmse_m"
GP_NLPD = "gp/nlpd"
# A2C
RL_LOSS = "rl/loss"
RL_LOSS_VALUE = "rl/loss_value"
RL_LOSS_POLICY = "rl/loss_policy"
RL_ENTROPY = "rl/entropy"
RL_GRAD_NORM = "rl/grad_norm"
RL_LOG_STD = "rl/log_std"
RL_IMAGINED_LEN = "rl/imagined_len"
RL_IMAGINED_SUCCESS = "rl/imagined_success"
RL_SIM_LEN = "rl/sim_len"
RL_BUFFER_EPISODES = "rl/buffer_episodes"
# perception
PERC_LOSS = "perception/loss"
PERC_LOSS_RECON = "perception/loss_recon"
PERC_LOSS_COND = "perception/loss_cond"
PERC_FRAMES = "perception/frames"  # frames the auto-encoder is fitted on (train + held out)
PERC_ERR_PREFIX = "perception/err_m/"  # + x, y, z, gx, gy, gz: held-out per-axis error (m)
# the keys of the fit phases (fit_gp, fit_perception and its fine-tunes), reported at their own steps
# (0; the fit's epochs), not at RL iterations: a resume keeps or redoes them by phase, not by step
FIT_KEY_PREFIXES = ("gp/", "perception/")
# budget
SIM_EPISODES = "budget/sim_episodes"
SIM_STEPS = "budget/sim_steps"
SIM_RENDERS = "budget/sim_renders"
IMAGINED_STEPS = "budget/imagined_steps"
# evaluation (during training and final)
EVAL_LEN = "eval/avg_len"
EVAL_SUCCESS = "eval/success"
EVAL_ORACLE_LEN = "eval/oracle_len"
# final summary (one point each, at the last step)
FINAL_LEN = "final/avg_len"
FINAL_LEN_STD = "final/std_len"
FINAL_SUCCESS = "final/success"
FINAL_SIM_EPISODES = "final/sim_episodes"
FINAL_WALL_S = "final/wall_s"
FINAL_ORACLE_LEN = "final/oracle_len"

SEMANTIC_NAMES = ("x", "y", "z", "gx", "gy", "gz")


# --- the metric catalogue: what each key means, for people (served at GET /api/metrics/catalogue) --
@dataclass(frozen=True)
class MetricInfo:
    """One metric key as the dashboard shows it: a label, the unit shown (the stored value times
    ``scale``: metres shown in cm, fractions in %), whether lower or higher is better (None: neither,
    e.g. a loss term whose sign means nothing), and a sentence saying what it is.

    ``final``: one point at the end of a run (the run's ``final`` dict, the Compare table's columns);
    ``curve``: offered first as a learning curve on the Compare page."""

    key: str
    label: str
    unit: str
    description: str
    lower_is_better: bool | None = None
    scale: float = 1.0
    final: bool = False
    curve: bool = False


_AXIS = {"x": "gripper x", "y": "gripper y", "z": "gripper z", "gx": "goal x", "gy": "goal y", "gz": "goal z"}
_LEN = "actions to reach the goal, 50 on failure"

CATALOGUE: tuple[MetricInfo, ...] = (
    # the final summary (one point per run)
    MetricInfo(FINAL_LEN, "avg episode length", "steps", f"Mean over the test episodes of the {_LEN}.",
               lower_is_better=True, final=True),
    MetricInfo(FINAL_SUCCESS, "success rate", "%", "Share of test episodes that reached the goal.",
               lower_is_better=False, scale=100.0, final=True),
    MetricInfo(FINAL_LEN_STD, "episode length std", "steps",
               "Standard deviation of the episode length over the test episodes of one run.", final=True),
    MetricInfo(FINAL_SIM_EPISODES, "simulator episodes", "episodes",
               "Episodes run in the simulator to train (exploration and any simulator rollouts): the data cost.",
               lower_is_better=True, final=True),
    MetricInfo(FINAL_WALL_S, "wall time", "s", "Seconds the run took from its start to its final evaluation.",
               lower_is_better=True, final=True),
    MetricInfo(FINAL_ORACLE_LEN, "oracle episode length", "steps",
               "Average episode length of the straight-line reference controller on the same test episodes.",
               final=True),
    # evaluation during training
    MetricInfo(EVAL_LEN, "validation episode length", "steps",
               f"Average {_LEN}, on the validation resets, acting on the run's test-time input.",
               lower_is_better=True, curve=True),
    MetricInfo(EVAL_SUCCESS, "validation success", "%", "Share of validation episodes that reached the goal.",
               lower_is_better=False, scale=100.0, curve=True),
    MetricInfo(EVAL_ORACLE_LEN, "oracle episode length (validation)", "steps",
               "The straight-line reference controller's average episode length on the validation resets."),
    # A2C on imagined episodes
    MetricInfo(RL_LOSS, "A2C loss", "", "The A2C loss (eq. 5) of an update.",
               curve=True),
    MetricInfo(RL_LOSS_VALUE, "value loss", "", "Squared error of the critic against the returns.",
               lower_is_better=True),
    MetricInfo(RL_LOSS_POLICY, "policy loss", "", "The actor's term of the A2C loss (advantage-weighted log-likelihood)."),
    MetricInfo(RL_ENTROPY, "policy entropy", "nats", "Entropy of the Gaussian policy."),
    MetricInfo(RL_GRAD_NORM, "gradient norm", "", "Norm of the A2C gradient before clipping."),
    MetricInfo(RL_LOG_STD, "policy log std", "", "Mean log standard deviation of the Gaussian policy."),
    MetricInfo(RL_IMAGINED_LEN, "imagined episode length", "steps",
               "Average length of the episodes imagined in the GP model.", lower_is_better=True, curve=True),
    MetricInfo(RL_IMAGINED_SUCCESS, "imagined success", "%", "Share of imagined episodes that reached the goal.",
               lower_is_better=False, scale=100.0),
    MetricInfo(RL_SIM_LEN, "simulator episode length", "steps",
               "Average length of the episodes run in the simulator during training.", lower_is_better=True),
    MetricInfo(RL_BUFFER_EPISODES, "replay buffer episodes", "episodes", "Episodes held in the replay buffer."),
    # perception
    MetricInfo(PERC_LOSS, "auto-encoder loss", "", "L = L_r + ω·L_c, the mean over an epoch's training batches.",
               lower_is_better=True, curve=True),
    MetricInfo(PERC_LOSS_RECON, "reconstruction loss", "", "L_r: the decoder's pixel error.", lower_is_better=True),
    MetricInfo(PERC_LOSS_COND, "conditioning loss", "", "L_c: the error of the m conditioned latents against s̄.",
               lower_is_better=True),
    MetricInfo(PERC_FRAMES, "auto-encoder frames", "frames", "Frames the auto-encoder is fitted on (train and held out)."),
    *(
        MetricInfo(PERC_ERR_PREFIX + a, f"perceived {name} error", "cm",
                   f"Held-out mean absolute error of the perceived {name} position.", lower_is_better=True, scale=100.0)
        for a, name in _AXIS.items()
    ),
    # the GP dynamics
    MetricInfo(GP_FIT_S, "GP fit time", "s", "Seconds to fit the GP dynamics model.", lower_is_better=True),
    MetricInfo(GP_NLL, "GP training NLL", "", "Negative marginal log-likelihood of the GP on its training data.",
               lower_is_better=True),
    MetricInfo(GP_RMSE_M, "GP one-step error", "cm", "Root mean squared error of the GP's one-step predictions.",
               lower_is_better=True, scale=100.0, curve=True),
    MetricInfo(GP_NLPD, "GP held-out NLPD", "", "Negative log predictive density on held-out steps.",
               lower_is_better=True),
    # budget
    MetricInfo(SIM_EPISODES, "simulator episodes so far", "episodes", "Simulator episodes run so far.",
               lower_is_better=True),
    MetricInfo(SIM_STEPS, "simulator steps so far", "steps", "Simulator steps taken so far.", lower_is_better=True),
    MetricInfo(SIM_RENDERS, "rendered frames so far", "frames", "Camera frames rendered so far."),
    MetricInfo(IMAGINED_STEPS, "imagined steps so far", "steps", "Steps imagined in the GP model so far."),
)  # fmt: skip
METRICS: dict[str, MetricInfo] = {m.key: m for m in CATALOGUE}


@dataclass
class EpisodeRecord:
    """One episode, enough to replay it in 3-D and to score it.

    Arrays are per step; ``qpos`` has T+1 rows (the start plus one per action), ``actions`` and
    ``rewards`` T rows. ``frames`` (T+1, H, W, 3) uint8 is kept only where asked for.
    """

    phase: str  # "explore", "sim", "imagined", "eval", ...
    index: int
    length: int
    success: bool
    goal: list[float]
    states: list[list[float]]  # s̄ per step (T+1, 6)
    actions: list[list[float]]  # (T, 3)
    rewards: list[float]  # (T,)
    qpos: list[list[float]] = field(default_factory=list)  # (T+1, nq) joint positions
    obstacle: dict[str, list[float]] | None = None  # {"pos": [..], "half_size": [..]}
    perceived: list[list[float]] | None = None  # φ_enc(o_t) per step, (T+1, n)
    frames: np.ndarray | None = None  # (T+1, H, W, 3) uint8, not JSON
    schema: int = 1
    reset_seed: int | None = None  # the env.reset seed it started from (april.splits: which split)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("frames")
        return d


@runtime_checkable
class Sink(Protocol):
    """Where the core reports. Every method must be cheap; batching is the sink's job."""

    def metric(self, key: str, value: float, step: int) -> None: ...

    def episode(self, record: EpisodeRecord) -> None: ...

    def artifact(self, name: str, path: Path) -> None: ...

    def progress(self, phase: str, fraction: float, message: str = "") -> None: ...


def make_durable(sink: Sink) -> None:
    """Everything reported so far is stored before this returns: a sink that batches (the server's,
    a Ray worker's over HTTP) has a ``flush``; one that holds nothing back has none. The loop calls it
    before a checkpoint, which a retry resumes after without running those iterations again: a point
    still in a batch when the worker is killed would be gone for good (issue 35)."""
    flush = getattr(sink, "flush", None)
    if callable(flush):
        flush()


class NullSink:
    """Discards everything (tests, benchmarks)."""

    def metric(self, key: str, value: float, step: int) -> None:
        pass

    def episode(self, record: EpisodeRecord) -> None:
        pass

    def artifact(self, name: str, path: Path) -> None:
        pass

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        pass


class MemorySink(NullSink):
    """Keeps everything in lists; handy in tests and notebooks."""

    def __init__(self) -> None:
        self.metrics: list[tuple[str, float, int]] = []
        self.episodes: list[EpisodeRecord] = []
        self.artifacts: dict[str, Path] = {}
        self.phases: list[tuple[str, float, str]] = []

    def metric(self, key: str, value: float, step: int) -> None:
        self.metrics.append((key, float(value), int(step)))

    def episode(self, record: EpisodeRecord) -> None:
        self.episodes.append(record)

    def artifact(self, name: str, path: Path) -> None:
        self.artifacts[name] = Path(path)

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        self.phases.append((phase, float(fraction), message))

    def last(self, key: str) -> float:
        vals = [v for k, v, _ in self.metrics if k == key]
        if not vals:
            raise KeyError(f"metric {key!r} was never reported")
        return vals[-1]


class FileSink(NullSink):
    """JSON lines in a run folder: metrics.jsonl, episodes.jsonl, artifacts.json, progress.json."""

    def __init__(self, run_dir: str | Path) -> None:
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._metrics = (self.dir / "metrics.jsonl").open("a")
        self._episodes = (self.dir / "episodes.jsonl").open("a")

    def metric(self, key: str, value: float, step: int) -> None:
        self._metrics.write(
            json.dumps({"key": key, "value": float(value), "step": int(step), "t": time.time()}) + "\n"
        )
        self._metrics.flush()

    def episode(self, record: EpisodeRecord) -> None:
        self._episodes.write(json.dumps(record.to_json()) + "\n")
        self._episodes.flush()

    def artifact(self, name: str, path: Path) -> None:
        index = self.dir / "artifacts.json"
        known = json.loads(index.read_text()) if index.exists() else {}
        known[name] = str(path)
        index.write_text(json.dumps(known, indent=1))

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        (self.dir / "progress.json").write_text(
            json.dumps({"phase": phase, "fraction": float(fraction), "message": message})
        )

    def close(self) -> None:
        self._metrics.close()
        self._episodes.close()


class ConsoleSink(NullSink):
    """A tqdm progress bar over the run, with the phase, the time left and the latest key metrics.

    The bar only moves forward (a lower fraction than the last keeps it where it is); the time left
    is elapsed × (1 − f) / f (:func:`eta_seconds`); the last report (``done``) reads "done"."""

    SHOWN = (EVAL_LEN, EVAL_SUCCESS, RL_IMAGINED_LEN, RL_LOSS_VALUE, PERC_LOSS)
    FORMAT = "{desc}{percentage:3.0f}%|{bar}| {elapsed}{postfix}"

    def __init__(self, desc: str = "april") -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(total=1000, desc=desc, unit="‰", dynamic_ncols=True, bar_format=self.FORMAT)
        self._latest: dict[str, float] = {}
        self._t0 = time.monotonic()
        self.fraction = 0.0
        self.left = ""

    def metric(self, key: str, value: float, step: int) -> None:
        if key in self.SHOWN:
            self._latest[key.split("/")[-1]] = float(value)

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        f = min(max(float(fraction), 0.0), 1.0) if fraction == fraction else 0.0
        self.fraction = max(self.fraction, f)
        done = int(round(1000 * self.fraction))
        if phase == PHASE_DONE:
            self.left = "done"
        else:
            self.left = f"{fmt_duration(eta_seconds(time.monotonic() - self._t0, self.fraction))} left"
        self._bar.set_description(f"{phase:>14}")
        shown = ", ".join([self.left, *(f"{k}={v:.3g}" for k, v in self._latest.items())])
        self._bar.set_postfix_str(shown, refresh=False)
        self._bar.update(max(done - self._bar.n, 0))

    def close(self) -> None:
        self._bar.close()


class TeeSink(NullSink):
    """Forwards every call to several sinks."""

    def __init__(self, *sinks: Sink) -> None:
        self.sinks = sinks

    def metric(self, key: str, value: float, step: int) -> None:
        for s in self.sinks:
            s.metric(key, value, step)

    def episode(self, record: EpisodeRecord) -> None:
        for s in self.sinks:
            s.episode(record)

    def artifact(self, name: str, path: Path) -> None:
        for s in self.sinks:
            s.artifact(name, path)

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        for s in self.sinks:
            s.progress(phase, fraction, message)

    def flush(self) -> None:
        for s in self.sinks:
            make_durable(s)
