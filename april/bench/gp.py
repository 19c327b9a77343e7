"""`april bench gp`: GP dynamics fit time, one-step quality, multi-step oracle fidelity, step cost.

Writes results/gp.json and results/gp.md. Keys (a contract): ``fit_s``, ``step_ms.sim_render``,
``step_ms.sim``, ``step_ms.gp_single``, ``step_ms.gp_batch``, ``ratio_render_over_batch``,
``ratio_render_over_single``, ``nlpd.gp``, ``nlpd.linear``, ``rmse_m.gp``, ``rmse_m.linear``, and
``oracle.*`` (the scripted oracle driven through the GP and through the simulator from the same
starts and goals).

- fit: 15 random-policy episodes (750 transitions, seeds 0-14), the default ``GPConfig``.
- quality: 10 held-out random episodes (seeds 1000-1009), one-step Δpos; NLPD in nats per
  transition (summed over the three axes), RMSE in metres over all axes; beside a least-squares
  linear baseline fitted on the same data.
- step cost, all measured in this run with ``torch.set_num_threads(2)``: (a) a rendered 64×64
  simulator step, (b) an unrendered simulator step, (c) one ``ModelEnv.step`` of a single
  episode, (d) one ``ModelEnv.step`` of 1,024 episodes divided by the episode-steps it advanced.
"""

from __future__ import annotations

import logging
import os
import time

import numpy as np
import torch
import typer

from april.config import EnvConfig, GPConfig
from april.dynamics import GPDynamics, LinearDynamics, ModelEnv, gaussian_nlpd, rmse
from april.envs import make
from april.envs.dataset import Dataset, collect_random
from april.envs.policies import oracle_action, random_action
from april.results import markdown_table, write_results

log = logging.getLogger(__name__)

TARGET_RATIO = 300.0  # issue 3: (a)/(d) ≥ 300


