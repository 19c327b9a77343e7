"""The RL input variants of the paper's Tables 2 and 3 (§3.3, §4.1, §4.2): what the policy sees,
what it is trained on, and which data feed Ω. One training loop runs them all
(:func:`april.pipeline.run`); :class:`Inputs` is everything in it that differs between them.

- ``gt``: s̄, trained on GP + simulator episodes with HER.
- ``perceived`` with m = n, ω > 0 (fully semantic, §3.3 first case): the policy is trained exactly
  as ``gt`` (on s̄, with GP and HER; it never sees an image), the auto-encoder is fitted on the
  exploration frames (:func:`fit_perception`), and at test time (and in the monitoring
  evaluations) the policy acts on φ_enc(o_t); with ``perception.finetune`` the auto-encoder is
  fine-tuned once, on the RL simulator frames too, before the test.
- *latent inputs* (``Inputs.latent``), where the policy is trained on φ_enc of simulator frames:
  ``perceived`` with m < n (partially semantic), ``perceived`` with ω = 0 (unconditioned, as
  Lange & Riedmiller [11]) and ``gt+perceived`` (s̄ concatenated with an unconditioned latent, as
  Finn et al. [13]). The auto-encoder is fitted on the exploration frames and then frozen (so the
  inputs stored in the replay buffer keep their meaning) — with ``perception.finetune``, until a
  fine-tune every ``perception.finetune_every`` iterations, after which Ω is encoded again. Every
  training episode runs in the simulator: render → encode → act. Ω and the GP get every exploration episode, the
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
  they never told it in the GP, and the n = 8, m = 6 policy on ``reach_obstacle`` scored clearly
  worse (a one-seed check made before the splits; no results file holds it, so no figure is given
  here). What the free dims carry about a scene that does not move (the box) is kept; what they
  carry about the moving arm is lost.
"""

from __future__ import annotations

import hashlib
import json
import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from april.config import RLInput, RunConfig, key_dump, latent_gp, latent_her, uses_latent_policy
from april.envs.dataset import Dataset
from april.episodes import EpisodeBatch
from april.evaluate import Observe, Policy, observe_gt
from april.files import write_text_whole
from april.metrics import PERC_FRAMES, PHASE_FIT_PERCEPTION, EpisodeRecord, PhaseProgress, Progress, Sink
from april.perception import ARTIFACT_MODEL, PerceptionModel, train_perception
from april.probes import probe_fit

log = logging.getLogger(__name__)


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


def encode_dataset_episodes(ds: Dataset, observe_batch: Any, horizon: int) -> EpisodeBatch:
    """The exploration episodes with their inputs encoded from their own frames (start frames only).

    The dataset keeps o_t for every transition but not the frame after an episode's last action;
    that final input is never a training input (only s_0..s_{j-1} enter Ω), so it repeats the last.
    """
    return dataset_episodes(ds, horizon, observe_batch(ds.images, ds.states))


# --- the perception phase ---------------------------------------------------------------------


FIT_KEY = "perception_fit.json"  # beside perception.pt: what fitted it (fit_key)


def fit_key(cfg: RunConfig, frames: np.ndarray, states: np.ndarray, device: str) -> dict[str, Any]:
    """Everything a fit's result hangs on: its config, seed, torch threads and device, and a digest of
    the frames and states it learns from (the fit is deterministic given these)."""
    digest = hashlib.sha1(np.ascontiguousarray(frames).data)
    digest.update(np.ascontiguousarray(states).data)
    return {"perception": key_dump(cfg.perception), "seed": cfg.seed, "threads": cfg.threads,
            "device": device, "data": digest.hexdigest()}  # fmt: skip


