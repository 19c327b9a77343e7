"""The RL input variants of the paper's Tables 2 and 3 (§3.3, §4.1, §4.2), beside the gt pipeline.

What the policy sees, and what it is trained on:

- ``gt``: s̄, trained on GP + simulator episodes with HER (:mod:`april.pipeline`).
- ``perceived`` with m = n, ω > 0 (fully semantic, §3.3 first case): the policy is trained exactly
  as ``gt`` (on s̄, with GP and HER; it never sees an image), the auto-encoder is fitted on the
  exploration frames, and at test time the policy acts on φ_enc(o_t) (:func:`fit_perception_phase`
  gives the pipeline its test-time ``observe``).
- *latent inputs* (:func:`run_latent`), where the policy is trained on φ_enc of simulator frames:
  ``perceived`` with m < n (partially semantic), ``perceived`` with ω = 0 (unconditioned, as
  Lange & Riedmiller [11]) and ``gt+perceived`` (s̄ concatenated with an unconditioned latent, as
  Finn et al. [13]). The auto-encoder is fitted on the exploration frames and then frozen (so the
  inputs stored in the replay buffer keep their meaning). Every training episode runs in the
  simulator: render → encode → act. Ω and the GP get every exploration episode, the
  perception-only ones too (``perception.latent_replay_all``): the run has paid for them.

  **HER** relabels the goal coordinates of the input: for ``perceived`` with m = 6 and ω > 0 the
  latent dims 3:6 (the perceived goal, metres) take the perceived gripper position (dims 0:3) of a
  later step, and the rewards are recomputed with the env's ``compute_reward`` on those perceived
  coordinates; for ``gt+perceived`` dims 3:6 are s̄'s goal. With ω = 0 or m < 6 no input dims
  are known to be the goal, so HER is off (the paper: "no HER possible").

  **The GP contributes only where the input holds s̄ or its perceived copy** (``gt+perceived``,
  and ``perceived`` with m = 6, ω > 0), and only with ``perception.latent_gp`` (default on): an
  imagined episode starts from the input of a real simulator start frame (its gripper and goal
  dims), the GP imagines the semantic dims 0:6, and the other dims stay at that start frame's
  encoding (the GP has no images). The GP knows nothing of the obstacle, so those episodes teach
  reaching, and only the simulator episodes show what the obstacle does. With ω = 0 (no semantic
  dims) the GP cannot be used at all.

  **Held dims** (``perception.hold_free``, default on, only where GP episodes enter): since an
  imagined episode holds the dims 6: at its start frame's encoding, the simulator and test
  episodes hold them there too — the policy input is φ_enc(o_t)'s semantic dims beside φ_enc(o_0)'s
  others (:func:`holds_free`). Left moving, they told the policy something in the simulator that
  they never told it in the GP, and the n = 8, m = 6 policy scored 19.93 steps instead of 13.40
  (seed 0, reach_obstacle; an 80-iteration policy trained with them moving: 17.08, and 13.77
  with them frozen at test only). What the free dims carry about a scene that does not move (the
  box) is kept; what they carry about the moving arm is lost.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from april.config import RLInput, RunConfig
from april.envs.dataset import Dataset, explore_options, recorded_options
from april.episodes import EpisodeBatch
from april.evaluate import Observe, Policy, evaluate, oracle_policy
from april.loop import (
    EXPLORE_DATA,
    EXPLORE_SEED_BASE,
    add_with_her,
    buffer_inputs,
    dataset_episodes,
    fit_gp,
    load_checkpoint,
    report_final,
    resolve_device,
    save_checkpoint,
    sim_phase,
    update_phase,
)
from april.metrics import (
    PERC_FRAMES,
    PHASE_EVALUATE,
    PHASE_EXPLORE,
    PHASE_FIT_GP,
    PHASE_FIT_PERCEPTION,
    PHASE_IMAGINE,
    PHASE_RELABEL,
    PHASE_UPDATE,
    RL_IMAGINED_LEN,
    RL_IMAGINED_SUCCESS,
    SHARES_LATENT,
    EpisodeRecord,
    Sink,
    begin_progress,
    report_progress,
)
from april.perception import ARTIFACT_MODEL, PerceptionModel, train_perception

log = logging.getLogger(__name__)


def uses_latent_policy(cfg: RunConfig) -> bool:
    """True when the policy is trained on encoder outputs (see the module doc)."""
    p = cfg.perception
    if cfg.input == RLInput.gt_perceived:
        return True
    return cfg.input == RLInput.perceived and (p.m < p.n or p.omega == 0.0)


def latent_her(cfg: RunConfig) -> bool:
    """Whether HER can relabel the input's goal dims 3:6 (see the module doc)."""
    if not cfg.her.enabled or cfg.her.k == 0:
        return False
    if cfg.input == RLInput.gt_perceived:
        return True
    return cfg.input == RLInput.perceived and cfg.perception.m >= 6 and cfg.perception.omega > 0.0


