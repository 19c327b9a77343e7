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

import logging
import time
from pathlib import Path

import numpy as np
import torch

from april.a2c import A2C
from april.config import RLInput, RunConfig
from april.envs import make
from april.envs.dataset import Dataset, collect_random, explore_options
from april.episodes import EpisodeBatch
from april.evaluate import evaluate, observe_gt, oracle_policy
from april.loop import (  # noqa: F401 (re-exported: april.pipeline is where callers look)
    CHECKPOINT,
    EXPLORE_DATA,
    EXPLORE_SEED_BASE,
    FINAL,
    GP_FILE,
    add_with_her,
    buffer_inputs,
    dataset_episodes,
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
from april.replay import ReplayBuffer
from april.variants import (
    PerceivedObserver,
    SimFrames,
    finetune_perception,
    fit_perception_phase,
    run_latent,
    uses_latent_policy,
)

log = logging.getLogger(__name__)


def run(cfg: RunConfig, sink: Sink, run_dir: Path, resume: bool = True) -> dict[str, float]:
    """Train and evaluate one APRiL run; return the FINAL_* metrics (see the module doc)."""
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
    report_progress(
        sink, PHASE_FIT_PERCEPTION, 0.0, "not needed for input=gt" if cfg.input == RLInput.gt else ""
    )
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
    # the straight-line reference acts on s̄: an env that does not render (as the latent loop's)
    ref_env = make(cfg.env, render=False)
    oracle = evaluate(ref_env, oracle_policy, cfg.budget.eval_episodes, cfg.budget.eval_seed)
    ref_env.close()
    for record in result.records:
        sink.episode(record)
    test_env.close()
    env.close()
    wall = wall_before + time.perf_counter() - t0
    return report_final(sink, run_dir, cfg, agent, rng, iters, counts, wall, result, oracle)
