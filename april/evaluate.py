"""Simulator episodes for a policy, and the paper's metric: average episode length (§4).

The metric: the number of actions until success, T (= 50) when the episode fails, averaged over a
fixed, seeded set of test episodes (reset seeds ``eval_seed, eval_seed+1, ...``; default 100),
with the success rate beside it. The policy acts **deterministically** by default (clip(μ),
``BudgetConfig.eval_deterministic``); that is the figure reported. The scripted straight-line
reference (``april.envs.policies.oracle_action``, reported as ``oracle_len``) runs on the same test set
and is reported beside it. It is a reference, not a floor: it saturates only its largest action
component, so a learned policy that moves diagonally can be shorter.

What the policy sees is a seam: ``observe(obs) -> input`` maps the env's observation dict to the
policy input. Ground truth is ``obs["state"]`` (:func:`observe_gt`); the perceived variants pass
an encoder of ``obs["image"]`` (and need an env that renders).

:func:`rollout_sim` returns the same :class:`~april.episodes.EpisodeBatch` that GP rollouts
return, so simulator training episodes and imagined ones enter the buffer alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from april.config import RunConfig
from april.envs import make
from april.envs.policies import oracle_action
from april.envs.reach import ReachEnv
from april.episodes import EpisodeBatch
from april.metrics import EVAL_LEN, EVAL_SUCCESS, RL_SIM_LEN, EpisodeRecord, Sink

Policy = Callable[[np.ndarray], np.ndarray]  # inputs (B, D) → actions (B, 3) in [-1, 1]
Observe = Callable[[dict[str, np.ndarray]], np.ndarray]


def observe_gt(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The ground-truth policy input: s̄ = (x, y, z, gx, gy, gz)."""
    return obs["state"]


def oracle_policy(states: np.ndarray) -> np.ndarray:
    """The scripted straight-line reference controller as a batched policy of s̄ (not a floor)."""
    return oracle_action(states)


@dataclass
class EvalResult:
    """Per-episode lengths (the metric: T on failure) and success, with their summary."""

    lengths: np.ndarray
    success: np.ndarray
    records: list[EpisodeRecord] = field(default_factory=list)

    @property
    def avg_len(self) -> float:
        return float(np.mean(self.lengths))

    @property
    def std_len(self) -> float:
        return float(np.std(self.lengths, ddof=1)) if len(self.lengths) > 1 else 0.0

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success))


def rollout_sim(
    env: ReachEnv,
    policy: Policy,
    seeds: list[int] | np.ndarray,
    observe: Observe = observe_gt,
    record: bool = False,
    record_frames: int = 0,
    phase: str = "sim",
    inputs: bool = False,
) -> tuple[EpisodeBatch, list[EpisodeRecord]]:
    """One simulator episode per reset seed; stops on success or after T actions.

    Returns the episodes as an EpisodeBatch (source "sim") and, with ``record``, one
    EpisodeRecord each (s̄, actions, rewards, joint positions, goal, obstacle pose; frames for the
    first ``record_frames`` episodes, rendered even when the env does not render observations).
    When ``observe`` has a ``latent_of(input) -> latent`` method (the perceived variants' observer),
    each record also holds the perceived latent φ_enc(o_t) per step (``EpisodeRecord.perceived``);
    a ``begin_episode()`` method is called after every reset, before the first ``observe``.
    With ``inputs`` the batch's ``states`` are the policy inputs ``observe`` made, (B, T+1, D), for
    a policy trained on them (the latent variants); the records keep s̄.
    """
    horizon = env.cfg.max_steps
    latent_of = getattr(observe, "latent_of", None)
    begin = getattr(observe, "begin_episode", None)
    n = len(seeds)
    states = np.zeros((n, horizon + 1, 6))
    actions = np.zeros((n, horizon, 3))
    rewards = np.zeros((n, horizon))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    xs: np.ndarray | None = None  # the policy inputs, with ``inputs``
    records: list[EpisodeRecord] = []
    for b, seed in enumerate(seeds):
        obs, info = env.reset(seed=int(seed))
        states[b, 0] = obs["state"]
        qpos, frames, obstacle = [info["qpos"].tolist()], [], _obstacle(info)
        keep_frames = record and b < record_frames
        if keep_frames:
            frames.append(obs["image"] if "image" in obs else env.render())
        if begin is not None:
            begin()
        x = observe(obs)
        if inputs:
            xs = np.zeros((n, horizon + 1, len(x))) if xs is None else xs
            xs[b, 0] = x
        perceived = [latent_of(x).tolist()] if record and latent_of is not None else None
        t = 0
        while t < horizon:
            a = np.asarray(policy(x[None]), dtype=np.float64).reshape(3)
            obs, r, term, trunc, info = env.step(a)
            actions[b, t], rewards[b, t] = np.clip(a, -1.0, 1.0), r
            t += 1
            states[b, t] = obs["state"]
            x = observe(obs)
            if xs is not None:
                xs[b, t] = x
            if perceived is not None:
                perceived.append(latent_of(x).tolist())
            if record:
                qpos.append(info["qpos"].tolist())
                if keep_frames:
                    frames.append(obs["image"] if "image" in obs else env.render())
            if term or trunc:
                success[b] = bool(term)
                break
        lengths[b] = t
        states[b, t + 1 :] = states[b, t]
        if xs is not None:
            xs[b, t + 1 :] = xs[b, t]
        if record:
            records.append(
                EpisodeRecord(
                    phase=phase,
                    index=b,
                    length=int(t if success[b] else horizon),
                    success=bool(success[b]),
                    goal=env.goal.tolist(),
                    states=states[b, : t + 1].tolist(),
                    actions=actions[b, :t].tolist(),
                    rewards=rewards[b, :t].tolist(),
                    qpos=qpos,
                    obstacle=obstacle,
                    perceived=perceived,
                    frames=np.stack(frames).astype(np.uint8) if keep_frames else None,
                    reset_seed=int(seed),
                )
            )
    batch_states = xs if xs is not None else states
    return EpisodeBatch(batch_states, actions, rewards, lengths, success, "sim"), records