def _read_key(path: Path) -> dict[str, Any] | None:
    """A fit's key as written, None where there is none or it cannot be read (then it is refitted)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def fit_perception(
    cfg: RunConfig,
    ds: Dataset,
    sink: Sink,
    run_dir: Path | None,
    device: str = "cpu",
    *,
    reuse: bool = False,
    same_fit: bool = False,
    progress: PhaseProgress | None = None,
) -> tuple[PerceptionModel, dict[str, Any]]:
    """Phase ``fit_perception``: the auto-encoder (eq. 9-11) on the exploration frames, by
    :func:`april.perception.train_perception`; returns the model and the fit's report.

    - ``reuse`` (a resumed run) with a ``perception.pt`` in ``run_dir``: that model, not refitted
      (report empty).
    - ``same_fit`` with a ``perception.pt`` whose :data:`FIT_KEY` says it was fitted exactly as this
      fit would be (:func:`fit_key`; ``april reproduce`` copies the base run's into a row whose fit is
      the same): that model, not refitted (report ``{"reused": True}``). Every fit writes its key.

    ``progress`` hears the fit's own fraction done, as :func:`~april.perception.train_perception` says
    it. §3.2's fine-tunes of the model are :func:`fine_tune_perception`.
    """
    path = None if run_dir is None else Path(run_dir) / ARTIFACT_MODEL
    if reuse and path is not None and path.exists():
        sink.artifact(ARTIFACT_MODEL, path)
        return PerceptionModel.load(path, device=device), {}
    frames, states = ds.perception_frames()
    sink.metric(PERC_FRAMES, float(len(frames)), 0)
    key = (
        None if path is None else fit_key(cfg, frames, states, device)
    )  # no path: nothing to reuse or record
    reused = path is not None and same_fit and path.exists() and _read_key(path.with_name(FIT_KEY)) == key
    if reused:
        log.info("perception: %s was fitted as this run would fit it; not refitted", path)
        sink.artifact(ARTIFACT_MODEL, path)
        model, fitted = PerceptionModel.load(path, device=device), {"reused": True}
    else:
        model, fitted = train_perception(
            frames, states, cfg.perception, sink, seed=cfg.seed, groups=perception_groups(ds), out_dir=run_dir,
            device=device, progress=progress,
        )  # fmt: skip
    if path is not None:
        probe_fit(model, cfg.env, path.parent, sink)
        if not reused:  # the fit is recorded once all it writes is written
            write_text_whole(path.with_name(FIT_KEY), json.dumps(key))
    return model, fitted


def fine_tune_perception(
    cfg: RunConfig,
    ds: Dataset,
    sink: Sink,
    run_dir: Path | None,
    device: str,
    init: PerceptionModel,
    kept: SimFrames,
    round_: int,
    progress: PhaseProgress | None = None,
) -> tuple[PerceptionModel, dict[str, Any]]:
    """§3.2's fine-tune number ``round_`` (≥ 1): ``init`` trained further on the exploration frames
    and the RL simulator frames in ``kept``, ``perception.finetune_epochs`` epochs at
    ``perception.finetune_lr`` from its own normaliser; the metrics continue the fit's steps and
    ``perception.pt`` is replaced. Returns the model and the fit's report."""
    if run_dir is not None:  # perception.pt is about to be a fine-tuned model: no round-0 fit's any more
        (Path(run_dir) / FIT_KEY).unlink(missing_ok=True)
    frames, states = ds.perception_frames()
    groups = perception_groups(ds)
    if kept.frames:
        f2, s2, g2 = kept.stacked()
        frames, states = np.concatenate([frames, f2]), np.concatenate([states, s2])
        groups = np.concatenate([groups, g2 + int(groups.max()) + 1])
    p = cfg.perception
    tuned, report = train_perception(
        frames,
        states,
        p.model_copy(update={"lr": p.finetune_lr}),
        sink,
        seed=cfg.seed + round_,
        groups=groups,
        out_dir=run_dir,
        init=init,
        epochs=p.finetune_epochs,
        step_offset=p.epochs + 1 + (round_ - 1) * (p.finetune_epochs + 1),
        device=device,
        progress=progress,
    )
    if run_dir is not None:
        probe_fit(tuned, cfg.env, run_dir, sink)
    rl_frames = sum(map(len, kept.frames))
    log.info(
        "fine-tune %d on %d frames (%d from RL): %s", round_, len(frames), rl_frames, report.get("err_m")
    )
    return tuned, report


# --- where one run's policy input comes from, and what feeds Ω -----------------------------


