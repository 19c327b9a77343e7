"""Auto-encoder fit recipes judged by the policy that uses them (issue 20's tries, docs/design.md).

    python -m benchmarks.fit_recipes SEED NAME [perception.KEY=VALUE ...] [--work DIR]

For one seed: the default exploration data and an s̄ (ground-truth) policy, both made once and kept
in ``--work`` (default ``fit-recipes/`` under the system temp folder), then one auto-encoder fitted
with the given overrides on one torch thread; the s̄ policy acts on its perceived state on the 100
validation resets (:data:`april.splits.VALIDATION_SEED`), and its goal and gripper errors are taken on
the scripted oracle's frames of 30 validation resets. Prints one JSON line (``fit_s``, ``avg_len``,
``success``, ``goal_cm``, ``grip_cm``) and writes it to ``<work>/res_<SEED>_<NAME>.json``. Recipes
compared on the same seed share the policy and the frames, so their difference is the fit's alone.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> dict[str, object]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fit_recipes", description=__doc__.split("\n")[0])
    p.add_argument("seed", type=int)
    p.add_argument("name")
    p.add_argument("overrides", nargs="*", help="dotted config overrides, e.g. perception.epochs=6")
    p.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "fit-recipes")
    a = p.parse_args(argv)

    import torch

    from april import pipeline
    from april.bench.perception import oracle_frames
    from april.checkpoint import load_policy
    from april.config import load_config
    from april.envs import make
    from april.envs.dataset import Dataset, collect_random, explore_options
    from april.evaluate import evaluate
    from april.metrics import NullSink
    from april.perception import evaluate_perception, train_perception
    from april.splits import VALIDATION_EPISODES, VALIDATION_SEED, train_seed
    from april.variants import PerceivedObserver, perception_groups

    torch.set_num_threads(1)
    work: Path = a.work
    work.mkdir(parents=True, exist_ok=True)
    cfg = load_config(overrides=["input=perceived", f"seed={a.seed}", "threads=1", *a.overrides])
    explore = work / f"explore_s{a.seed}.npz"
    if explore.exists():
        ds = Dataset.load(explore)
    else:
        ds = collect_random(cfg.env.model_copy(update={"render": True}), cfg.explore_total,
                            seed=train_seed(cfg.seed), **explore_options(cfg.explore))  # fmt: skip
        ds.save(explore)
    policy_file = work / f"gt_s{a.seed}" / "policy.pt"
    if not policy_file.exists():
        gt = load_config(overrides=["input=gt", f"seed={a.seed}", "threads=1", "budget.eval_episodes=10",
                                    f"budget.eval_seed={VALIDATION_SEED}"])  # fmt: skip
        pipeline.run(gt, NullSink(), policy_file.parent)
    agent = load_policy(policy_file)
    frames, states = ds.perception_frames()
    t = time.perf_counter()
    model, _ = train_perception(
        frames, states, cfg.perception, NullSink(), seed=a.seed, groups=perception_groups(ds)
    )
    fit_s = time.perf_counter() - t
    oracle = work / "oracle_frames.npz"
    if oracle.exists():
        z = np.load(oracle)
        of, os_ = z["f"], z["s"]
    else:
        of, os_ = oracle_frames(cfg.env, 30, VALIDATION_SEED)
        np.savez(oracle, f=of, s=os_)
    err = evaluate_perception(model, of, os_)
    env = make(cfg.env, render=True)
    try:
        res = evaluate(env, agent.policy(deterministic=True), VALIDATION_EPISODES, VALIDATION_SEED,
                       PerceivedObserver(model, False))  # fmt: skip
    finally:
        env.close()
    out: dict[str, object] = {
        "seed": a.seed, "name": a.name, "overrides": a.overrides, "fit_s": round(fit_s, 1),
        "avg_len": res.avg_len, "success": res.success_rate, "frames": int(len(frames)),
        "grip_cm": round(100 * float(np.mean([err[k] for k in ("x", "y", "z")])), 3),
        "goal_cm": round(100 * float(np.mean([err[k] for k in ("gx", "gy", "gz")])), 3),
    }  # fmt: skip
    print(json.dumps(out))  # noqa: T201
    (work / f"res_{a.seed}_{a.name}.json").write_text(json.dumps(out) + "\n")
    return out


if __name__ == "__main__":
    main()
