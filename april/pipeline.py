"""The APRiL procedure end to end (paper §3.3, §4.1), one run, reported to a Sink: the one training
loop, for every RL input of Tables 2 and 3, read top to bottom in :func:`run`.

What differs between the kinds of run — whether the policy is trained on s̄ or on φ_enc(o_t)
(with or without held free dims), and which sources feed Ω (GP-imagined episodes, simulator
episodes, HER copies) — is read off the config once, as :class:`april.variants.Inputs`, and once
the auto-encoder is fitted it is the run's :class:`april.variants.RunInputs` (``StateInputs`` or
``LatentInputs``), which the loop asks and which hands back data only. :func:`run` holds the loop's
state (Ω, the learner, the counters, the generator) as its own locals and calls each phase where
its work is done: the dashboard's names (``april.metrics.PHASE_*``), each one call into its module:

1. **explore**         ``explore.episodes`` random-policy simulator episodes (paper: 15), plus
                        ``explore.perception_episodes`` for the auto-encoder (rendered inputs only;
                        :func:`april.envs.dataset.explore`).
2. **fit_gp**          the GP dynamics model D̂ on those transitions (eq. 6-8, :func:`april.gp.fit_gp`);
                        skipped by ``use_gp=False`` and where a latent input has no semantic dims.
3. **fit_perception**  the auto-encoder (eq. 9-11, :func:`april.variants.fit_perception`); a no-op
                        for ``input=gt``. The exploration episodes (s̄, or their frames encoded), with
                        ``her.k`` HER copies each where HER applies, seed the replay buffer Ω.
4. loop ``budget.iterations`` times:
   - **imagine**  ``budget.imagined_per_iter`` GP episodes with the current (stochastic) policy
     (``RunInputs.gp_episodes``), plus ``budget.sim_per_iter`` simulator episodes (a latent policy:
     render → encode → act) while ``budget.max_sim_episodes`` allows
     (:func:`april.evaluate.sim_episodes`);
   - **relabel**  ``her.k`` HER copies of every new episode; all of them go into Ω
     (:func:`april.replay.add_with_her`);
   - **update**   ``budget.updates_per_iter`` A2C steps on batches from Ω (eq. 2-5, value warm-up);
   - a latent run with ``perception.finetune``: a fine-tune every ``perception.finetune_every``
     iterations (``RunInputs.fine_tune``), and Ω encoded again;
   - a monitoring evaluation every ``budget.eval_every`` iterations (:func:`april.evaluate.monitor`:
     the validation resets, on the run's test-time input); a checkpoint every
     ``budget.checkpoint_every`` (``policy.pt`` in the run folder, :mod:`april.checkpoint`).
5. **evaluate**        the fixed test set (``budget.eval_episodes``) for the policy and the oracle
                        (:func:`april.evaluate.evaluate_test_set`; an s̄-trained perceived run with
                        ``perception.finetune`` fine-tunes once first), then ``final.json``
                        (:func:`april.checkpoint.write_final`).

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
from april.checkpoint import (  # noqa: F401 (re-exported: april.pipeline is where callers look)
    CHECKPOINT,
    EXPLORE_DATA,
    FINAL,
    GP_FILE,
    load_checkpoint,
    load_policy,
    resolve_device,
    save_checkpoint,
    write_final,
)
from april.config import RunConfig
from april.envs import make
from april.envs.dataset import explore
from april.evaluate import evaluate_test_set, monitor, oracle_policy, sim_episodes
from april.gp import fit_gp
from april.metrics import (
    IMAGINED_STEPS,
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
    SHARES_GT,
    SHARES_PERCEIVED,
    SIM_EPISODES,
    SIM_STEPS,
    Progress,
    Sink,
    make_durable,
)
from april.model_env import ModelEnv
from april.replay import add_with_her, fill_replay
from april.splits import train_seed
from april.variants import Inputs, uses_latent_policy

log = logging.getLogger(__name__)

_UPDATE_LOG = {  # A2C.update's terms → their metric keys
    "loss": RL_LOSS,
    "loss_value": RL_LOSS_VALUE,
    "loss_policy": RL_LOSS_POLICY,
    "entropy": RL_ENTROPY,
    "grad_norm": RL_GRAD_NORM,
    "log_std": RL_LOG_STD,
}


def run(cfg: RunConfig, sink: Sink, run_dir: Path, resume: bool = True) -> dict[str, float]:
    """Train and evaluate one APRiL run, any RL input; return the FINAL_* metrics (module doc)."""
    src = Inputs.of(cfg)  # what differs between the kinds of run
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    ckpt = load_checkpoint(run_dir, cfg) if resume else None
    resumed = ckpt is not None
    progress = Progress(sink, SHARES_PERCEIVED if src.perceived else SHARES_GT)  # each phase's measured cost
    # 1. explore: random-policy simulator episodes (paper §4.1), frames only for an image input
    seed = train_seed(cfg.seed)  # the run seed's training resets (april.splits)
    ds = explore(
        cfg,
        src.perceived,
        seed,
        run_dir / EXPLORE_DATA,
        progress.of(PHASE_EXPLORE),
        resume=resume,
        resumed=resumed,
    )
    # the exploration transitions Ω gets: all of them, or the first (the rest trains the auto-encoder only)
    rl_ds = ds if src.replay_all else ds.first_episodes(cfg.explore.episodes)
    env = make(cfg.env, render=src.perceived)  # the training env (and the monitoring evaluations')
    try:
        # 2. fit_gp: D̂ on those transitions (eq. 6-8)
        gp = fit_gp(
            cfg, src.gp, rl_ds, sink, progress.of(PHASE_FIT_GP), run_dir / GP_FILE, device, reuse=resumed
        )
        model_env = None if gp is None else ModelEnv(gp, env)  # imagined episodes
        # 3. fit_perception: the auto-encoder (eq. 9-11), and the policy's inputs on it
        inputs = src.fit_encoder(cfg, ds, sink, progress, run_dir, device, reuse=resumed, same_fit=resume)
        # Ω seeded with the exploration episodes (+ HER copies where the input has goal dims)
        her_k = cfg.her.k if src.her and cfg.her.enabled else 0
        if cfg.her.enabled and cfg.her.k > 0 and not src.her:
            log.info("HER off for input=%s, m=%d, ω=%g: no input dims are the goal",
                     cfg.input.value, cfg.perception.m, cfg.perception.omega)  # fmt: skip
        counts = {
            "sim_episodes": ds.n_episodes,
            "sim_steps": len(ds),
            "imagined_steps": 0,
            "renders": ds.renders,
        }
        done, wall_before = 0, 0.0  # the last iteration done, seconds of earlier attempts
        horizon = cfg.env.max_steps
        episodes = inputs.episodes(rl_ds, horizon)
        if ckpt:  # a resumed run: the fine-tunes done by its checkpoint
            done, wall_before = int(ckpt["iteration"]), float(ckpt["wall_s"])
            inputs.resume(done)
        rng = np.random.default_rng(cfg.seed)
        buffer = fill_replay(cfg, src.dim, her_k, episodes, env, rng)
        # the learner: fresh (its input normaliser from a sample of Ω's inputs) or the checkpoint's
        sample = None if ckpt else buffer.sample(4096, rng).states
        agent = A2C(obs_dim=src.dim, cfg=cfg.a2c, device=device, seed=cfg.seed)
        if ckpt:
            agent.load_state_dict(ckpt["a2c"])
            rng.bit_generator.state = ckpt["rng"]
            counts.update(ckpt["counts"])
            log.info("resuming %s at iteration %d of %d", run_dir, done, cfg.budget.iterations)
        else:
            agent.net.set_normalizer(sample)
        budget, iters = cfg.budget, cfg.budget.iterations
        # 4. the loop, after a resumed run's checkpoint
        for step in range(done + 1, iters + 1):
            at = f"iteration {step}/{iters}"
            # imagine: GP episodes with the current (stochastic) policy, and the simulator's
            progress(PHASE_IMAGINE, (step - 1) / iters, at)
            new = []
            if model_env is not None and budget.imagined_per_iter > 0:
                imagined = inputs.gp_episodes(model_env, agent.policy(), budget.imagined_per_iter, rng)
                counts["imagined_steps"] += int(imagined.lengths.sum())
                sink.metric(RL_IMAGINED_LEN, float(imagined.episode_lengths().mean()), step)
                sink.metric(RL_IMAGINED_SUCCESS, float(imagined.success.mean()), step)
                new.append(imagined)
            first = train_seed(cfg.seed, counts["sim_episodes"])  # the run seed's next training reset
            got = sim_episodes(
                env, agent.policy(), cfg, first, counts, sink, step, inputs.observe, inputs.record
            )
            if got is not None:  # None once budget.max_sim_episodes is spent
                inputs.saw(*got)
                new.append(got[0])
            # relabel: her.k HER copies of every new episode; all of them go into Ω
            progress(PHASE_RELABEL, (step - 1) / iters, at)
            for batch in new:
                add_with_her(buffer, batch, her_k, env, rng)
            # update: A2C steps (eq. 2-5) on batches drawn uniformly over Ω's steps
            progress(PHASE_UPDATE, (step - 0.5) / iters, at)
            stats: dict[str, float] = {}
            for _ in range(budget.updates_per_iter):
                batch = buffer.sample(cfg.a2c.batch_size, rng)
                stats = agent.update(batch)
            for name, value in stats.items():
                sink.metric(_UPDATE_LOG[name], value, step)
            for key, value in ((RL_BUFFER_EPISODES, len(buffer)), (SIM_EPISODES, counts["sim_episodes"]),
                               (SIM_STEPS, counts["sim_steps"]), (IMAGINED_STEPS, counts["imagined_steps"])):  # fmt: skip
                sink.metric(key, value, step)
            if inputs.finetune_due(step, iters):  # a latent run: Ω is encoded again after it
                inputs.fine_tune()
                episodes = inputs.episodes(rl_ds, horizon)
                buffer = fill_replay(cfg, src.dim, her_k, episodes, env, rng)
            # the validation curve every budget.eval_every iterations and at the last (a run shorter
            # than eval_every still draws one), on the run's test-time input
            if budget.eval_every and (step % budget.eval_every == 0 or step == iters):
                monitor(env, agent.policy(budget.eval_deterministic), cfg, inputs.test_observe, sink, step)
            if step % budget.checkpoint_every == 0 or step == iters:
                make_durable(sink)  # the points of the iterations a resume will skip are stored first
                save_checkpoint(
                    run_dir, cfg, agent, rng, step, counts, wall_before + time.perf_counter() - t0
                )
        if inputs.finetune_before_test():  # an s̄-trained perceived run: the RL frames used once
            inputs.fine_tune()
        # 5. evaluate: the fixed test set, the policy on its test-time input (episodes recorded)
        # beside the scripted oracle on s̄
        progress(PHASE_EVALUATE, 0.0, f"{budget.eval_episodes} test episodes")
        policy = agent.policy(budget.eval_deterministic)
        result = evaluate_test_set(cfg, policy, inputs.test_observe, render=src.perceived)
        for record in result.records:
            sink.episode(record)
        oracle = evaluate_test_set(cfg, oracle_policy, None, render=False)
        artifacts, extra = inputs.final()
        wall = wall_before + time.perf_counter() - t0
        return write_final(
            sink, progress, run_dir, cfg, agent, rng, counts, wall, result, oracle, artifacts, extra
        )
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