def latent_gp(cfg: RunConfig) -> bool:
    """Whether GP-imagined episodes can (and may) enter a latent-input run (see the module doc)."""
    if not (cfg.use_gp and cfg.perception.latent_gp and cfg.budget.imagined_per_iter > 0):
        return False
    return latent_her(cfg.model_copy(update={"her": cfg.her.model_copy(update={"enabled": True, "k": 1})}))


def holds_free(cfg: RunConfig) -> bool:
    """Whether the input dims 6: hold the episode's first-frame encoding (``perception.hold_free``).

    Only where GP episodes enter (:func:`latent_gp`): the GP imagines dims 0:6 and cannot move the
    others, so imagined episodes hold them at their start frame's encoding; holding them in the
    simulator and test episodes too gives the policy one meaning for them (see the module doc).
    """
    return cfg.perception.hold_free and latent_gp(cfg)


def imagine_latent(
    model_env: Any, policy: Policy, starts: np.ndarray, rng: np.random.Generator
) -> EpisodeBatch:
    """GP episodes in input space: dims 0:6 imagined from ``starts`` (B, D), dims 6: held fixed."""
    n, horizon = len(starts), model_env.max_steps
    aux = starts[:, 6:]
    states = np.zeros((n, horizon + 1, starts.shape[1]))
    actions = np.zeros((n, horizon, 3))
    rewards = np.zeros((n, horizon))
    lengths = np.zeros(n, dtype=np.int64)
    s = model_env.reset(n, rng, starts=starts[:, 0:3], goals=starts[:, 3:6])
    states[:, 0] = np.concatenate([s, aux], axis=1)
    for t in range(horizon):
        active = ~model_env.done
        if not active.any():
            break
        a = np.zeros((n, 3))
        a[active] = np.clip(policy(states[active, t]), -1.0, 1.0)
        s, r, _, _, _ = model_env.step(a)
        actions[active, t], rewards[active, t] = a[active], r[active]
        lengths[active] += 1
        states[:, t + 1] = np.concatenate([s, aux], axis=1)
    filled = int(lengths.max()) if n else 0
    states[:, filled + 1 :] = states[:, filled : filled + 1]  # padding repeats the last state
    return EpisodeBatch(states, actions, rewards, lengths, model_env.terminated.copy(), "gp")


def input_dim(cfg: RunConfig) -> int:
    if cfg.input == RLInput.gt:
        return 6
    return cfg.perception.n + (6 if cfg.input == RLInput.gt_perceived else 0)


def perception_groups(ds: Dataset) -> np.ndarray:
    """Episode id of every frame of ``ds.perception_frames()`` (main frames, then goal re-renders)."""
    return np.concatenate([ds.episode, np.repeat(ds.episode, ds.resamples_per_step)])


def fit_perception(
    cfg: RunConfig, ds: Dataset, sink: Sink, run_dir: Path | None, device: str = "cpu"
) -> tuple[PerceptionModel, dict[str, Any]]:
    """Phase ``fit_perception``: the auto-encoder on the exploration frames (eq. 9-11)."""
    frames, states = ds.perception_frames()
    sink.metric(PERC_FRAMES, float(len(frames)), 0)
    return train_perception(
        frames,
        states,
        cfg.perception,
        sink,
        seed=cfg.seed,
        groups=perception_groups(ds),
        out_dir=run_dir,
        device=device,
    )


