"""`april bench envs`: simulator step cost, the oracle's and the random policy's episode lengths, the camera.

Writes results/envs.json (keys ``oracle_len.reach``, ``oracle_len.reach_obstacle``, ``random_len.*``,
``success.*``, ``sim_step_ms.render``, ``sim_step_ms.no_render``, ``camera.*``, ``obstacle_between``,
``obstacle_parked``: the shares of the test resets whose box was a "between" draw or parked) and
results/envs.md.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from tqdm.auto import tqdm

from april.config import BudgetConfig, EnvConfig
from april.envs import ALL_ENVS, make
from april.envs.policies import BoxAwareOracle, lower_bound_steps, oracle_action, random_action
from april.envs.visibility import camera_report
from april.results import markdown_table, write_results

log = logging.getLogger(__name__)


def _episode_lengths(name: str, policy: str, episodes: int, seed0: int) -> tuple[np.ndarray, np.ndarray]:
    env = make(name, render=False)
    rng = np.random.default_rng(seed0)
    lens, succ = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed0 + i)
        term = trunc = False
        while not (term or trunc):
            a = oracle_action(obs["state"]) if policy == "oracle" else random_action(rng)
            obs, _, term, trunc, _ = env.step(a)
        lens.append(env.t if term else env.cfg.max_steps)
        succ.append(term)
    env.close()
    return np.array(lens), np.array(succ)


def _obstacle_kinds(episodes: int, seed0: int) -> tuple[float, float]:
    """Shares of the test resets whose box is a "between" placement, and parked (april.envs.obstacle)."""
    env = make("reach_obstacle", render=False)
    kinds = [env.reset(seed=seed0 + i)[1]["obstacle"] for i in range(episodes)]
    env.close()
    return float(np.mean([k["between"] for k in kinds])), float(np.mean([k["parked"] for k in kinds]))


# --- issue 33: the box-aware reference controller and the per-reset floor (their own section) ----------
def box_aware_and_floor(episodes: int, seed0: int) -> dict[str, dict[str, float]]:
    """``box_aware_oracle_len`` (reach_obstacle: :class:`~april.envs.policies.BoxAwareOracle`, which knows
    the box) with its std and success, and on every env ``lower_bound_len``: the mean over the resets of
    :func:`~april.envs.policies.lower_bound_steps` (straight line, no obstacle, the action bound)."""
    out: dict[str, dict[str, float]] = {"lower_bound_len": {}, "lower_bound_len_std": {}}
    for name in ALL_ENVS:
        env = make(name, render=False)
        floors, lens, succ = [], [], []
        for i in range(episodes):
            obs, info = env.reset(seed=seed0 + i)
            s = obs["state"]
            floors.append(lower_bound_steps(s[0:3], s[3:6], env.cfg.distance_threshold))
            if not env.has_obstacle:
                continue
            box = info["obstacle"]
            policy = BoxAwareOracle(s[0:3], s[3:6], np.asarray(box["pos"]), np.asarray(box["half_size"]))
            term = trunc = False
            while not (term or trunc):
                obs, _, term, trunc, _ = env.step(policy(obs["state"]))
            lens.append(env.t if term else env.cfg.max_steps)
            succ.append(term)
        env.close()
        out["lower_bound_len"][name] = float(np.mean(floors))
        out["lower_bound_len_std"][name] = float(np.std(floors, ddof=1))
        if lens:
            out.setdefault("box_aware_oracle_len", {})[name] = float(np.mean(lens))
            out.setdefault("box_aware_oracle_len_std", {})[name] = float(np.std(lens, ddof=1))
            out.setdefault("box_aware_oracle_success", {})[name] = float(np.mean(succ))
    return out


def _box_aware_md(out: dict) -> str:
    rows = [
        {
            "env": n,
            "lower bound len": f"{out['lower_bound_len'][n]:.2f} ± {out['lower_bound_len_std'][n]:.2f}",
            "box-aware oracle len": (
                f"{out['box_aware_oracle_len'][n]:.2f} ± {out['box_aware_oracle_len_std'][n]:.2f}"
                if n in out.get("box_aware_oracle_len", {})
                else "–"
            ),
            "box-aware success": (
                f"{out['box_aware_oracle_success'][n]:.2f}"
                if n in out.get("box_aware_oracle_success", {})
                else "–"
            ),
        }
        for n in ALL_ENVS
    ]
    return (
        "\nLimits (issue 33): `lower_bound_len` is the per-reset fewest steps any policy needs under the action "
        "bound (0.05 m per axis a step) to come within the success radius, straight line, no obstacle; "
        "`box_aware_oracle_len` is the straight-line oracle planned around the known box (one waypoint beside "
        "the box inflated by the fingers' reach, `april.envs.policies.BoxAwareOracle`): what a policy that "
        "perceives the box perfectly could approach. ± is the std over resets.\n\n" + markdown_table(rows)
    )


# --- end of issue 33's section -----------------------------------------------------------------------


def _step_ms(render: bool, steps: int) -> float:
    env = make("reach", render=render)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    env.step(random_action(rng))  # warm the renderer
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(random_action(rng))
        if term or trunc:
            env.reset()
    dt = (time.perf_counter() - t0) / steps * 1000
    env.close()
    return dt


def run(quick: bool = False) -> dict:
    torch.set_num_threads(2)
    episodes = 20 if quick else BudgetConfig().eval_episodes
    seed0 = BudgetConfig().eval_seed
    out: dict = {"episodes": episodes, "eval_seed": seed0}
    jobs = [(n, p) for n in ALL_ENVS for p in ("oracle", "random")]
    for name, policy in tqdm(jobs, desc="episodes"):
        lens, succ = _episode_lengths(name, policy, episodes, seed0)
        out.setdefault(f"{policy}_len", {})[name] = float(lens.mean())
        out.setdefault(f"{policy}_len_std", {})[name] = float(lens.std(ddof=1))  # april.stats: ddof 1
        out.setdefault(f"{policy}_success", {})[name] = float(succ.mean())
    out["obstacle_between"], out["obstacle_parked"] = _obstacle_kinds(episodes, seed0)
    out.update(box_aware_and_floor(episodes, seed0))  # issue 33
    steps = 100 if quick else 500
    out["sim_step_ms"] = {"render": _step_ms(True, steps), "no_render": _step_ms(False, steps)}
    env = make("reach")
    out["camera"] = camera_report(env, 20 if quick else 100)
    env.close()
    rows = [
        {
            "env": n,
            "oracle len": f"{out['oracle_len'][n]:.2f} ± {out['oracle_len_std'][n]:.2f}",
            "oracle success": out["oracle_success"][n],
            "random len": f"{out['random_len'][n]:.2f} ± {out['random_len_std'][n]:.2f}",
            "random success": out["random_success"][n],
        }
        for n in ALL_ENVS
    ]
    cam = out["camera"]
    body = (
        f"Episode lengths over {episodes} seeded test episodes (seeds {seed0}…), T = 50, failure counts 50.\n\n"
        + markdown_table(rows)
        + "\n| simulator step | ms |\n|---|---|\n"
        + f"| rendered 64×64 | {out['sim_step_ms']['render']:.2f} |\n"
        + f"| no render | {out['sim_step_ms']['no_render']:.2f} |\n\n"
        + f"Camera: over {cam['resets']} seeded resets the unoccluded goal covers ≥ "
        f"{cam['goal_px_unoccluded_min']} px (mean {cam['goal_px_unoccluded_mean']:.1f}) at 64×64; "
        f"the arm or the table hides more than half of it in {cam['occluded_fraction']:.0%} of resets.\n\n"
        + f"Obstacle: on the same test resets {out['obstacle_between']:.0%} of the boxes are 'between' "
        f"placements (on the gripper→goal segment; `env.obstacle.between_prob` is "
        f"{EnvConfig().obstacle.between_prob} per draw, and redraws favour the others) and "
        f"{out['obstacle_parked']:.0%} are parked.\n" + _box_aware_md(out)  # issue 33
    )
    name = "envs_quick" if quick else "envs"  # a smoke run never replaces the real figures
    write_results(name, out, body, title="Environments: step cost, reference controllers, camera")
    print(body)  # noqa: T201 - the benchmark's table, printed as the CLI promises
    return out