def _transitions(ds: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return ds.states[:, :3], ds.actions, ds.next_states[:, :3]


def _sim_step_ms(render: bool, steps: int) -> float:
    env = make("reach", render=render, image_size=64)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    env.step(random_action(rng))  # warm the renderer
    total = 0.0
    for _ in range(steps):
        a = random_action(rng)
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        total += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    env.close()
    return total / steps * 1e3


def _gp_step_ms(menv: ModelEnv, batch: int, calls: int, seed: int) -> tuple[float, float]:
    """(ms per episode-step, ms per step() call) over ``calls`` calls of B random actions."""
    rng = np.random.default_rng(seed)
    menv.reset(batch, rng)
    menv.step(random_action(rng, batch))  # warm-up
    total, advanced = 0.0, 0
    for _ in range(calls):
        if menv.done.all() or menv.t >= menv.max_steps:
            menv.reset(batch, rng)
        a = random_action(rng, batch)
        active = int((~menv.done).sum())
        t0 = time.perf_counter()
        menv.step(a)
        total += time.perf_counter() - t0
        advanced += active
    return total / max(advanced, 1) * 1e3, total / calls * 1e3


def _oracle(gp: GPDynamics, episodes: int, seed0: int) -> dict[str, float]:
    """The oracle in the simulator and in the GP from the same start and goal (seeds seed0…)."""
    env = make("reach", render=False)
    lens, succ, final_pos, goals = [], [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed0 + i)
        goals.append(env.goal)
        term = trunc = False
        while not (term or trunc):
            obs, _, term, trunc, _ = env.step(oracle_action(obs["state"]))
        lens.append(env.t if term else env.cfg.max_steps)
        succ.append(term)
        final_pos.append(env.gripper_pos)
    g = np.array(goals)
    starts = np.repeat(env.initial_gripper_pos[None], episodes, axis=0)
    batch = ModelEnv(gp, env).rollout(oracle_action, episodes, np.random.default_rng(seed0), starts, g)
    env.close()
    gp_len = batch.episode_lengths()
    gp_final = batch.states[np.arange(episodes), batch.lengths, :3]
    sim_len, sim_final = np.array(lens), np.array(final_pos)
    return {
        "episodes": episodes,
        "len_sim": float(sim_len.mean()),
        "len_gp": float(gp_len.mean()),
        "len_diff": float(gp_len.mean() - sim_len.mean()),
        "len_abs_diff": float(np.abs(gp_len - sim_len).mean()),
        "success_sim": float(np.mean(succ)),
        "success_gp": float(batch.success.mean()),
        "final_dist_sim_m": float(np.linalg.norm(sim_final - g, axis=1).mean()),
        "final_dist_gp_m": float(np.linalg.norm(gp_final - g, axis=1).mean()),
        "final_pos_gap_m": float(np.linalg.norm(gp_final - sim_final, axis=1).mean()),
    }


def run(quick: bool = False) -> dict:
    """Measure and write results/gp.{json,md}; return the figures."""
    torch.set_num_threads(2)
    n_train, n_test = (5, 3) if quick else (15, 10)
    cfg = GPConfig(train_iters=30) if quick else GPConfig()
    train = collect_random(EnvConfig(render=False), n_train, seed=0)
    test = collect_random(EnvConfig(render=False), n_test, seed=1000)

    t0 = time.perf_counter()
    gp = GPDynamics(cfg).fit(*_transitions(train))
    fit_s = time.perf_counter() - t0
    lin = LinearDynamics().fit(*_transitions(train))
    held = _transitions(test)
    out: dict = {
        "fit_s": fit_s,
        "n_train": gp.n_train,
        "n_test": len(test),
        "kernel": cfg.kernel,
        "train_iters": cfg.train_iters,
        "variance_rank": gp.rank,
        "nlpd": {"gp": gaussian_nlpd(gp, *held), "linear": gaussian_nlpd(lin, *held)},
        "rmse_m": {"gp": rmse(gp, *held), "linear": rmse(lin, *held)},
    }
    _, var = gp.predict(held[0], held[1])
    out["std_m_held_out"] = {"median": float(np.median(np.sqrt(var))), "max": float(np.sqrt(var).max())}
    out["oracle"] = _oracle(gp, 20 if quick else 100, seed0=2000)

    steps = 50 if quick else 300
    free = gp.replace(max_std=None)  # time full batches: no episode stops for uncertainty
    env = make("reach", render=False)
    menv = ModelEnv(free, env)
    single, _ = _gp_step_ms(menv, 1, steps, seed=1)
    per_step, per_call = _gp_step_ms(menv, 1024, 10 if quick else 40, seed=2)
    env.close()
    out["step_ms"] = {
        "sim_render": _sim_step_ms(True, steps),
        "sim": _sim_step_ms(False, steps),
        "gp_single": single,
        "gp_batch": per_step,
        "gp_batch_call": per_call,
    }
    sm = out["step_ms"]
    out["batch"] = 1024
    out["ratio_render_over_batch"] = sm["sim_render"] / sm["gp_batch"]
    out["ratio_render_over_single"] = sm["sim_render"] / sm["gp_single"]
    out["target_ratio"] = TARGET_RATIO
    out["target_met"] = bool(out["ratio_render_over_batch"] >= TARGET_RATIO)
    out["threads"] = torch.get_num_threads()
    out["load_avg_1m"] = os.getloadavg()[0]
    out["quick"] = quick

    body = _markdown(out)
    write_results("gp", out, body, title="GP dynamics: fit, quality, imagined-step cost")
    typer.echo(body)
    return out


def _markdown(o: dict) -> str:
    sm, orc = o["step_ms"], o["oracle"]
    cost = [
        {"step": "(a) simulator, rendered 64×64", "ms": sm["sim_render"], "× cheaper than (a)": 1.0},
        {
            "step": "(b) simulator, no render",
            "ms": sm["sim"],
            "× cheaper than (a)": sm["sim_render"] / sm["sim"],
        },
        {
            "step": "(c) GP, single episode",
            "ms": sm["gp_single"],
            "× cheaper than (a)": o["ratio_render_over_single"],
        },
        {
            "step": f"(d) GP, per episode in a batch of {o['batch']}",
            "ms": sm["gp_batch"],
            "× cheaper than (a)": o["ratio_render_over_batch"],
        },
    ]
    quality = [
        {"model": "GP", "NLPD (nats)": o["nlpd"]["gp"], "RMSE (mm)": o["rmse_m"]["gp"] * 1e3},
        {"model": "linear", "NLPD (nats)": o["nlpd"]["linear"], "RMSE (mm)": o["rmse_m"]["linear"] * 1e3},
    ]
    oracle = [
        {"": "episode length", "simulator": orc["len_sim"], "GP": orc["len_gp"]},
        {"": "success rate", "simulator": orc["success_sim"], "GP": orc["success_gp"]},
        {
            "": "final distance to goal (mm)",
            "simulator": orc["final_dist_sim_m"] * 1e3,
            "GP": orc["final_dist_gp_m"] * 1e3,
        },
    ]
    verdict = (
        "met" if o["target_met"] else f"MISSED by {o['target_ratio'] / o['ratio_render_over_batch']:.2f}×"
    )
    return (
        f"Fit: {o['n_train']} transitions, {o['kernel']} ARD kernel, {o['train_iters']} Adam steps: "
        f"{o['fit_s']:.1f} s (variance cache rank {o['variance_rank']}).\n\n"
        f"## Step cost ({o['threads']} torch threads, 1-min load average {o['load_avg_1m']:.1f})\n\n"
        + markdown_table(cost)
        + f"\nTarget (a)/(d) ≥ {o['target_ratio']:.0f}: **{verdict}** "
        f"(one batch call of {o['batch']}: {sm['gp_batch_call']:.2f} ms).\n\n"
        f"## One-step quality on {o['n_test']} held-out transitions\n\n"
        + markdown_table(quality)
        + f"\nGP predictive std on held-out inputs: median {o['std_m_held_out']['median'] * 1e3:.2f} mm, "
        f"max {o['std_m_held_out']['max'] * 1e3:.2f} mm.\n\n"
        f"## Scripted oracle, {orc['episodes']} episodes from the same starts and goals\n\n"
        + markdown_table(oracle)
        + f"\nMean |length difference| per episode {orc['len_abs_diff']:.2f} steps; mean gap between the "
        f"final GP and simulator positions {orc['final_pos_gap_m'] * 1e3:.1f} mm.\n"
    )