class PerceivedObserver:
    """``observe`` for the perceived variants: φ_enc(o_t), or [s̄, φ_enc(o_t)] for gt+perceived.

    With ``hold`` (:func:`holds_free`) the input dims 6: are the first frame's encoding for the
    whole episode; :meth:`begin_episode` (called by the rollouts at every reset) starts a new one.
    """

    def __init__(self, model: PerceptionModel, with_gt: bool, hold: bool = False) -> None:
        self.model, self.with_gt, self.hold = model, with_gt, hold
        self._held: np.ndarray | None = None
        self._last: np.ndarray | None = None  # the last input before holding (for latent_of)

    def begin_episode(self) -> None:
        self._held = None

    def inputs(self, images: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The policy inputs of many frames (N, D), nothing held: φ_enc(o), or [s̄, φ_enc(o)]."""
        z = self.model.encode(images)
        return np.concatenate([states, z], axis=1) if self.with_gt else z

    def held(self, batch: EpisodeBatch) -> EpisodeBatch:
        """Episodes of :meth:`inputs` with this observer's dims held (:func:`hold_episodes`), if it holds."""
        return hold_episodes(batch) if self.hold else batch

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if "image" not in obs:
            raise ValueError("a perceived input needs an env that renders (env.render=true)")
        x = self.inputs(obs["image"][None], obs["state"][None])[0]
        if self.hold:
            self._last = x.copy()
            if self._held is None:
                self._held = x[6:].copy()
            x[6:] = self._held
        return x

    def latent_of(self, x: np.ndarray) -> np.ndarray:
        """φ_enc(o_t) of the frame behind a policy input this observer just made (recorded per episode).

        With ``hold`` that is the frame's own encoding, not the held dims the policy saw.
        """
        src = self._last if self.hold and self._last is not None else x
        return src[6:] if self.with_gt else src


def hold_episodes(batch: EpisodeBatch) -> EpisodeBatch:
    """``batch`` with every episode's input dims 6: set to its first step's (in place; see holds_free)."""
    batch.states[:, :, 6:] = batch.states[:, 0:1, 6:]
    return batch


def fit_perception_phase(
    cfg: RunConfig, ds: Dataset, sink: Sink, run_dir: Path, device: str = "cpu", reuse: bool = False
) -> tuple[PerceptionModel, Observe]:
    """The pipeline's ``fit_perception`` seam for ``perceived`` with m = n: the model and test observe.

    With ``reuse`` (a resumed run) the run folder's ``perception.pt`` is loaded instead of refitted.
    """
    path = Path(run_dir) / ARTIFACT_MODEL
    if reuse and path.exists():
        model = PerceptionModel.load(path, device=device)
        sink.artifact(ARTIFACT_MODEL, path)
    else:
        model, _ = fit_perception(cfg, ds, sink, run_dir, device)
    return model, PerceivedObserver(model, with_gt=cfg.input == RLInput.gt_perceived)


@dataclass
class SimFrames:
    """The frames o_t and s̄_t of simulator episodes (for fine-tuning and re-encoding)."""

    frames: list[np.ndarray]  # per episode (j+1, H, W, 3) uint8
    states: list[np.ndarray]  # per episode (j+1, 6)

    def add(self, records: list[EpisodeRecord]) -> None:
        """Keep the frames and s̄ of recorded simulator episodes (recorded with their frames)."""
        for rec in records:
            if rec.frames is None:
                raise ValueError(f"episode {rec.index} was recorded without its frames")
            self.frames.append(rec.frames)
            self.states.append(np.asarray(rec.states))

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All frames, their s̄ and their episode index (for whole-episode validation splits)."""
        groups = np.concatenate([np.full(len(f), i) for i, f in enumerate(self.frames)])
        return np.concatenate(self.frames), np.concatenate(self.states), groups


def reencode(batch: EpisodeBatch, start: int, kept: SimFrames, observe_batch: Any) -> EpisodeBatch:
    """``batch`` (episodes ``start``.. of ``kept``) with its inputs encoded again by the current model."""
    out = [observe_batch(kept.frames[start + i], kept.states[start + i]) for i in range(batch.size)]
    d = out[0].shape[1]
    states = np.zeros((batch.size, batch.states.shape[1], d))
    for i, x in enumerate(out):
        states[i, : len(x)] = x
        states[i, len(x) :] = x[-1]
    return EpisodeBatch(states, batch.actions, batch.rewards, batch.lengths, batch.success, "sim")


def finetune_perception(
    cfg: RunConfig,
    model: PerceptionModel,
    ds: Dataset,
    kept: SimFrames,
    sink: Sink,
    run_dir: Path,
    device: str,
    round_: int,
) -> PerceptionModel:
    """§3.2's fine-tuning: the auto-encoder trained further on exploration + RL simulator frames.

    Starts from ``model`` (its normaliser kept), ``perception.finetune_epochs`` epochs at
    ``perception.finetune_lr``; the metrics continue the fit's steps; ``perception.pt`` is replaced.
    """
    frames, states = ds.perception_frames()
    groups = perception_groups(ds)
    if kept.frames:
        f2, s2, g2 = kept.stacked()
        frames, states = np.concatenate([frames, f2]), np.concatenate([states, s2])
        groups = np.concatenate([groups, g2 + int(groups.max()) + 1])
    p = cfg.perception
    offset = p.epochs + 1 + (round_ - 1) * (p.finetune_epochs + 1)
    tuned, report = train_perception(
        frames,
        states,
        p.model_copy(update={"lr": p.finetune_lr}),
        sink,
        seed=cfg.seed + round_,
        groups=groups,
        out_dir=run_dir,
        init=model,
        epochs=p.finetune_epochs,
        step_offset=offset,
        device=device,
    )
    log.info(
        "fine-tune %d on %d frames (%d from RL): %s",
        round_,
        len(frames),
        sum(map(len, kept.frames)),
        report.get("err_m"),
    )
    return tuned


def encode_dataset_episodes(ds: Dataset, observe_batch: Any, horizon: int) -> EpisodeBatch:
    """The exploration episodes with their inputs encoded from their own frames (start frames only).

    The dataset keeps o_t for every transition but not the frame after an episode's last action;
    that final input is never a training input (only s_0..s_{j-1} enter Ω), so it repeats the last.
    """
    return dataset_episodes(ds, horizon, observe_batch(ds.images, ds.states))


def _reuse_explore(path: Path, cfg: RunConfig) -> Dataset | None:
    """The run folder's exploration data when it is what this config would collect, else None."""
    if not path.exists():
        return None
    ds = Dataset.load(path)
    options = recorded_options(cfg.env, **explore_options(cfg.explore))
    same = (
        ds.env_config == cfg.env.model_copy(update={"render": True})
        and ds.n_episodes == cfg.explore_total
        and len(ds.extra_images) == len(ds) * cfg.explore.goal_resamples
        and all(getattr(ds, k) == v for k, v in options.items())
    )
    return ds if same else None


def run_latent(cfg: RunConfig, sink: Sink, run_dir: Path, resume: bool = True) -> dict[str, float]:
    """Train and evaluate a latent-input variant (module doc); return the FINAL_* metrics.

    Resuming (``resume`` and a ``policy.pt`` whose config matches): the exploration data, the
    auto-encoder (``perception.pt``, the last fine-tune when there was one) and the GP are read back
    from the run folder, the networks, optimiser, counters and generator state from the checkpoint;
    as in :func:`april.pipeline.run` the replay buffer is not checkpointed: it is refilled from the
    exploration episodes and then from new episodes (and the earlier RL frames are not fine-tuned
    on again). Without a checkpoint, an ``explore.npz`` already there that this config would collect
    is reused; its renders still count.
    """
    from april.a2c import A2C
    from april.envs import make
    from april.envs.dataset import collect_random
    from april.replay import ReplayBuffer

    if not uses_latent_policy(cfg):
        raise ValueError(
            f"input {cfg.input.value!r} with m = n and ω > 0 trains on s̄: use april.pipeline.run"
        )
    if cfg.budget.sim_per_iter < 1 and cfg.budget.iterations > 0 and not latent_gp(cfg):
        raise ValueError(
            "budget.sim_per_iter: this latent-input variant learns from simulator episodes only (no "
            "semantic dims for the GP to imagine); set it ≥ 1 (e.g. 8) and raise budget.max_sim_episodes"
        )
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    ckpt = load_checkpoint(run_dir, cfg) if resume else None
    wall_before = float(ckpt["wall_s"]) if ckpt else 0.0
    rng = np.random.default_rng(cfg.seed)
    env = make(cfg.env, render=True)
    with_gt = cfg.input == RLInput.gt_perceived
    her_on = latent_her(cfg)
    if not her_on and cfg.her.enabled:
        log.info(
            "HER off for input=%s, m=%d, ω=%g: no input dims are the goal",
            cfg.input.value,
            cfg.perception.m,
            cfg.perception.omega,
        )
    run_cfg = cfg if her_on else cfg.model_copy(update={"her": cfg.her.model_copy(update={"enabled": False})})

    # --- explore: random episodes, rendered, with goal-diverse extra frames -----------------------
    begin_progress(sink, SHARES_LATENT, f"{cfg.explore_total} random episodes (rendered)")
    ds = _reuse_explore(run_dir / EXPLORE_DATA, cfg) if resume else None
    ds = ds or collect_random(
        cfg.env.model_copy(update={"render": True}),
        cfg.explore_total,
        seed=EXPLORE_SEED_BASE + 1000 * cfg.seed,
        progress=lambda f: report_progress(sink, PHASE_EXPLORE, f),
        **explore_options(cfg.explore),
    )
    ds.save(run_dir / EXPLORE_DATA)
    # Ω's and the GP's episodes: all of them, or the first as an s̄ policy's (latent_replay_all)
    rl_ds = ds if cfg.perception.latent_replay_all else ds.first_episodes(cfg.explore.episodes)
    counts = {"sim_episodes": ds.n_episodes, "sim_steps": len(ds), "imagined_steps": 0, "renders": ds.renders}

    # --- fit_perception (frozen between fine-tunes) -----------------------------------------------
    report_progress(
        sink, PHASE_FIT_PERCEPTION, 0.0, f"auto-encoder n={cfg.perception.n} m={cfg.perception.m}"
    )
    if ckpt and (run_dir / ARTIFACT_MODEL).exists():
        model = PerceptionModel.load(run_dir / ARTIFACT_MODEL, device=device)
        sink.artifact(ARTIFACT_MODEL, run_dir / ARTIFACT_MODEL)
    else:
        model, _ = fit_perception(cfg, ds, sink, run_dir, device)
    observe = PerceivedObserver(model, with_gt, hold=holds_free(cfg))
    dim = input_dim(cfg)

    def refill() -> tuple[ReplayBuffer, list[np.ndarray]]:
        """Ω from the exploration and kept simulator episodes, encoded by the current model."""
        buf = ReplayBuffer(
            cfg.replay.capacity,
            cfg.env.max_steps,
            dim,
            3,
            cfg.a2c.gamma,
            failure_tail=cfg.replay.failure_tail,
        )
        explore = observe.held(encode_dataset_episodes(rl_ds, observe.inputs, cfg.env.max_steps))
        add_with_her(buf, explore, run_cfg, env, rng)
        firsts = [explore.states[:, 0]]  # real start inputs, the GP's starting points
        for start, batch in sims:
            again = observe.held(reencode(batch, start, kept, observe.inputs))
            add_with_her(buf, again, run_cfg, env, rng)
            firsts.append(again.states[:, 0])
        return buf, firsts

    finetune = cfg.perception.finetune
    kept = SimFrames([], [])  # frames of this run's RL simulator episodes (kept only to fine-tune)
    sims: list[tuple[int, EpisodeBatch]] = []  # (index of its first episode in `kept`, batch)
    buffer, starts = refill()
    model_env = None
    if latent_gp(cfg):
        report_progress(sink, PHASE_FIT_GP, 0.0, f"GP on {len(rl_ds)} transitions")
        model_env = fit_gp(cfg, rl_ds, env, sink, run_dir, device, reuse=ckpt is not None)
    agent = A2C(obs_dim=dim, cfg=cfg.a2c, device=device, seed=cfg.seed)
    start_it, rounds = 0, 0
    if ckpt:
        agent.load_state_dict(ckpt["a2c"])
        rng.bit_generator.state = ckpt["rng"]
        counts.update(ckpt["counts"])
        start_it = int(ckpt["iteration"])
        rounds = start_it // cfg.perception.finetune_every if finetune else 0
        log.info("resuming %s at iteration %d of %d", run_dir, start_it, cfg.budget.iterations)
    else:
        agent.net.set_normalizer(buffer_inputs(buffer, rng))

    # --- the loop: simulator episodes (render → encode → act) → relabel → update ----------------
    iters = cfg.budget.iterations
    for it in range(start_it, iters):
        step = it + 1
        frac = it / max(iters, 1)  # of the loop (a fine-tune inside it holds the bar)
        report_progress(sink, PHASE_IMAGINE, frac, f"iteration {step}/{iters}")
        if model_env is not None:
            pool = np.concatenate(starts)
            pick = pool[rng.integers(0, len(pool), size=cfg.budget.imagined_per_iter)]
            imagined = imagine_latent(model_env, agent.policy(deterministic=False), pick, rng)
            counts["imagined_steps"] += int(imagined.lengths.sum())
            sink.metric(RL_IMAGINED_LEN, float(imagined.episode_lengths().mean()), step)
            sink.metric(RL_IMAGINED_SUCCESS, float(imagined.success.mean()), step)
            add_with_her(buffer, imagined, run_cfg, env, rng)
        first = len(kept.frames)
        policy = agent.policy(deterministic=False)
        got = sim_phase(env, policy, cfg, counts, sink, step, observe, record=finetune, inputs=True)
        if got is not None:
            sim, recs = got
            kept.add(recs)  # the frames and s̄ to fine-tune on
            if finetune:
                sims.append((first, sim))
            starts.append(sim.states[:, 0])
            report_progress(sink, PHASE_RELABEL, frac, f"iteration {step}/{iters}")
            add_with_her(buffer, sim, run_cfg, env, rng)
        report_progress(sink, PHASE_UPDATE, (it + 0.5) / max(iters, 1), f"iteration {step}/{iters}")
        update_phase(agent, buffer, cfg, rng, sink, step, counts)
        if finetune and kept.frames and step % cfg.perception.finetune_every == 0 and step < iters:
            rounds += 1
            report_progress(
                sink, PHASE_FIT_PERCEPTION, 1.0, f"fine-tune {rounds} on {len(kept.frames)} RL episodes"
            )
            observe.model = finetune_perception(cfg, observe.model, ds, kept, sink, run_dir, device, rounds)
            buffer, starts = refill()  # the stored inputs take the fine-tuned encoder's meaning
        if step % cfg.budget.checkpoint_every == 0:
            save_checkpoint(run_dir, cfg, agent, rng, step, counts, wall_before + time.perf_counter() - t0)

    # --- evaluate: render → encode → act on the fixed test set -----------------------------------
    report_progress(sink, PHASE_EVALUATE, 0.0, f"{cfg.budget.eval_episodes} test episodes")
    test_env = make(cfg.env, render=True)
    result = evaluate(
        test_env,
        agent.policy(deterministic=cfg.budget.eval_deterministic),
        cfg.budget.eval_episodes,
        cfg.budget.eval_seed,
        observe,
        record=True,
        record_frames=cfg.budget.record_frames,
    )
    oracle = evaluate(
        make(cfg.env, render=False), oracle_policy, cfg.budget.eval_episodes, cfg.budget.eval_seed
    )
    for record in result.records:
        sink.episode(record)
    test_env.close()
    env.close()
    wall = wall_before + time.perf_counter() - t0
    return report_final(
        sink, run_dir, cfg, agent, rng, iters, counts, wall, result, oracle,
        extra_artifacts=(ARTIFACT_MODEL,), extra_json={"her": her_on, "finetunes": rounds, "hold_free": observe.hold},
    )  # fmt: skip
