"""The training loop's phases (paper §3.3, §4.1), in the order :func:`april.pipeline.run` calls them:
**explore** (:func:`explore`), **fit_gp** (:func:`fit_gp`), then — after the auto-encoder
(:meth:`april.variants.Inputs.fit_encoder`) — the RL loop's state (:class:`Training`: the learner, Ω and
the counters) with its **imagine**, **relabel** and **update** phases, monitoring and checkpoints,
and the **evaluate** phase with the final report. Where a phase depends on the policy's input it
asks the run's :class:`april.variants.RunInputs`, which hands nothing back but data. Below them:
the simulator and update steps, HER, checkpoints and the run folder's file names.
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
from april.config import A2CConfig, RunConfig, key_dump
from april.envs import make
from april.envs.dataset import Dataset, collect_random, explore_options, recorded_options
from april.episodes import EpisodeBatch
from april.evaluate import EvalResult, Observe, Policy, evaluate, oracle_policy, rollout_sim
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
    PHASE_EVALUATE,
    PHASE_EXPLORE,
    PHASE_FIT_GP,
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
    make_durable,
    report_progress,
)
from april.model_env import ModelEnv
from april.replay import ReplayBuffer, add_with_her
from april.splits import TRAIN_SEED_BASE, train_seed
from april.variants import Inputs, RunInputs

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


# --- 1. explore -------------------------------------------------------------------------------


def explore(cfg: RunConfig, src: Inputs, sink: Sink, run_dir: Path, resume: bool, resumed: bool) -> Dataset:
    """Phase ``explore``: the run's progress bar begun (each phase's share is its measured cost,
    ``april.metrics.SHARES_*``), and the exploration data — read back from the run folder when
    resuming (an image input: whenever it is what this config would collect, :func:`reuse_explore`),
    else ``cfg.explore_total`` random-policy episodes collected (frames only for perceived inputs)."""
    path = run_dir / EXPLORE_DATA
    if src.perceived:  # rendered data (april reproduce's rows copy the base run's): the same episodes
        ds = reuse_explore(path, cfg) if resume else None
    else:
        ds = Dataset.load(path) if resumed and path.exists() else None
    begin_progress(sink, SHARES_PERCEIVED if src.perceived else SHARES_GT,
                   f"{cfg.explore_total} random episodes" + (" (rendered)" if src.perceived else ""))  # fmt: skip
    if ds is None:
        ds = collect_random(
            cfg.env.model_copy(update={"render": src.perceived}),
            cfg.explore_total,
            seed=train_seed(cfg.seed),  # april.splits: the run seed's training resets
            progress=lambda f: report_progress(sink, PHASE_EXPLORE, f),
            **(explore_options(cfg.explore) if src.perceived else {}),  # gt: no images
        )
        ds.save(path)
    return ds


def reuse_explore(path: Path, cfg: RunConfig) -> Dataset | None:
    """The run folder's exploration data when it is what this config would collect, else None."""
    if not path.exists():
        return None
    try:
        ds = Dataset.load(path)
    except Exception as e:  # noqa: BLE001 - a file it cannot read is one to collect again, not a failed run
        log.warning("exploration data %s unreadable (%s: %s); collecting it again", path, type(e).__name__, e)
        return None
    options = recorded_options(cfg.env, **explore_options(cfg.explore))
    same = (
        ds.env_config == cfg.env.model_copy(update={"render": True})
        and ds.n_episodes == cfg.explore_total
        and len(ds.extra_images) == len(ds) * (cfg.explore.goal_resamples + options["box_resamples"])
        and all(getattr(ds, k) == v for k, v in options.items())
    )
    return ds if same else None


# --- 2. fit_gp --------------------------------------------------------------------------------


def fit_gp(
    cfg: RunConfig, src: Inputs, ds: Dataset, env: Any, sink: Sink, run_dir: Path, device: str, reuse: bool
) -> ModelEnv | None:
    """Phase ``fit_gp``: the GP dynamics D̂ (eq. 6-8) on ``ds``'s transitions, fitted (or, when
    resuming, loaded) and wrapped as an imagined-rollout env; None where the run imagines nothing
    (``use_gp=False``, or a latent input without semantic dims)."""
    if not src.gp:
        why = "use_gp=false" if not cfg.use_gp else "no GP episodes for this input"
        report_progress(sink, PHASE_FIT_GP, 0.0, f"skipped ({why})")
        return None
    report_progress(sink, PHASE_FIT_GP, 0.0, f"GP on {len(ds)} transitions")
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


# --- 4. the RL loop: imagine → relabel → update, monitoring and checkpoints ---------------------


