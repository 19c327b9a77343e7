"""Named recipes (``--preset NAME``): dotted overrides laid under a config's own.

A recipe is a base, not a config: ``load_config(preset="quick", overrides=[...])`` applies the recipe,
then the file, then ``--set``, and validates once. Three are named here, for the CLI
(``april train --preset quick``), the API (``preset`` beside ``config`` in ``POST /api/runs``) and the
benchmarks:

- ``default``: the defaults themselves (no overrides): 6 epochs at batch 32 (peak lr 6e-3) on
  supersampled frames (``env.antialias``, ``perception.epochs``).
- ``v1``: the recipe the results up to 2026-12-16 were made with (issue 20's "old recipe"): the
  auto-encoder fitted for 30 epochs at batch 64 (peak lr 3e-3) under eq. 9's plain L1, on frames
  MuJoCo multisampled (``env.antialias``). ``april bench speed`` times it beside the defaults in the
  same run. (The recipe ``fast``, 6 epochs at batch 64, is gone: the defaults are as fast and keep
  the perceived rows' avg_len, which it did not.)
- ``quick``: a perceived ``reach`` run, still learning: 83 s on a quiet 2-core machine (``results/speed.json``)
  (the quick preset of issue 20; ``april bench speed`` measures it).

(The recipe ``goal``, issue 26's goal-weighted L_r on the main decoder, is gone too: every perceived
fit now trains a drawing decoder beside its own, ``perception.draw_epochs``, so the viewer's goal
sliders move a visible sphere by default and the policy reads the plain fit's encoder.)
"""

from __future__ import annotations

from typing import Any

V1: dict[str, Any] = {
    "env.antialias": "msaa",
    "perception.epochs": 30,
    "perception.batch_size": 64,
    "perception.lr": 3e-3,
    "perception.recon_weight": 0.0,
    "perception.goal_weight": 0.0,
    "perception.draw_epochs": 0,  # decoded with the fit's own decoder, as then
}

QUICK: dict[str, Any] = {
    "name": "quick",
    "input": "perceived",
    "explore.perception_episodes": 5,
    "explore.goal_resamples": 3,
    "budget.iterations": 25,
    "budget.eval_episodes": 30,
    "budget.eval_every": 0,
}

RECIPES: dict[str, dict[str, Any]] = {"default": {}, "v1": V1, "quick": QUICK}

DESCRIPTIONS: dict[str, str] = {
    "default": "The defaults: a 6-epoch auto-encoder fit at batch 32 on supersampled frames.",
    "v1": "The recipe of the results up to 2026-12-16: 30 epochs at batch 64, multisampled frames.",
    "quick": "A perceived reach run, smaller but still learning: 83 s on a quiet 2-core machine "
    "(results/speed.json), 2-2.5 minutes on a busy one.",
}


def recipe(name: str) -> dict[str, Any]:
    """The dotted overrides of recipe ``name`` (a copy); a ValueError naming the known ones otherwise."""
    if name not in RECIPES:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(RECIPES)}")
    return dict(RECIPES[name])
