"""The APRiL procedure end to end (paper §3.3, §4.1), one run, reported to a Sink: the one training
loop, for every RL input of Tables 2 and 3.

What differs between the kinds of run — whether the policy is trained on s̄ or on φ_enc(o_t)
(with or without held free dims), and which sources feed Ω (GP-imagined episodes, simulator
episodes, HER copies) — is read off the config once, as :class:`april.variants.Inputs`; the loop
below asks it, and runs the same phases for all. The phases are the names the dashboard shows
(``april.metrics.PHASE_*``):

1. **explore**         ``explore.episodes`` random-policy simulator episodes (paper: 15), plus
                        ``explore.perception_episodes`` for the auto-encoder (rendered inputs only).
2. **fit_gp**          the GP dynamics model D̂ on those transitions (eq. 6-8); skipped by
                        ``use_gp=False`` and where a latent input has no semantic dims to imagine.
3. **fit_perception**  the auto-encoder (eq. 9-11, :func:`april.variants.fit_perception`); a no-op
                        for ``input=gt``. The exploration episodes (s̄, or their frames encoded), with
                        ``her.k`` HER copies each where HER applies, seed the replay buffer Ω.
4. loop ``budget.iterations`` times:
   - **imagine**  ``budget.imagined_per_iter`` GP episodes with the current (stochastic) policy,
     plus ``budget.sim_per_iter`` simulator episodes (a latent policy: render → encode → act)
     while ``budget.max_sim_episodes`` allows;
   - **relabel**  ``her.k`` HER copies of every new episode; all of them go into Ω;
   - **update**   ``budget.updates_per_iter`` A2C steps on batches from Ω (eq. 2-5, value warm-up);
   - a latent run with ``perception.finetune``: a fine-tune every ``perception.finetune_every``
     iterations, and Ω encoded again;
   - a monitoring evaluation every ``budget.eval_every`` iterations (:func:`~april.loop.monitor`:
     the validation resets, on the run's test-time input); a checkpoint every
     ``budget.checkpoint_every`` (``policy.pt`` in the run folder).
5. **evaluate**        the fixed test set (``budget.eval_episodes``) for the policy and the oracle
                        (an s̄-trained perceived run with ``perception.finetune`` fine-tunes once first).

Resuming (``resume=True`` and a ``policy.pt`` whose config matches): exploration data, the GP and
the auto-encoder are read back from the run folder, the networks, optimiser, counters and generator
states from the checkpoint, and the loop continues after the last checkpointed iteration. The
replay buffer is *not* checkpointed (tens of MB); it is refilled from the exploration episodes and
then from fresh episodes (earlier RL frames are not fine-tuned on again), so a resumed run is valid
but not bit-identical to an uninterrupted one. A latent run without a checkpoint reuses an
``explore.npz`` already there that its config would collect (``april reproduce`` shares one
exploration between a table's rows); its renders still count.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch

from april.a2c import A2C
from april.config import RunConfig
from april.envs import make
from april.envs.dataset import Dataset, collect_random, explore_options
from april.episodes import EpisodeBatch
from april.evaluate import evaluate, oracle_policy
from april.loop import (  # noqa: F401 (re-exported: april.pipeline is where callers look)
    CHECKPOINT,
    EXPLORE_DATA,
    EXPLORE_SEED_BASE,
    FINAL,
    GP_FILE,
    add_with_her,
    buffer_inputs,
    fit_gp,
    load_checkpoint,
    load_policy,
    monitor,
    report_final,
    resolve_device,
    save_checkpoint,
    sim_phase,
    update_phase,
)
from april.metrics import (
    PHASE_EVALUATE,
    PHASE_EXPLORE,
    PHASE_FIT_GP,
    PHASE_FIT_PERCEPTION,
    PHASE_IMAGINE,
    PHASE_RELABEL,
    PHASE_UPDATE,
    RL_IMAGINED_LEN,
    RL_IMAGINED_SUCCESS,
    SHARES_GT,
    SHARES_PERCEIVED,
    Sink,
    begin_progress,
    report_progress,
)
from april.perception import ARTIFACT_MODEL
from april.replay import ReplayBuffer
from april.splits import train_seed
from april.variants import (
    Inputs,
    PerceivedObserver,
    SimFrames,
    _reuse_explore,
    fit_perception,
    reencode,
    uses_latent_policy,
)

log = logging.getLogger(__name__)


def run(cfg: RunConfig, sink: Sink, run_dir: Path, resume: bool = True) -> dict[str, float]:
    """Train and evaluate one APRiL run, any RL input; return the FINAL_* metrics (module doc)."""
    src = Inputs.of(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    ckpt = load_checkpoint(run_dir, cfg) if resume else None
    wall_before = float(ckpt["wall_s"]) if ckpt else 0.0
    rng = np.random.default_rng(cfg.seed)
    if cfg.her.enabled and cfg.her.k > 0 and not src.her:
        log.info("HER off for input=%s, m=%d, ω=%g: no input dims are the goal",
                 cfg.input.value, cfg.perception.m, cfg.perception.omega)  # fmt: skip
    run_cfg = (
        cfg if src.her else cfg.model_copy(update={"her": cfg.her.model_copy(update={"enabled": False})})
    )
    env = make(cfg.env, render=src.perceived)  # the training env (and the monitoring evaluations')
    try:
        # --- 1. explore: random-policy simulator episodes (paper §4.1) -------------------------------
        # the progress bar: each phase's share of the run is its measured cost (april.metrics.SHARES_*)
        begin_progress(sink, SHARES_PERCEIVED if src.perceived else SHARES_GT,
                       f"{cfg.explore_total} random episodes" + (" (rendered)" if src.perceived else ""))  # fmt: skip
        ds = _explore(cfg, src, sink, run_dir, resume, ckpt is not None)
        # Ω's and the GP's episodes: all of them, or the first (the rest trains the auto-encoder only)
        rl_ds = ds if src.replay_all else ds.first_episodes(cfg.explore.episodes)
        counts = {
            "sim_episodes": ds.n_episodes,
            "sim_steps": len(ds),
            "imagined_steps": 0,
            "renders": ds.renders,
        }

        # --- 2. fit_gp: D̂ on the exploration transitions (eq. 6-8) ---------------------------------
        if src.gp:
            report_progress(sink, PHASE_FIT_GP, 0.0, f"GP on {len(rl_ds)} transitions")
            model_env = fit_gp(cfg, rl_ds, env, sink, run_dir, device, reuse=ckpt is not None)
        else:
            why = "use_gp=false" if not cfg.use_gp else "no GP episodes for this input"
            report_progress(sink, PHASE_FIT_GP, 0.0, f"skipped ({why})")
            model_env = None

        # --- 3. fit_perception: the auto-encoder (eq. 9-11); nothing to do for ground-truth input ---
        p = cfg.perception
        report_progress(sink, PHASE_FIT_PERCEPTION, 0.0,
                        f"auto-encoder n={p.n} m={p.m}" if src.perceived else "not needed for input=gt")  # fmt: skip
        model = (
            fit_perception(cfg, ds, sink, run_dir, device, reuse=ckpt is not None, same_fit=resume)[0]
            if src.perceived
            else None
        )
        observe, test_observe = src.observers(model)  # the policy's input in training, and at test time
        perceiver = (
            test_observe if isinstance(test_observe, PerceivedObserver) else None
        )  # a latent run's: observe too
        finetune = src.perceived and p.finetune
        kept = SimFrames([], [])  # frames of the RL simulator episodes, kept only to fine-tune on
        sims: list[tuple[int, EpisodeBatch]] = []  # (index of its first episode in `kept`, batch)

        def refill() -> tuple[ReplayBuffer, list[np.ndarray]]:
            """Ω from the exploration episodes (+ HER), and the real start inputs (the latent GP's
            starting points); a latent run after a fine-tune: its simulator episodes, encoded again."""
            buf = ReplayBuffer(
                cfg.replay.capacity,
                cfg.env.max_steps,
                src.dim,
                3,
                cfg.a2c.gamma,
                failure_tail=cfg.replay.failure_tail,
            )
            explore = src.explore_episodes(rl_ds, observe, cfg.env.max_steps)
            add_with_her(buf, explore, run_cfg, env, rng)
            firsts = [explore.states[:, 0]]
            for first, batch in sims:
                assert perceiver is not None  # only a latent run keeps its simulator episodes
                again = perceiver.held(reencode(batch, first, kept, perceiver.inputs))
                add_with_her(buf, again, run_cfg, env, rng)
                firsts.append(again.states[:, 0])
            return buf, firsts

        def finetune_round(n: int) -> None:
            """§3.2's fine-tune number ``n`` on the exploration + RL frames; the test input uses it."""
            report_progress(
                sink, PHASE_FIT_PERCEPTION, 1.0, f"fine-tune {n} on {len(kept.frames)} RL episodes"
            )
            assert perceiver is not None  # fine-tuning needs a perceived input
            perceiver.model, _ = fit_perception(
                cfg, ds, sink, run_dir, device, init=perceiver.model, kept=kept, round_=n
            )

        # --- the learner and its replay buffer Ω, seeded with the exploration episodes + HER -------
        buffer, starts = refill()
        agent = A2C(obs_dim=src.dim, cfg=cfg.a2c, device=device, seed=cfg.seed)
        start_it, rounds = 0, 0
        if ckpt:
            agent.load_state_dict(ckpt["a2c"])
            rng.bit_generator.state = ckpt["rng"]
            counts.update(ckpt["counts"])
            start_it = int(ckpt["iteration"])
            rounds = start_it // p.finetune_every if finetune and src.latent else 0
            log.info("resuming %s at iteration %d of %d", run_dir, start_it, cfg.budget.iterations)
        else:
            agent.net.set_normalizer(buffer_inputs(buffer, rng))

        # --- 4. the loop: imagine → relabel → update -------------------------------------------------
        iters = cfg.budget.iterations
        for it in range(start_it, iters):
            frac = it / max(iters, 1)  # of the loop (a fine-tune inside it holds the bar)
            step = it + 1
            # imagine: GP episodes with the current stochastic policy, plus any simulator episodes
            report_progress(sink, PHASE_IMAGINE, frac, f"iteration {step}/{iters}")
            new: list[EpisodeBatch] = []
            if model_env is not None and cfg.budget.imagined_per_iter > 0:
                policy = agent.policy(deterministic=False)
                imagined = src.imagine(model_env, policy, cfg.budget.imagined_per_iter, starts, rng)
                counts["imagined_steps"] += int(imagined.lengths.sum())
                sink.metric(RL_IMAGINED_LEN, float(imagined.episode_lengths().mean()), step)
                sink.metric(RL_IMAGINED_SUCCESS, float(imagined.success.mean()), step)
                new.append(imagined)
            first = len(kept.frames)
            got = sim_phase(
                env,
                agent.policy(deterministic=False),
                cfg,
                counts,
                sink,
                step,
                observe,
                record=finetune,
                inputs=True,
            )
            if got is not None:
                sim, recs = got
                kept.add(recs)
                if finetune and src.latent:
                    sims.append((first, sim))
                starts.append(sim.states[:, 0])
                new.append(sim)
            # relabel: HER copies of every new episode; everything enters Ω
            report_progress(sink, PHASE_RELABEL, frac, f"iteration {step}/{iters}")
            for batch in new:
                add_with_her(buffer, batch, run_cfg, env, rng)
            # update: A2C steps on batches drawn uniformly over the stored steps
            report_progress(sink, PHASE_UPDATE, (it + 0.5) / max(iters, 1), f"iteration {step}/{iters}")
            update_phase(agent, buffer, cfg, rng, sink, step, counts)
            if finetune and src.latent and kept.frames and step % p.finetune_every == 0 and step < iters:
                rounds += 1
                finetune_round(rounds)
                buffer, starts = refill()  # the stored inputs take the fine-tuned encoder's meaning
            # the validation curve's points, its last iteration too (issue 34: the test figure is
            # final/* only, so a run shorter than eval_every still draws a monitoring curve)
            if cfg.budget.eval_every and (step % cfg.budget.eval_every == 0 or step == iters):
                monitor(env, agent, cfg, test_observe, sink, step)
            if step % cfg.budget.checkpoint_every == 0 or step == iters:
                save_checkpoint(
                    run_dir, cfg, agent, rng, step, counts, wall_before + time.perf_counter() - t0
                )

        # §3.2's fine-tuning of an s̄-trained policy's auto-encoder: the policy never saw φ_enc, so the
        # RL frames are used once, before the test
        if finetune and not src.latent and kept.frames:
            rounds += 1
            finetune_round(rounds)

        # --- 5. evaluate: the fixed test set, the policy beside the scripted oracle -----------------
        report_progress(sink, PHASE_EVALUATE, 0.0, f"{cfg.budget.eval_episodes} test episodes")
        result = _evaluate(cfg, src, agent.policy(deterministic=cfg.budget.eval_deterministic), test_observe)
        for record in result.records:
            sink.episode(record)
        oracle = _evaluate(cfg, None, oracle_policy, None)  # the straight-line reference acts on s̄
        wall = wall_before + time.perf_counter() - t0
        extra = {"her": src.her, "finetunes": rounds, "hold_free": src.hold} if src.latent else None
        return report_final(
            sink, run_dir, cfg, agent, rng, iters, counts, wall, result, oracle,
            extra_artifacts=(ARTIFACT_MODEL,) if src.latent else (), extra_json=extra,
        )  # fmt: skip
    finally:
        env.close()


