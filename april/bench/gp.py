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
- step cost, all measured in this run with ``torch.set_num_threads(2)``, in alternating blocks
  and reported as medians: (a) a rendered 64×64 simulator step, (b) an unrendered simulator
  step, (c) one ``ModelEnv.step`` of a single episode, (d) one ``ModelEnv.step`` of 1,024
  episodes divided by the episode-steps it advanced.
"""

from __future__ import annotations

import logging
import os
import sys
import time

# On a shared, oversubscribed machine OpenMP's default spin-waiting makes two torch threads slower
# than one (a waiting thread burns the time slice its partner needs). Passive waiting, set before
# torch loads OpenMP, removes that; the results record the policy in effect.
_TORCH_PRELOADED = "torch" in sys.modules  # then the policy above came too late to matter
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import typer  # noqa: E402

from april.config import EnvConfig, GPConfig  # noqa: E402
from april.envs import make  # noqa: E402
from april.envs.dataset import Dataset, collect_random  # noqa: E402
from april.envs.policies import oracle_action, random_action  # noqa: E402
from april.gp import GPDynamics, LinearDynamics, gaussian_nlpd, rmse  # noqa: E402
from april.model_env import ModelEnv  # noqa: E402
from april.results import markdown_table, write_results  # noqa: E402

log = logging.getLogger(__name__)

TARGET_RATIO = 300.0  # issue 3: (a)/(d) ≥ 300


def _transitions(ds: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return ds.states[:, :3], ds.actions, ds.next_states[:, :3]


class _Stepper:
    """One step of one kind, timed; resets (untimed) when its episode(s) end."""

    def __init__(self, kind: str, gp: GPDynamics, batch: int, seed: int) -> None:
        self.kind, self.batch = kind, batch
        self.rng = np.random.default_rng(seed)
        self.env = make("reach", render=kind == "sim_render", image_size=64)
        self.menv = ModelEnv(gp, self.env) if kind.startswith("gp") else None
        self._reset()

    def _reset(self) -> None:
        if self.menv is None:
            self.env.reset(seed=int(self.rng.integers(1 << 30)))
        else:
            self.menv.reset(self.batch, self.rng)

    def step(self) -> float:
        """Seconds per episode-step of one call."""
        a = random_action(self.rng, None if self.menv is None else self.batch)
        if self.menv is None:
            t0 = time.perf_counter()
            _, _, term, trunc, _ = self.env.step(a)
            dt = time.perf_counter() - t0
            if term or trunc:
                self._reset()
            return dt
        active = int((~self.menv.done).sum())
        t0 = time.perf_counter()
        self.menv.step(a)
        dt = time.perf_counter() - t0
        if self.menv.done.all():
            self._reset()
        return dt / active


def _step_costs(gp: GPDynamics, rounds: int, batch: int) -> dict[str, float]:
    """Median ms per episode-step of (a)-(d), measured in alternating blocks, round by round.

    Alternating blocks put every kind under the same machine load, and the median drops the calls
    that a busy shared machine stretched. Blocks (not single calls) keep the software renderer's
    threads and torch's spinning OpenMP threads from timing each other. ``gp_batch_call`` is the
    median time of one call of B episodes.
    """
    kinds = {"sim_render": (1, 20), "sim": (1, 20), "gp_single": (1, 20), "gp_batch": (batch, 3)}
    steppers = {k: _Stepper(k, gp, b, seed=i) for i, (k, (b, _)) in enumerate(kinds.items())}
    times: dict[str, list[float]] = {k: [] for k in kinds}
    for st in steppers.values():
        st.step()  # warm-up: renderer, buffers
    for _ in range(rounds):
        for k, st in steppers.items():
            times[k].extend(st.step() for _ in range(kinds[k][1]))
    for st in steppers.values():
        st.env.close()
    out = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    out["gp_batch_call"] = out["gp_batch"] * batch
    out["calls"] = {k: len(v) for k, v in times.items()}
    return out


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
        "fit_points": min(cfg.fit_points, gp.n_train),
        "variance_rank": gp.rank,
        "nlpd": {"gp": gaussian_nlpd(gp, *held), "linear": gaussian_nlpd(lin, *held)},
        "rmse_m": {"gp": rmse(gp, *held), "linear": rmse(lin, *held)},
    }
    _, var = gp.predict(held[0], held[1])
    out["std_m_held_out"] = {"median": float(np.median(np.sqrt(var))), "max": float(np.sqrt(var).max())}
    out["oracle"] = _oracle(gp, 20 if quick else 100, seed0=2000)
    out["oracle_mean"] = _oracle(gp.replace(sample=False), 20 if quick else 100, seed0=2000)

    free = gp.replace(max_std=None)  # time full batches: no episode stops for uncertainty
    out["step_ms"] = _step_costs(free, rounds=4 if quick else 25, batch=1024)
    sm = out["step_ms"]
    out["batch"] = 1024
    out["ratio_render_over_batch"] = sm["sim_render"] / sm["gp_batch"]
    out["ratio_render_over_single"] = sm["sim_render"] / sm["gp_single"]
    out["target_ratio"] = TARGET_RATIO
    out["target_met"] = bool(out["ratio_render_over_batch"] >= TARGET_RATIO)
    out["threads"] = torch.get_num_threads()
    out["omp_wait_policy"] = (
        "default (torch loaded first)" if _TORCH_PRELOADED else os.environ["OMP_WAIT_POLICY"]
    )
    out["load_avg_1m"] = os.getloadavg()[0]
    out["quick"] = quick

    body = _markdown(out)
    write_results("gp", out, body, title="GP dynamics: fit, quality, imagined-step cost")
    typer.echo(body)
    return out


def _markdown(o: dict) -> str:
    sm, orc, orm = o["step_ms"], o["oracle"], o["oracle_mean"]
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
        {
            "": "episode length",
            "simulator": orc["len_sim"],
            "GP sampled": orc["len_gp"],
            "GP mean": orm["len_gp"],
        },
        {
            "": "success rate",
            "simulator": orc["success_sim"],
            "GP sampled": orc["success_gp"],
            "GP mean": orm["success_gp"],
        },
        {
            "": "final distance to goal (mm)",
            "simulator": orc["final_dist_sim_m"] * 1e3,
            "GP sampled": orc["final_dist_gp_m"] * 1e3,
            "GP mean": orm["final_dist_gp_m"] * 1e3,
        },
        {
            "": "mean abs. length difference to the simulator",
            "simulator": 0.0,
            "GP sampled": orc["len_abs_diff"],
            "GP mean": orm["len_abs_diff"],
        },
        {
            "": "final GP-simulator position gap (mm)",
            "simulator": 0.0,
            "GP sampled": orc["final_pos_gap_m"] * 1e3,
            "GP mean": orm["final_pos_gap_m"] * 1e3,
        },
    ]
    verdict = (
        "met" if o["target_met"] else f"MISSED by {o['target_ratio'] / o['ratio_render_over_batch']:.2f}×"
    )
    return (
        f"Fit: {o['n_train']} transitions, {o['kernel']} ARD kernel, {o['train_iters']} Adam steps on the "
        f"marginal likelihood of {o['fit_points']} of them, posterior on all: {o['fit_s']:.1f} s "
        f"(variance cache rank {o['variance_rank']}).\n\n"
        f"## Step cost ({o['threads']} torch threads, OMP_WAIT_POLICY {o['omp_wait_policy']}, "
        f"1-min load average {o['load_avg_1m']:.1f})\n\n"
        "Median ms per episode-step over alternating blocks of each kind (the same load for all).\n\n"
        + markdown_table(cost)
        + f"\nTarget (a)/(d) ≥ {o['target_ratio']:.0f}: **{verdict}** "
        f"(one batch call of {o['batch']}: {sm['gp_batch_call']:.2f} ms).\n\n"
        f"## One-step quality on {o['n_test']} held-out transitions\n\n"
        + markdown_table(quality)
        + f"\nGP predictive std on held-out inputs: median {o['std_m_held_out']['median'] * 1e3:.2f} mm, "
        f"max {o['std_m_held_out']['max'] * 1e3:.2f} mm.\n\n"
        f"## Scripted oracle, {orc['episodes']} episodes from the same starts and goals\n\n"
        + markdown_table(oracle)
        + "\nGP sampled: s + μ + σε (what the learner gets); GP mean: s + μ (`gp.sample=false`).\n"
    )