def _obstacle(info: dict[str, Any]) -> dict[str, list[float]] | None:
    ob = info.get("obstacle")
    if ob is None:
        return None
    return {"pos": list(ob["pos"]), "half_size": list(ob["half_size"])}


def evaluate(
    env: ReachEnv,
    policy: Policy,
    episodes: int = 100,
    seed: int = 10_000,
    observe: Observe = observe_gt,
    record: bool = False,
    record_frames: int = 0,
) -> EvalResult:
    """Average episode length and success rate over the test episodes with seeds seed..seed+episodes-1."""
    if episodes < 1:
        raise ValueError(f"budget.eval_episodes: must be ≥ 1, got {episodes}")
    batch, records = rollout_sim(
        env, policy, np.arange(seed, seed + episodes), observe, record, record_frames, phase="eval"
    )
    return EvalResult(batch.episode_lengths(), batch.success.copy(), records)


# --- a run's simulator episodes (april.pipeline.run): training, monitoring, the test --------------


def sim_episodes(
    env: ReachEnv,
    policy: Policy,
    cfg: RunConfig,
    first: int,
    counts: dict[str, Any],
    sink: Sink,
    step: int,
    observe: Observe,
    record: bool,
) -> tuple[EpisodeBatch, list[EpisodeRecord]] | None:
    """Iteration ``step``'s simulator episodes (``budget.sim_per_iter``, while ``max_sim_episodes``
    allows; None once it is spent) from reset seeds ``first``, ``first + 1`` … (the run seed's next
    training resets, :func:`april.splits.train_seed`), the batch holding the policy inputs
    ``observe`` made (``record``: frames too): counted in ``counts`` (episodes, steps, renders), their
    mean length logged."""
    n_sim = min(cfg.budget.sim_per_iter, cfg.budget.max_sim_episodes - counts["sim_episodes"])
    if n_sim <= 0:
        return None
    seeds = first + np.arange(n_sim)
    before = env.renders
    sim, recs = rollout_sim(env, policy, seeds, observe, record=record, record_frames=n_sim, inputs=True)
    counts["renders"] += env.renders - before
    counts["sim_episodes"] += sim.size
    counts["sim_steps"] += int(sim.lengths.sum())
    sink.metric(RL_SIM_LEN, float(sim.episode_lengths().mean()), step)
    return sim, recs


def monitor(
    env: ReachEnv, policy: Policy, cfg: RunConfig, observe: Observe, sink: Sink, step: int
) -> EvalResult:
    """A monitoring evaluation (``budget.eval_every``): ``budget.eval_every_episodes`` episodes from
    ``budget.monitor_seed`` (the validation resets, never the test ones), acting on ``observe``, the
    run's test-time input (a perceived run: render → encode → act), so the ``eval/*`` curve shows
    what the final test measures. Reports ``eval/avg_len`` and ``eval/success`` at ``step``."""
    budget = cfg.budget
    result = evaluate(env, policy, budget.eval_every_episodes, budget.monitor_seed, observe)
    sink.metric(EVAL_LEN, result.avg_len, step)
    sink.metric(EVAL_SUCCESS, result.success_rate, step)
    return result


def evaluate_test_set(cfg: RunConfig, policy: Policy, observe: Observe | None, render: bool) -> EvalResult:
    """The fixed test set (``budget.eval_episodes`` from ``budget.eval_seed``) on an env of its own,
    closed after: the policy's (``observe``: its test-time input, episodes recorded, the first
    ``budget.record_frames`` with frames) or, without ``observe``, the oracle's on s̄."""
    budget, record = cfg.budget, observe is not None
    env = make(cfg.env, render=render)
    try:
        return evaluate(
            env, policy, budget.eval_episodes, budget.eval_seed, observe_gt if observe is None else observe, record,
            budget.record_frames if record else 0,
        )  # fmt: skip
    finally:
        env.close()
