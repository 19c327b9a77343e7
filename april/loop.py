"""The training loop's phases and bookkeeping (the loop itself is :func:`april.pipeline.run`): a
simulator phase, an update phase, monitoring, the final report, the GP fit, HER, checkpoints and
the run folder's file names. Nothing here depends on where the policy's input comes from
(:class:`april.variants.Inputs`), so :mod:`april.variants` can use these pieces too.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from april.a2c import A2C
from april.config import A2CConfig, RunConfig
from april.envs.dataset import Dataset
from april.episodes import EpisodeBatch
from april.evaluate import Observe, Policy, evaluate, rollout_sim
from april.files import written_whole
from april.gp import GPDynamics
from april.metrics import (
    EVAL_LEN,
    EVAL_SUCCESS,
    FINAL_LEN,
    FINAL_LEN_STD,
    FINAL_ORACLE_LEN,
    FINAL_SIM_EPISODES,
    FINAL_SUCCESS,
    FINAL_WALL_S,
    GP_FIT_S,
    GP_NLL,
    IMAGINED_STEPS,
    PHASE_DONE,
    RL_BUFFER_EPISODES,
    RL_ENTROPY,
    RL_GRAD_NORM,
    RL_LOG_STD,
    RL_LOSS,
    RL_LOSS_POLICY,
    RL_LOSS_VALUE,
    RL_SIM_LEN,
    SIM_EPISODES,
    SIM_RENDERS,
    SIM_STEPS,
    EpisodeRecord,
    Sink,
    report_progress,
)
from april.model_env import ModelEnv
from april.replay import ReplayBuffer, her_relabel
from april.splits import TRAIN_SEED_BASE, train_seed

log = logging.getLogger(__name__)

CHECKPOINT = "policy.pt"
EXPLORE_DATA = "explore.npz"
GP_FILE = "gp.pt"
FINAL = "final.json"
EXPLORE_SEED_BASE = TRAIN_SEED_BASE  # training resets (april.splits): clear of validation and test
_UPDATE_LOG = {
    "loss": RL_LOSS,
    "loss_value": RL_LOSS_VALUE,
    "loss_policy": RL_LOSS_POLICY,
    "entropy": RL_ENTROPY,
    "grad_norm": RL_GRAD_NORM,
    "log_std": RL_LOG_STD,
}


def monitor(env: Any, agent: A2C, cfg: RunConfig, observe: Observe, sink: Sink, step: int) -> Any:
    """A monitoring evaluation (``budget.eval_every``): ``budget.eval_every_episodes`` episodes from
    ``budget.monitor_seed`` (the validation resets, never the test ones), acting on ``observe``, the
    run's test-time input (a perceived run: render → encode → act), so the ``eval/*`` curve shows
    what the final test measures. Reports ``eval/avg_len`` and ``eval/success`` at ``step``."""
    result = evaluate(
        env,
        agent.policy(deterministic=cfg.budget.eval_deterministic),
        cfg.budget.eval_every_episodes,
        cfg.budget.monitor_seed,
        observe,
    )
    sink.metric(EVAL_LEN, result.avg_len, step)
    sink.metric(EVAL_SUCCESS, result.success_rate, step)
    return result


def sim_phase(
    env: Any,
    policy: Policy,
    cfg: RunConfig,
    counts: dict[str, Any],
    sink: Sink,
    step: int,
    observe: Observe,
    record: bool,
    inputs: bool = False,
) -> tuple[EpisodeBatch, list[EpisodeRecord]] | None:
    """This iteration's simulator episodes (``budget.sim_per_iter``, while ``max_sim_episodes``
    allows; None once it is spent): rolled out with :func:`~april.evaluate.rollout_sim` (``record``:
    frames too; ``inputs``: the batch holds the policy inputs), counted in ``counts`` (episodes,
    steps, renders) and their mean length logged."""
    n_sim = min(cfg.budget.sim_per_iter, cfg.budget.max_sim_episodes - counts["sim_episodes"])
    if n_sim <= 0:
        return None
    seeds = train_seed(cfg.seed, counts["sim_episodes"]) + np.arange(n_sim)  # april.splits: training resets
    before = env.renders
    sim, recs = rollout_sim(env, policy, seeds, observe, record=record, record_frames=n_sim, inputs=inputs)
    counts["renders"] += env.renders - before
    counts["sim_episodes"] += sim.size
    counts["sim_steps"] += int(sim.lengths.sum())
    sink.metric(RL_SIM_LEN, float(sim.episode_lengths().mean()), step)
    return sim, recs


def update_phase(
    agent: A2C,
    buffer: ReplayBuffer,
    cfg: RunConfig,
    rng: np.random.Generator,
    sink: Sink,
    step: int,
    counts: dict[str, Any],
) -> None:
    """update: ``budget.updates_per_iter`` A2C steps on uniform batches from Ω, then the loss and
    budget metrics of this iteration."""
    stats: dict[str, float] = {}
    for _ in range(cfg.budget.updates_per_iter):
        stats = agent.update(buffer.sample(cfg.a2c.batch_size, rng))
    for name, value in stats.items():
        sink.metric(_UPDATE_LOG[name], value, step)
    sink.metric(RL_BUFFER_EPISODES, len(buffer), step)
    sink.metric(SIM_EPISODES, counts["sim_episodes"], step)
    sink.metric(SIM_STEPS, counts["sim_steps"], step)
    sink.metric(IMAGINED_STEPS, counts["imagined_steps"], step)


def report_final(
    sink: Sink,
    run_dir: Path,
    cfg: RunConfig,
    agent: A2C,
    rng: np.random.Generator,
    iters: int,
    counts: dict[str, Any],
    wall: float,
    result: Any,
    oracle: Any,
    extra_artifacts: tuple[str, ...] = (),
    extra_json: dict[str, Any] | None = None,
) -> dict[str, float]:
    """The evaluate phase's bookkeeping.

    Reports the FINAL_* metrics (the test figures; never a point of the validation EVAL_* curve), checkpoints, writes ``final.json``
    and announces the artifacts; returns the final metrics.
    """
    final = {
        FINAL_LEN: result.avg_len,
        FINAL_LEN_STD: result.std_len,
        FINAL_SUCCESS: result.success_rate,
        FINAL_SIM_EPISODES: float(counts["sim_episodes"]),
        FINAL_WALL_S: wall,
        FINAL_ORACLE_LEN: oracle.avg_len,
    }
    step = max(iters, 1)
    # the test figures go under final/* only: the eval/* curve is the validation resets' (issue 34)
    sink.metric(SIM_RENDERS, counts["renders"], step)
    for key, value in final.items():
        sink.metric(key, value, step)
    save_checkpoint(run_dir, cfg, agent, rng, iters, counts, wall)
    sink.artifact(CHECKPOINT, run_dir / CHECKPOINT)
    for name in extra_artifacts:
        sink.artifact(name, run_dir / name)
    summary = {"final": final, "counts": counts, "config": cfg.model_dump(mode="json"), **(extra_json or {})}
    _write_json(run_dir / FINAL, summary)
    sink.artifact(FINAL, run_dir / FINAL)
    report_progress(
        sink, PHASE_DONE, 1.0, f"avg length {result.avg_len:.2f}, success {result.success_rate:.0%}"
    )
    return final


# --- the pieces the loop above calls ----------------------------------------------------------


def resolve_device(device: str) -> str:
    """`auto` → cuda when torch sees a GPU, else cpu; `cuda` without a GPU is refused."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: 'cuda' was asked for but torch sees no GPU; use device=auto or cpu")
    return device