def resume_keeps(cfg: RunConfig, after: int) -> int:
    """The last step of the fit phases' rows (keys under :data:`april.metrics.FIT_KEY_PREFIXES`) that
    a resumed attempt keeps, after a checkpoint at iteration ``after`` (-1: none): their steps are the
    fits' epochs, not iterations, so a cut at ``after`` would drop the rows of a fit the attempt reuses
    and never reports again. Kept: the GP's (step 0) and the first perception fit's (0 … epochs),
    and for a latent run with ``perception.finetune`` the fine-tunes done before that checkpoint.
    A fit the attempt redoes instead (no checkpoint: the GP; the auto-encoder when its fit key does
    not match) reports the same steps again, and each such point replaces the kept one (the sink's
    ``replace_upto`` reaches this step), so no retry leaves fewer keys or rows than a clean run."""
    p = cfg.perception
    keep = p.epochs
    if p.finetune and uses_latent_policy(cfg) and after > 0:
        done = min(after, cfg.budget.iterations - 1) // p.finetune_every  # rounds run at step < iters
        keep += done * (p.finetune_epochs + 1)
    return keep


def _explore(cfg: RunConfig, src: Inputs, sink: Sink, run_dir: Path, resume: bool, resumed: bool) -> Dataset:
    """The exploration data: read back from the run folder when resuming (an image input: whenever
    it is what this config would collect), else collected (frames only for perceived inputs)."""
    path = run_dir / EXPLORE_DATA
    if src.perceived:  # rendered data (april reproduce's rows copy the base run's): the same episodes
        ds = _reuse_explore(path, cfg) if resume else None
    else:
        ds = Dataset.load(path) if resumed and path.exists() else None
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


def _evaluate(cfg: RunConfig, src: Inputs | None, policy: object, observe: object) -> object:
    """The fixed test set on an env of its own, closed after: the policy's (``src``: on its
    test-time input, episodes recorded) or, without ``src``, the oracle's on s̄ (an env that does
    not render)."""
    env = make(cfg.env, render=src is not None and src.perceived)
    try:
        if src is None:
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
