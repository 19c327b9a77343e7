"""The APRiL procedure end to end (paper §3.3, §4.1), one run, reported to a Sink.

Read top to bottom; the phases are the names the dashboard shows (``april.metrics.PHASE_*``):

1. **explore**         ``explore.episodes`` random-policy simulator episodes (paper: 15), plus
                        ``explore.perception_episodes`` for the auto-encoder only (image inputs).
2. **fit_gp**          the GP dynamics model D̂ on those transitions (eq. 6-8; skipped by ``use_gp=False``).
3. **fit_perception**  the auto-encoder (eq. 9-11); a no-op for ``input=gt``.
   The exploration episodes, with ``her.k`` HER copies each, seed the replay buffer Ω.
4. loop ``budget.iterations`` times:
   - **imagine**  ``budget.imagined_per_iter`` GP episodes with the current (stochastic) policy,
     plus ``budget.sim_per_iter`` simulator episodes while ``budget.max_sim_episodes`` allows;
   - **relabel**  ``her.k`` HER copies of every new episode; all of them go into Ω;
   - **update**   ``budget.updates_per_iter`` A2C steps on batches from Ω (eq. 2-5, value warm-up);
   - a monitoring evaluation every ``budget.eval_every`` iterations (:func:`monitor`: the
     validation resets, on the run's test-time input); a checkpoint every
     ``budget.checkpoint_every`` (``policy.pt`` in the run folder).
5. **evaluate**        the fixed test set (``budget.eval_episodes``) for the policy and the oracle.

Resuming (``resume=True`` and a ``policy.pt`` whose config matches): exploration data and the GP
are read back from the run folder, the networks, optimiser, counters and generator states from
the checkpoint, and the loop continues after the last checkpointed iteration. The replay buffer is
*not* checkpointed (tens of MB); it is refilled from the exploration episodes and then from fresh
imagined episodes, so a resumed run is valid but not bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from april.a2c import A2C
from april.config import RLInput, RunConfig
from april.envs import make
from april.envs.dataset import Dataset, collect_random, explore_options
from april.episodes import EpisodeBatch
from april.evaluate import Observe, Policy, evaluate, observe_gt, oracle_policy, rollout_sim
from april.metrics import (
    EVAL_LEN,
    EVAL_ORACLE_LEN,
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
    PHASE_EVALUATE,
    PHASE_EXPLORE,
    PHASE_FIT_GP,
    PHASE_FIT_PERCEPTION,
    PHASE_IMAGINE,
    PHASE_RELABEL,
    PHASE_UPDATE,
    RL_BUFFER_EPISODES,
    RL_ENTROPY,
    RL_GRAD_NORM,
    RL_IMAGINED_LEN,
    RL_IMAGINED_SUCCESS,
    RL_LOG_STD,
    RL_LOSS,
    RL_LOSS_POLICY,
    RL_LOSS_VALUE,
    RL_SIM_LEN,
    SHARES_GT,
    SHARES_PERCEIVED,
    SIM_EPISODES,
    SIM_RENDERS,
    SIM_STEPS,
    EpisodeRecord,
    Sink,
    begin_progress,
    report_progress,
)
from april.replay import ReplayBuffer, her_relabel
from april.splits import TRAIN_SEED_BASE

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


def run(cfg: RunConfig, sink: Sink, run_dir: Path, resume: bool = True) -> dict[str, float]:
    """Train and evaluate one APRiL run; return the FINAL_* metrics (see the module doc)."""
    from april.variants import (
        PerceivedObserver,
        SimFrames,
        finetune_perception,
        fit_perception_phase,
        run_latent,
        uses_latent_policy,
    )

    if uses_latent_policy(cfg):  # policy trained on φ_enc of simulator frames (april.variants)
        return run_latent(cfg, sink, run_dir, resume)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    ckpt = load_checkpoint(run_dir, cfg) if resume else None
    wall_before = float(ckpt["wall_s"]) if ckpt else 0.0
    rng = np.random.default_rng(cfg.seed)
    env = make(cfg.env, render=cfg.input != RLInput.gt)
    counts = {"sim_episodes": 0, "sim_steps": 0, "imagined_steps": 0, "renders": 0}

    # --- 1. explore: random-policy simulator episodes (paper §4.1) -------------------------------
    # the progress bar: each phase's share of the run is its measured cost (april.metrics.SHARES_*)
    begin_progress(sink, SHARES_GT if cfg.input == RLInput.gt else SHARES_PERCEIVED,
                   f"{cfg.explore_total} random episodes")  # fmt: skip
    if ckpt and (run_dir / EXPLORE_DATA).exists():
        ds = Dataset.load(run_dir / EXPLORE_DATA)
    else:
        ds = collect_random(
            cfg.env.model_copy(update={"render": cfg.input != RLInput.gt}),
            cfg.explore_total,
            seed=EXPLORE_SEED_BASE + 1000 * cfg.seed,
            progress=lambda f: report_progress(sink, PHASE_EXPLORE, f),
            **(explore_options(cfg.explore) if cfg.input != RLInput.gt else {}),  # gt: no images
        )
        ds.save(run_dir / EXPLORE_DATA)
    rl_ds = ds.first_episodes(cfg.explore.episodes)  # the rest trains the auto-encoder only
    explore_batch = dataset_episodes(rl_ds, cfg.env.max_steps)
    counts.update(sim_episodes=ds.n_episodes, sim_steps=len(ds), renders=ds.renders)

    # --- 2. fit_gp: D̂ on the exploration transitions (eq. 6-8) ---------------------------------
    report_progress(
        sink, PHASE_FIT_GP, 0.0, f"GP on {len(rl_ds)} transitions" if cfg.use_gp else "skipped (use_gp=false)"
    )
    model_env = fit_gp(cfg, rl_ds, env, sink, run_dir, device, reuse=ckpt is not None) if cfg.use_gp else None

    # --- 3. fit_perception: the auto-encoder (eq. 9-11); nothing to do for ground-truth input ---
    report_progress(sink, PHASE_FIT_PERCEPTION, 0.0, "not needed for input=gt" if cfg.input == RLInput.gt else "")
    observe = test_observe = observe_gt
    perception = None
    if cfg.input != RLInput.gt:  # perceived, m = n: trained on s̄, tested on φ_enc(o_t) (april.variants)
        perception, test_observe = fit_perception_phase(
            cfg, ds, sink, run_dir, device, reuse=ckpt is not None
        )
    finetune = perception is not None and cfg.perception.finetune
    kept = SimFrames([], [])  # frames of the RL simulator episodes, to fine-tune on before the test

    # --- the learner and its replay buffer Ω, seeded with the exploration episodes + HER -------
    buffer = ReplayBuffer(
        cfg.replay.capacity, cfg.env.max_steps, 6, 3, cfg.a2c.gamma, failure_tail=cfg.replay.failure_tail
    )
    add_with_her(buffer, explore_batch, cfg, env, rng)
    agent = A2C(obs_dim=6, cfg=cfg.a2c, device=device, seed=cfg.seed)
    start = 0
    if ckpt:
        agent.load_state_dict(ckpt["a2c"])
        rng.bit_generator.state = ckpt["rng"]
        counts.update(ckpt["counts"])
        start = int(ckpt["iteration"])
        log.info("resuming %s at iteration %d of %d", run_dir, start, cfg.budget.iterations)
    else:
        agent.net.set_normalizer(buffer_inputs(buffer, rng))

    # --- 4. the loop: imagine → relabel → update -------------------------------------------------
    iters = cfg.budget.iterations
    for it in range(start, iters):
        frac = it / max(iters, 1)  # of the loop
        step = it + 1
        # imagine: GP episodes with the current stochastic policy, plus any simulator episodes
        report_progress(sink, PHASE_IMAGINE, frac, f"iteration {step}/{iters}")
        new: list[EpisodeBatch] = []
        if model_env is not None and cfg.budget.imagined_per_iter > 0:
            imagined = model_env.rollout(agent.policy(deterministic=False), cfg.budget.imagined_per_iter, rng)
            counts["imagined_steps"] += int(imagined.lengths.sum())
            sink.metric(RL_IMAGINED_LEN, float(imagined.episode_lengths().mean()), step)
            sink.metric(RL_IMAGINED_SUCCESS, float(imagined.success.mean()), step)
            new.append(imagined)
        got = sim_phase(
            env, agent.policy(deterministic=False), cfg, counts, sink, step, observe, record=finetune
        )
        if got is not None:
            sim, recs = got
            kept.add(recs)
            new.append(sim)
        # relabel: HER copies of every new episode; everything enters Ω
        report_progress(sink, PHASE_RELABEL, frac, f"iteration {step}/{iters}")
        for batch in new:
            add_with_her(buffer, batch, cfg, env, rng)
        # update: A2C steps on batches drawn uniformly over the stored steps
        report_progress(sink, PHASE_UPDATE, (it + 0.5) / max(iters, 1), f"iteration {step}/{iters}")
        update_phase(agent, buffer, cfg, rng, sink, step, counts)
        if cfg.budget.eval_every and step % cfg.budget.eval_every == 0 and step < iters:
            monitor(env, agent, cfg, test_observe, sink, step)
        if step % cfg.budget.checkpoint_every == 0 or step == iters:
            save_checkpoint(run_dir, cfg, agent, rng, step, counts, wall_before + time.perf_counter() - t0)

    # §3.2's fine-tuning: the policy never saw φ_enc, so the RL frames are used once, before the test
    if finetune and kept.frames:
        report_progress(sink, PHASE_FIT_PERCEPTION, 1.0, f"fine-tune on {len(kept.frames)} RL episodes")
        perception = finetune_perception(cfg, perception, ds, kept, sink, run_dir, device, 1)
        test_observe = PerceivedObserver(perception, with_gt=False)

    # --- 5. evaluate: the fixed test set, the policy beside the scripted oracle -----------------
    report_progress(sink, PHASE_EVALUATE, 0.0, f"{cfg.budget.eval_episodes} test episodes")
    test_env = make(cfg.env, render=cfg.input != RLInput.gt)
    result = evaluate(
        test_env,
        agent.policy(deterministic=cfg.budget.eval_deterministic),
        cfg.budget.eval_episodes,
        cfg.budget.eval_seed,
        test_observe,
        record=True,
        record_frames=cfg.budget.record_frames,
    )
    oracle = evaluate(test_env, oracle_policy, cfg.budget.eval_episodes, cfg.budget.eval_seed)
    for record in result.records:
        sink.episode(record)
    test_env.close()
    env.close()
    wall = wall_before + time.perf_counter() - t0
    return report_final(sink, run_dir, cfg, agent, rng, iters, counts, wall, result, oracle)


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
    steps, renders) and their mean length logged. Shared by the s̄ loop and the latent-input loop."""
    n_sim = min(cfg.budget.sim_per_iter, cfg.budget.max_sim_episodes - counts["sim_episodes"])
    if n_sim <= 0:
        return None
    seeds = EXPLORE_SEED_BASE + 1000 * cfg.seed + counts["sim_episodes"] + np.arange(n_sim)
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
    budget metrics of this iteration. Shared by the s̄ loop and the latent-input loop."""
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
    """The evaluate phase's bookkeeping, shared by every input variant.

    Reports the FINAL_* metrics (and the last EVAL_* point), checkpoints, writes ``final.json``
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
    sink.metric(EVAL_LEN, result.avg_len, step)
    sink.metric(EVAL_SUCCESS, result.success_rate, step)
    sink.metric(EVAL_ORACLE_LEN, oracle.avg_len, step)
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
    report_progress(sink, PHASE_DONE, 1.0, f"avg length {result.avg_len:.2f}, success {result.success_rate:.0%}")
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
    from april.dynamics import GPDynamics, ModelEnv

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


def dataset_episodes(ds: Dataset, horizon: int) -> EpisodeBatch:
    """The exploration transitions regrouped into whole episodes (an EpisodeBatch, source "sim")."""
    ids = np.unique(ds.episode)
    n = len(ids)
    states = np.zeros((n, horizon + 1, 6))
    actions = np.zeros((n, horizon, 3))
    rewards = np.zeros((n, horizon))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    for b, e in enumerate(ids):
        rows = np.flatnonzero(ds.episode == e)
        j = len(rows)
        states[b, :j] = ds.states[rows]
        states[b, j:] = ds.next_states[rows[-1]]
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
    """What must match for a checkpoint to be resumed (not name, group, device or threads)."""
    return cfg.model_dump(mode="json", exclude={"name", "group", "device", "threads"})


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
    tmp = path.with_suffix(".tmp")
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
    os.replace(tmp, path)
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
    from april.config import A2CConfig

    state = torch.load(Path(path), map_location=device, weights_only=True)["a2c"]
    cfg = A2CConfig.model_validate_json(state["cfg"])
    obs_dim = state["net"]["obs_mean"].shape[0]
    agent = A2C(obs_dim, cfg, device)
    agent.load_state_dict(state)
    return agent


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
