"""What a run keeps in its folder and reads back (:func:`april.pipeline.run`): the file names, the
device the learner runs on, the checkpoint ``policy.pt`` (networks, optimiser, counters, generator
state and the config that wrote it) with the trained learner read back from it, and the run's last
writes (:func:`write_final`: the test figures, ``final.json`` and the artifacts)."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from april.a2c import A2C
from april.config import A2CConfig, RunConfig, key_dump
from april.files import write_text_whole, written_whole
from april.metrics import (
    FINAL_LEN,
    FINAL_LEN_STD,
    FINAL_ORACLE_LEN,
    FINAL_SIM_EPISODES,
    FINAL_SUCCESS,
    FINAL_WALL_S,
    PHASE_DONE,
    SIM_RENDERS,
    Progress,
    Sink,
    make_durable,
)

if TYPE_CHECKING:
    from april.evaluate import EvalResult

log = logging.getLogger(__name__)

CHECKPOINT = "policy.pt"
EXPLORE_DATA = "explore.npz"
GP_FILE = "gp.pt"
FINAL = "final.json"


def resolve_device(device: str) -> str:
    """`auto` → cuda when torch sees a GPU, else cpu; `cuda` without a GPU is refused."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: 'cuda' was asked for but torch sees no GPU; use device=auto or cpu")
    return device


def config_key(cfg: RunConfig) -> dict[str, Any]:
    """What must match for a checkpoint to be resumed (not name, group, device, threads or resources)."""
    return key_dump(cfg, exclude={"name", "group", "device", "threads", "resources"})


def save_checkpoint(
    run_dir: Path,
    cfg: RunConfig,
    agent: A2C,
    rng: np.random.Generator,
    iteration: int,
    counts: dict[str, int],
    wall_s: float,
) -> Path:
    """Write ``policy.pt`` atomically: networks, optimiser, counters, generator state, config."""
    path = run_dir / CHECKPOINT
    with written_whole(path) as tmp:
        torch.save(
            {
                "iteration": iteration,
                "a2c": agent.state_dict(),
                "rng": json.dumps(rng.bit_generator.state),
                "counts": dict(counts),
                "wall_s": wall_s,
                "config": json.dumps(config_key(cfg), sort_keys=True),
            },
            tmp,
        )
    return path


def load_checkpoint(run_dir: Path, cfg: RunConfig) -> dict[str, Any] | None:
    """The run folder's checkpoint when it exists and was written by the same config, else None."""
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if ckpt.get("config") != json.dumps(config_key(cfg), sort_keys=True):
        log.warning("%s was written by another config; starting afresh", path)
        return None
    ckpt["rng"] = json.loads(ckpt["rng"])
    return ckpt


def load_policy(path: str | Path, device: str = "cpu") -> A2C:
    """The trained learner from a run's ``policy.pt`` (e.g. for the viewer or a re-evaluation)."""
    state = torch.load(Path(path), map_location=device, weights_only=True)["a2c"]
    cfg = A2CConfig.model_validate_json(state["cfg"])
    obs_dim = state["net"]["obs_mean"].shape[0]
    agent = A2C(obs_dim, cfg, device)
    agent.load_state_dict(state)
    return agent


def write_final(
    sink: Sink,
    progress: Progress,
    run_dir: Path,
    cfg: RunConfig,
    agent: A2C,
    rng: np.random.Generator,
    counts: dict[str, Any],
    wall: float,
    result: EvalResult,
    oracle: EvalResult,
    extra_artifacts: tuple[str, ...] = (),
    extra_json: dict[str, Any] | None = None,
) -> dict[str, float]:
    """The evaluate phase's bookkeeping: the FINAL_* metrics (the test figures; never a point of the
    validation EVAL_* curve), the last checkpoint, ``final.json`` and the artifacts announced, and
    the bar at done; returns the final metrics."""
    final = {
        FINAL_LEN: result.avg_len,
        FINAL_LEN_STD: result.std_len,
        FINAL_SUCCESS: result.success_rate,
        FINAL_SIM_EPISODES: float(counts["sim_episodes"]),
        FINAL_WALL_S: wall,
        FINAL_ORACLE_LEN: oracle.avg_len,
    }
    iters = cfg.budget.iterations
    step = max(iters, 1)
    # the test figures go under final/* only: the eval/* curve is the validation resets' (issue 34)
    sink.metric(SIM_RENDERS, counts["renders"], step)
    for key, value in final.items():
        sink.metric(key, value, step)
    make_durable(sink)  # as at every checkpoint: what the resume would skip is stored first
    save_checkpoint(run_dir, cfg, agent, rng, iters, counts, wall)
    sink.artifact(CHECKPOINT, run_dir / CHECKPOINT)
    for name in extra_artifacts:
        sink.artifact(name, run_dir / name)
    summary = {"final": final, "counts": counts, "config": cfg.model_dump(mode="json"), **(extra_json or {})}
    write_text_whole(
        run_dir / FINAL, json.dumps(summary, indent=2, default=float) + "\n"
    )  # whole or not at all
    sink.artifact(FINAL, run_dir / FINAL)
    progress(PHASE_DONE, 1.0, f"avg length {result.avg_len:.2f}, success {result.success_rate:.0%}")
    return final