@dataclass(frozen=True)
class Inputs:
    """One run's policy input and data sources, read off its config (:meth:`of`) before anything runs;
    :meth:`fit_encoder` then makes the run's :class:`RunInputs`, which the training loop asks the rest.

    ``latent`` False: the policy is trained on s̄ (``gt``; ``perceived`` with m = n, ω > 0, whose
    auto-encoder is for the test only). True: it is trained and tested on φ_enc(o_t) (``[s̄, φ_enc]``
    for gt+perceived), the dims 6: held at the episode's first frame with ``hold``.
    """

    latent: bool
    perceived: bool  # frames are rendered and an auto-encoder is fitted (input ≠ gt)
    with_gt: bool  # the input is [s̄, φ_enc(o_t)] (gt+perceived)
    dim: int  # the policy input's size
    her: bool  # HER copies of every episode enter Ω
    gp: bool  # a GP is fitted, and GP-imagined episodes enter Ω (budget.imagined_per_iter)
    hold: bool  # the dims 6: hold the first frame's encoding (holds_free)
    replay_all: bool  # Ω and the GP get every exploration episode, the perception-only ones too

    @classmethod
    def of(cls, cfg: RunConfig) -> Inputs:
        """The plan for ``cfg``."""
        latent = uses_latent_policy(cfg)  # one that could learn from nothing never validates (RunConfig)
        return cls(
            latent=latent,
            perceived=cfg.input != RLInput.gt,
            with_gt=cfg.input == RLInput.gt_perceived,
            dim=input_dim(cfg) if latent else 6,
            her=latent_her(cfg) if latent else cfg.her.enabled and cfg.her.k > 0,
            gp=latent_gp(cfg) if latent else cfg.use_gp,
            hold=latent and holds_free(cfg),
            replay_all=latent and cfg.perception.latent_replay_all,
        )

    def fit_encoder(
        self,
        cfg: RunConfig,
        ds: Dataset,
        sink: Sink,
        progress: Progress,
        run_dir: Path,
        device: str,
        *,
        reuse: bool,
        same_fit: bool,
    ) -> RunInputs:
        """Phase ``fit_perception``: the auto-encoder on the exploration frames (:func:`fit_perception`;
        nothing for ``input=gt``), and the run's inputs on it."""
        p = cfg.perception
        said = progress.of(PHASE_FIT_PERCEPTION)
        said(0.0, f"auto-encoder n={p.n} m={p.m}" if self.perceived else "not needed for input=gt")
        model = (
            fit_perception(cfg, ds, sink, run_dir, device, reuse=reuse, same_fit=same_fit, progress=said)[0]
            if self.perceived
            else None
        )
        refit = _Refit(cfg, ds, sink, said, run_dir, device)
        return LatentInputs(self, refit, model) if self.latent else StateInputs(self, refit, model)


@dataclass(frozen=True)
class _Refit:
    """What a fine-tune fits on and reports to (:func:`fine_tune_perception`)."""

    cfg: RunConfig
    ds: Dataset
    sink: Sink
    progress: PhaseProgress
    run_dir: Path
    device: str


class RunInputs(ABC):
    """One run's policy inputs as they stand, for the training loop (:func:`april.pipeline.run`) to ask:
    ``observe`` (training) and ``test_observe`` (monitoring and the test), Ω's episodes when it is
    (re)filled, GP episodes, and §3.2's fine-tunes of the auto-encoder on the RL simulator frames
    (``record``: those frames are kept, in :attr:`kept`). :class:`StateInputs` and
    :class:`LatentInputs` are the two kinds; the loop never asks which one it has."""

    observe: Observe
    test_observe: Observe

    def __init__(self, src: Inputs, refit: _Refit) -> None:
        p = refit.cfg.perception
        self.src, self._refit = src, refit
        self.record = src.perceived and p.finetune  # keep the RL simulator frames, to fine-tune on
        self.kept = SimFrames([], [])  # frames of the RL simulator episodes (only with ``record``)
        self.starts: list[np.ndarray] = []  # the first inputs of Ω's real episodes
        self.rounds = 0  # fine-tunes done
        self._every = p.finetune_every

    def episodes(self, ds: Dataset, horizon: int) -> list[EpisodeBatch]:
        """The episodes Ω is (re)filled with, as it stores them: the exploration episodes first."""
        batches = [self._explore_episodes(ds, horizon)]
        self.starts = [batches[0].states[:, 0]]
        return batches

    @abstractmethod
    def _explore_episodes(self, ds: Dataset, horizon: int) -> EpisodeBatch:
        """The exploration episodes as Ω stores them (this kind's inputs)."""

    def saw(self, sim: EpisodeBatch, records: list[EpisodeRecord]) -> None:
        """An iteration's simulator episodes (``records``: with their frames where ``record``)."""
        self.kept.add(records)
        self.starts.append(sim.states[:, 0])

    @abstractmethod
    def gp_episodes(self, model_env: Any, policy: Policy, n: int, rng: np.random.Generator) -> EpisodeBatch:
        """``n`` GP episodes with ``policy``."""

    def resume(self, iteration: int) -> None:
        """Continue after ``iteration`` (a checkpoint's): the fine-tunes done by then (none here)."""
        del iteration

    def finetune_due(self, step: int, iters: int) -> bool:
        """Whether iteration ``step`` of ``iters`` ends with a fine-tune (then Ω is filled again)."""
        return False

    def finetune_before_test(self) -> bool:
        """Whether the auto-encoder is fine-tuned once after the loop, before the test."""
        return False

    def fine_tune(self) -> None:
        """§3.2's next fine-tune on the exploration + RL frames; ``test_observe`` (and a latent
        ``observe``, the same observer) encodes with it from now on."""
        self.rounds += 1
        r = self._refit
        r.progress(1.0, f"fine-tune {self.rounds} on {len(self.kept.frames)} RL episodes")
        perceiver = self.test_observe
        assert isinstance(perceiver, PerceivedObserver)  # fine-tuning needs a perceived input
        perceiver.model, _ = fine_tune_perception(
            r.cfg, r.ds, r.sink, r.run_dir, r.device, perceiver.model, self.kept, self.rounds, r.progress
        )

    def final(self) -> tuple[tuple[str, ...], dict[str, Any] | None]:
        """The run's extra artifacts and ``final.json`` entries."""
        return (), None