class Training:
    """The RL loop's state: the learner, Ω, the counters and the generator, and what feeds Ω (the
    run's inputs, the GP env, the training env), built once the run's inputs are fitted; its methods
    are the loop's phases, one iteration ``step`` (1-based) at a time."""

    cfg: RunConfig
    her_k: int  # HER copies of every episode (0: HER off, or the input has no goal dims: Inputs.her)
    sink: Sink
    run_dir: Path
    env: Any
    inputs: RunInputs
    model_env: ModelEnv | None
    rl_ds: Dataset  # the exploration episodes Ω holds
    rng: np.random.Generator
    counts: dict[str, Any]
    agent: A2C
    buffer: ReplayBuffer
    iteration: int  # the last iteration done (a resumed run's checkpoint's; 0 for a fresh one)
    wall_before: float  # seconds of earlier attempts (a resumed run)
    t0: float

    def __init__(
        self,
        cfg: RunConfig,
        src: Inputs,
        sink: Sink,
        run_dir: Path,
        env: Any,
        device: str,
        ds: Dataset,
        rl_ds: Dataset,
        inputs: RunInputs,
        model_env: ModelEnv | None,
        ckpt: dict[str, Any] | None,
        t0: float,
    ) -> None:
        """Ω seeded with the exploration episodes ``rl_ds`` (+ HER), and the learner: fresh (its input
        normaliser from Ω) or, with ``ckpt``, the checkpoint's networks, generator and counters."""
        if cfg.her.enabled and cfg.her.k > 0 and not src.her:
            log.info("HER off for input=%s, m=%d, ω=%g: no input dims are the goal",
                     cfg.input.value, cfg.perception.m, cfg.perception.omega)  # fmt: skip
        self.cfg, self.sink, self.run_dir, self.env, self.t0 = cfg, sink, run_dir, env, t0
        self.inputs, self.model_env, self.rl_ds = inputs, model_env, rl_ds
        self.her_k = cfg.her.k if src.her and cfg.her.enabled else 0
        self.counts = {
            "sim_episodes": ds.n_episodes,
            "sim_steps": len(ds),
            "imagined_steps": 0,
            "renders": ds.renders,
        }
        self.rng = np.random.default_rng(cfg.seed)
        self.buffer = fill_replay(cfg, self.her_k, src.dim, inputs, rl_ds, env, self.rng)
        self.agent = A2C(obs_dim=src.dim, cfg=cfg.a2c, device=device, seed=cfg.seed)
        self.iteration, self.wall_before = 0, 0.0
        if ckpt:
            self.agent.load_state_dict(ckpt["a2c"])
            self.rng.bit_generator.state = ckpt["rng"]
            self.counts.update(ckpt["counts"])
            self.iteration, self.wall_before = int(ckpt["iteration"]), float(ckpt["wall_s"])
            inputs.resume(self.iteration)
            log.info("resuming %s at iteration %d of %d", run_dir, self.iteration, cfg.budget.iterations)
        else:
            self.agent.net.set_normalizer(self.buffer.sample(4096, self.rng).states)  # a sample of Ω's inputs

    def _progress(self, phase: str, step: int, part: float = 0.0) -> None:
        iters = self.cfg.budget.iterations
        report_progress(self.sink, phase, (step - 1 + part) / max(iters, 1), f"iteration {step}/{iters}")

    def imagine(self, step: int) -> list[EpisodeBatch]:
        """Phase ``imagine``: ``budget.imagined_per_iter`` GP episodes with the current (stochastic)
        policy, plus this iteration's simulator episodes (:func:`sim_phase`, the policy acting on the
        training input); returns them."""
        self._progress(PHASE_IMAGINE, step)
        new: list[EpisodeBatch] = []
        n = self.cfg.budget.imagined_per_iter
        if self.model_env is not None and n > 0:
            imagined = self.inputs.gp_episodes(
                self.model_env, self.agent.policy(deterministic=False), n, self.rng
            )
            self.counts["imagined_steps"] += int(imagined.lengths.sum())
            self.sink.metric(RL_IMAGINED_LEN, float(imagined.episode_lengths().mean()), step)
            self.sink.metric(RL_IMAGINED_SUCCESS, float(imagined.success.mean()), step)
            new.append(imagined)
        got = sim_phase(self.env, self.agent.policy(deterministic=False), self.cfg, self.counts, self.sink, step,
                        self.inputs.observe, record=self.inputs.record, inputs=True)  # fmt: skip
        if got is not None:
            self.inputs.saw(*got)
            new.append(got[0])
        return new

    def relabel(self, step: int, new: list[EpisodeBatch]) -> None:
        """Phase ``relabel``: ``her.k`` HER copies of every new episode; all of them go into Ω."""
        self._progress(PHASE_RELABEL, step)
        for batch in new:
            add_with_her(self.buffer, batch, self.her_k, self.env, self.rng)

    def update_policy(self, step: int) -> None:
        """Phase ``update``: ``budget.updates_per_iter`` A2C steps (eq. 2-5) on batches drawn uniformly over
        Ω's steps, then this iteration's loss and budget metrics."""
        self._progress(PHASE_UPDATE, step, 0.5)
        stats: dict[str, float] = {}
        for _ in range(self.cfg.budget.updates_per_iter):
            stats = self.agent.update(self.buffer.sample(self.cfg.a2c.batch_size, self.rng))
        for name, value in stats.items():
            self.sink.metric(_UPDATE_LOG[name], value, step)
        self.sink.metric(RL_BUFFER_EPISODES, len(self.buffer), step)
        self.sink.metric(SIM_EPISODES, self.counts["sim_episodes"], step)
        self.sink.metric(SIM_STEPS, self.counts["sim_steps"], step)
        self.sink.metric(IMAGINED_STEPS, self.counts["imagined_steps"], step)

    def refill(self) -> None:
        """Ω filled again, after a fine-tune: the stored inputs take the fine-tuned encoder's meaning."""
        self.buffer = fill_replay(
            self.cfg, self.her_k, self.inputs.src.dim, self.inputs, self.rl_ds, self.env, self.rng
        )

    def validate(self, step: int) -> None:
        """The validation curve's points (:func:`monitor`): every ``budget.eval_every`` iterations and
        at the last (issue 34: the test figure is final/* only, so a run shorter than eval_every still
        draws a monitoring curve)."""
        every, iters = self.cfg.budget.eval_every, self.cfg.budget.iterations
        if every and (step % every == 0 or step == iters):
            monitor(self.env, self.agent, self.cfg, self.inputs.test_observe, self.sink, step)

    def checkpoint(self, step: int) -> None:
        """``policy.pt`` every ``budget.checkpoint_every`` iterations and at the last."""
        if step % self.cfg.budget.checkpoint_every == 0 or step == self.cfg.budget.iterations:
            make_durable(self.sink)  # the points of the iterations a resume will skip are stored first
            save_checkpoint(self.run_dir, self.cfg, self.agent, self.rng, step, self.counts, self.wall())

    def wall(self) -> float:
        """Seconds of this run so far, earlier attempts included."""
        return self.wall_before + time.perf_counter() - self.t0

    # --- 5. evaluate ---------------------------------------------------------------------------

    def evaluate(self) -> dict[str, float]:
        """Phase ``evaluate``: the fixed test set (``budget.eval_episodes``) for the policy, on the
        run's test-time input with its episodes recorded, and for the scripted oracle on s̄; then
        the final report (:func:`report_final`); returns the FINAL_* metrics."""
        cfg, inputs = self.cfg, self.inputs
        report_progress(self.sink, PHASE_EVALUATE, 0.0, f"{cfg.budget.eval_episodes} test episodes")
        policy = self.agent.policy(deterministic=cfg.budget.eval_deterministic)
        result = _test(cfg, policy, inputs.test_observe, render=inputs.src.perceived)
        for record in result.records:
            self.sink.episode(record)
        oracle = _test(cfg, oracle_policy, None, render=False)  # the straight-line reference acts on s̄
        artifacts, extra = inputs.final()
        return report_final(
            self.sink, self.run_dir, cfg, self.agent, self.rng, cfg.budget.iterations, self.counts, self.wall(),
            result, oracle, extra_artifacts=artifacts, extra_json=extra,
        )  # fmt: skip


