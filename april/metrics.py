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
PHASES = (
    PHASE_EXPLORE,
    PHASE_FIT_GP,
    PHASE_FIT_PERCEPTION,
    PHASE_IMAGINE,
    PHASE_RELABEL,
    PHASE_UPDATE,
    PHASE_EVALUATE,
)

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
    """A tqdm progress bar over the run, with the phase and the latest key metrics."""

    SHOWN = (EVAL_LEN, EVAL_SUCCESS, RL_IMAGINED_LEN, RL_LOSS_VALUE, PERC_LOSS)

    def __init__(self, desc: str = "april") -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(total=1000, desc=desc, unit="‰", dynamic_ncols=True)
        self._latest: dict[str, float] = {}

    def metric(self, key: str, value: float, step: int) -> None:
        if key in self.SHOWN:
            self._latest[key.split("/")[-1]] = float(value)

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        done = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self._bar.set_description(f"{phase:>14}")
        self._bar.set_postfix({k: f"{v:.3g}" for k, v in self._latest.items()}, refresh=False)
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