class StateInputs(RunInputs):
    """An s̄-trained policy (``gt``; ``perceived`` with m = n, ω > 0): trained on s̄ (GP episodes from
    the env's own starts and goals), tested on s̄ or, perceived, on φ_enc(o_t); a perceived run with
    ``perception.finetune`` fine-tunes once, after the loop (the policy never saw φ_enc)."""

    def __init__(self, src: Inputs, refit: _Refit, model: PerceptionModel | None) -> None:
        super().__init__(src, refit)
        self.observe = observe_gt
        self.test_observe = observe_gt if model is None else PerceivedObserver(model, with_gt=False)

    def _explore_episodes(self, ds: Dataset, horizon: int) -> EpisodeBatch:
        return dataset_episodes(ds, horizon)

    def gp_episodes(self, model_env: Any, policy: Policy, n: int, rng: np.random.Generator) -> EpisodeBatch:
        return model_env.rollout(policy, n, rng)

    def finetune_before_test(self) -> bool:
        return self.record and bool(self.kept.frames)


class LatentInputs(RunInputs):
    """A policy trained and tested on φ_enc(o_t) (``[s̄, φ_enc]`` for gt+perceived), one
    :class:`PerceivedObserver` for both, dims 6: held where the plan holds them. GP episodes run in
    input space from real start inputs (:func:`imagine_latent`); with ``perception.finetune``, a
    fine-tune every ``perception.finetune_every`` iterations, after which Ω is encoded again."""

    def __init__(self, src: Inputs, refit: _Refit, model: PerceptionModel | None) -> None:
        super().__init__(src, refit)
        assert model is not None
        self.observer = PerceivedObserver(model, src.with_gt, hold=src.hold)
        self.observe = self.test_observe = self.observer
        self._sims: list[tuple[int, EpisodeBatch]] = []  # (index of its first episode in kept, batch)

    def _explore_episodes(self, ds: Dataset, horizon: int) -> EpisodeBatch:
        return self.observer.held(encode_dataset_episodes(ds, self.observer.inputs, horizon))

    def episodes(self, ds: Dataset, horizon: int) -> list[EpisodeBatch]:
        """The exploration episodes, then the RL simulator episodes kept so far, encoded again."""
        batches = super().episodes(ds, horizon)
        for first, batch in self._sims:
            again = self.observer.held(reencode(batch, first, self.kept, self.observer.inputs))
            batches.append(again)
            self.starts.append(again.states[:, 0])
        return batches

    def saw(self, sim: EpisodeBatch, records: list[EpisodeRecord]) -> None:
        first = len(self.kept.frames)
        super().saw(sim, records)
        if self.record:
            self._sims.append((first, sim))

    def gp_episodes(self, model_env: Any, policy: Policy, n: int, rng: np.random.Generator) -> EpisodeBatch:
        pool = np.concatenate(self.starts)
        return imagine_latent(model_env, policy, pool[rng.integers(0, len(pool), size=n)], rng)

    def resume(self, iteration: int) -> None:
        self.rounds = iteration // self._every if self.record else 0

    def finetune_due(self, step: int, iters: int) -> bool:
        return self.record and bool(self.kept.frames) and step % self._every == 0 and step < iters

    def final(self) -> tuple[tuple[str, ...], dict[str, Any] | None]:
        return (ARTIFACT_MODEL,), {"her": self.src.her, "finetunes": self.rounds, "hold_free": self.src.hold}