def _test(cfg: RunConfig, policy: Policy, observe: Observe | None, render: bool) -> EvalResult:
    """The fixed test set on an env of its own, closed after: the policy's (``observe``: its
    test-time input, episodes recorded) or, without ``observe``, the oracle's on s̄."""
    env = make(cfg.env, render=render)
    try:
        if observe is None:
            return evaluate(env, policy, cfg.budget.eval_episodes, cfg.budget.eval_seed)
        return evaluate(
            env,
            policy,
            cfg.budget.eval_episodes,
            cfg.budget.eval_seed,
            observe,
            record=True,
            record_frames=cfg.budget.record_frames,
        )
    finally:
        env.close()


def fill_replay(
    cfg: RunConfig, her_k: int, dim: int, inputs: RunInputs, ds: Dataset, env: Any, rng: np.random.Generator
) -> ReplayBuffer:
    """Ω (inputs of size ``dim``) filled with the episodes ``inputs`` gives for it (the exploration
    episodes of ``ds``; a latent run after a fine-tune: its simulator episodes too, encoded again),
    each with its ``her_k`` HER copies."""
    buf = ReplayBuffer(
        cfg.replay.capacity, cfg.env.max_steps, dim, 3, cfg.a2c.gamma, failure_tail=cfg.replay.failure_tail
    )
    for batch in inputs.episodes(ds, cfg.env.max_steps):
        add_with_her(buf, batch, her_k, env, rng)
    return buf


# --- the pieces the phases call ------------------------------------------------------------------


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
    make_durable(sink)  # as at every checkpoint: what the resume would skip is stored first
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


def resolve_device(device: str) -> str:
    """`auto` → cuda when torch sees a GPU, else cpu; `cuda` without a GPU is refused."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: 'cuda' was asked for but torch sees no GPU; use device=auto or cpu")
    return device


def _config_key(cfg: RunConfig) -> dict[str, Any]:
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
