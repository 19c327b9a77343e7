"""The APRiL procedure end to end (paper §3.3, §4.1), one run, reported to a Sink: the one training
loop, for every RL input of Tables 2 and 3.

What differs between the kinds of run — whether the policy is trained on s̄ or on φ_enc(o_t)
(with or without held free dims), and which sources feed Ω (GP-imagined episodes, simulator
episodes, HER copies) — is read off the config once, as :class:`april.variants.Inputs`, and once
the auto-encoder is fitted it is the run's :class:`april.variants.RunInputs` (``StateInputs`` or
``LatentInputs``); the loop below (:mod:`april.loop`) asks them, and runs the same phases for all. The phases are the names the dashboard shows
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

import time
from pathlib import Path

import torch

from april.config import RunConfig
from april.envs import make
from april.loop import (  # noqa: F401 (re-exported: april.pipeline is where callers look)
    CHECKPOINT,
    EXPLORE_DATA,
    EXPLORE_SEED_BASE,
    FINAL,
    GP_FILE,
    Training,
    explore,
    fit_gp,
    load_checkpoint,
    load_policy,
    resolve_device,
    save_checkpoint,
)
from april.metrics import Sink
from april.variants import Inputs, uses_latent_policy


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
    # 1. explore: random-policy simulator episodes (paper §4.1)
    ds = explore(cfg, src, sink, run_dir, resume, resumed)
    env = make(cfg.env, render=src.perceived)  # the training env (and the monitoring evaluations')
    try:
        # 2. fit_gp: D̂ on the exploration transitions Ω gets (eq. 6-8): all of them, or the first
        # (the rest trains the auto-encoder only)
        rl_ds = ds if src.replay_all else ds.first_episodes(cfg.explore.episodes)
        model_env = fit_gp(cfg, src, rl_ds, env, sink, run_dir, device, reuse=resumed)
        # 3. fit_perception: the auto-encoder (eq. 9-11), and the policy's inputs on it
        inputs = src.fit_encoder(cfg, ds, sink, run_dir, device, reuse=resumed, same_fit=resume)
        # Ω seeded with the exploration episodes (+ HER), and the learner (or the checkpoint's)
        loop = Training(cfg, src, sink, run_dir, env, device, ds, rl_ds, inputs, model_env, ckpt, t0)
        # 4. the loop: imagine → relabel → update, fine-tunes, monitoring, checkpoints
        iters = cfg.budget.iterations
        for step in range(loop.iteration + 1, iters + 1):  # after a resumed run's checkpoint
            new = loop.imagine(step)
            loop.relabel(step, new)
            loop.update_policy(step)
            if inputs.finetune_due(step, iters):  # a latent run: Ω is encoded again after it
                inputs.fine_tune()
                loop.refill()
            loop.validate(step)
            loop.checkpoint(step)
        if inputs.finetune_before_test():  # an s̄-trained perceived run: the RL frames used once
            inputs.fine_tune()
        # 5. evaluate: the fixed test set, the policy beside the scripted oracle
        return loop.evaluate()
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
