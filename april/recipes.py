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
- ``quick``: a perceived ``reach`` run in about a minute on a laptop-class CPU, still learning
  (the quick preset of issue 20; ``april bench speed`` measures it).
- ``goal``: L_r weighted toward what moves and toward the goal sphere, on the decoder only (issue
  26's candidate, ``results/perception.md``): the decoder draws the goal, so the viewer's goal
  sliders move a visible sphere (plain L1 draws none). Not the default: the s̄ policy's validation
  avg_len on its perceived state is 4.48 against 4.27 under the plain loss (3 seeds, the same policy
  and frames per seed; 5.01 with the weights reaching the encoder too; docs/design.md, Perception).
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

GOAL: dict[str, Any] = {
    "input": "perceived",  # a decoder to inspect: the policy reads the perceived state
    "perception.recon_weight": 10.0,
    "perception.goal_weight": 200.0,
    "perception.weights_decoder_only": True,
}

RECIPES: dict[str, dict[str, Any]] = {"default": {}, "v1": V1, "quick": QUICK, "goal": GOAL}

DESCRIPTIONS: dict[str, str] = {
    "default": "The defaults: a 6-epoch auto-encoder fit at batch 32 on supersampled frames.",
    "v1": "The recipe of the results up to 2026-12-16: 30 epochs at batch 64, multisampled frames.",
    "quick": "A perceived reach run in about a minute here, smaller but still learning.",
    "goal": "L_r weighted toward moving pixels and the goal: the decoder draws the goal, so the viewer's "
    "goal sliders move it (issue 26); the policy's avg_len is a little worse under it.",
}


def recipe(name: str) -> dict[str, Any]:
    """The dotted overrides of recipe ``name`` (a copy); a ValueError naming the known ones otherwise."""
    if name not in RECIPES:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(RECIPES)}")
    return dict(RECIPES[name])