def fit_gp(cfg: RunConfig, ds: Dataset, env: Any, sink: Sink, run_dir: Path, device: str, reuse: bool) -> Any:
    """Fit (or, when resuming, load) the GP dynamics and wrap it as an imagined-rollout env."""
    path = run_dir / GP_FILE
    if reuse and path.exists():
        gp = GPDynamics.load(path, device=device)
    else:
        t = time.perf_counter()
        gp = GPDynamics.from_dataset(ds, cfg.gp, device=device)
        sink.metric(GP_FIT_S, time.perf_counter() - t, 0)
        if gp.train_loss:
            sink.metric(GP_NLL, gp.train_loss[-1], 0)
        gp.save(path)
    sink.artifact(GP_FILE, path)
    return ModelEnv(gp, env)


def dataset_episodes(ds: Dataset, horizon: int, inputs: np.ndarray | None = None) -> EpisodeBatch:
    """The exploration transitions regrouped into whole episodes (an EpisodeBatch, source "sim").

    With ``inputs`` (N, D), one per transition, the episodes hold those instead of s̄; the step after
    the last action has no input of its own (no frame), so it repeats the last one."""
    ids = np.unique(ds.episode)
    n = len(ids)
    states = np.zeros((n, horizon + 1, 6 if inputs is None else inputs.shape[1]))
    actions = np.zeros((n, horizon, 3))
    rewards = np.zeros((n, horizon))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    for b, e in enumerate(ids):
        rows = np.flatnonzero(ds.episode == e)
        j = len(rows)
        states[b, :j] = ds.states[rows] if inputs is None else inputs[rows]
        states[b, j:] = ds.next_states[rows[-1]] if inputs is None else inputs[rows[-1]]
        actions[b, :j] = ds.actions[rows]
        rewards[b, :j] = ds.rewards[rows]
        lengths[b], success[b] = j, bool(ds.terminals[rows[-1]])
    return EpisodeBatch(states, actions, rewards, lengths, success, "sim")


def add_with_her(
    buffer: ReplayBuffer, batch: EpisodeBatch, cfg: RunConfig, env: Any, rng: np.random.Generator
) -> None:
    """Put ``batch`` and its ``her.k`` relabelled copies (when HER is enabled) into Ω."""
    buffer.add(batch)
    if cfg.her.enabled and cfg.her.k > 0:
        buffer.add(her_relabel(batch, cfg.her.k, rng, env.compute_reward, env.is_success))


def buffer_inputs(buffer: ReplayBuffer, rng: np.random.Generator, n: int = 4096) -> np.ndarray:
    """A uniform sample of stored inputs (for the input normaliser)."""
    return buffer.sample(n, rng).states


def _config_key(cfg: RunConfig) -> dict[str, Any]:
    """What must match for a checkpoint to be resumed (not name, group, device, threads or resources)."""
    return cfg.model_dump(mode="json", exclude={"name", "group", "device", "threads", "resources"})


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
                "config": json.dumps(_config_key(cfg), sort_keys=True),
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
    if ckpt.get("config") != json.dumps(_config_key(cfg), sort_keys=True):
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


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
