"""Named recipes (``--preset NAME``): dotted overrides laid under a config's own.

A recipe is a base, not a config: ``load_config(preset="quick", overrides=[...])`` applies the recipe,
then the file, then ``--set``, and validates once. Three are named here, for the CLI
(``april train --preset quick``), the API (``preset`` beside ``config`` in ``POST /api/runs``) and the
benchmarks:

- ``default``: the defaults themselves (no overrides): 30 epochs on supersampled frames (``env.antialias``).
- ``v1``: the recipe the results up to 2026-12-16 were made with (issue 20's "old recipe"): the
  auto-encoder fitted for 30 epochs under eq. 9's plain L1, on frames MuJoCo multisampled
  (``env.antialias``). ``april bench speed`` times it beside ``fast`` in the same run.
- ``fast``: the auto-encoder fitted for 6 epochs: the fits 4.2× and a Table 2
  seed 2.5× faster than ``v1`` (``results/speed.md``), but the perceived rows' validation avg_len
  3.46 → 6.69 (ω = 1, one seed): not the default, for runs where time matters more than the last
  steps.
- ``quick``: a perceived ``reach`` run in about a minute on a laptop-class CPU, still learning
  (the quick preset of issue 20; ``april bench speed`` measures it).
- ``goal``: L_r weighted toward what moves and toward the goal sphere (issue 26's candidate,
  ``results/perception.md``): the decoder draws the goal, so the viewer's goal sliders move a
  visible sphere (plain L1 draws none). Not the default yet: the policy's validation avg_len under
  it has still to be checked over seeds, and the arm's reconstruction L1 is 1.12× the default's.
"""

from __future__ import annotations

from typing import Any

V1: dict[str, Any] = {
    "env.antialias": "msaa",
    "perception.epochs": 30,
    "perception.recon_weight": 0.0,
    "perception.goal_weight": 0.0,
}

FAST: dict[str, Any] = {
    "perception.epochs": 6,
}

QUICK: dict[str, Any] = {
    "name": "quick",
    "input": "perceived",
    "explore.perception_episodes": 5,
    "explore.goal_resamples": 3,
    "perception.epochs": 8,
    "budget.iterations": 25,
    "budget.eval_episodes": 30,
    "budget.eval_every": 0,
}

GOAL: dict[str, Any] = {
    "input": "perceived",  # a decoder to inspect: the policy reads the perceived state
    "perception.recon_weight": 10.0,
    "perception.goal_weight": 200.0,
}

RECIPES: dict[str, dict[str, Any]] = {"default": {}, "v1": V1, "fast": FAST, "quick": QUICK, "goal": GOAL}

DESCRIPTIONS: dict[str, str] = {
    "default": "The defaults: 30-epoch auto-encoder fit on supersampled frames.",
    "v1": "The recipe of the results up to 2026-12-16: 30-epoch auto-encoder fit, multisampled frames.",
    "fast": "A 6-epoch auto-encoder fit: 4.2× faster fits, 2.5× a Table 2 seed; weaker perception.",
    "quick": "A perceived reach run in about a minute here, smaller but still learning.",
    "goal": "L_r weighted toward moving pixels and the goal: the decoder draws the goal, so the viewer's "
    "goal sliders move it (issue 26; the policy check is still to do).",
}


def recipe(name: str) -> dict[str, Any]:
    """The dotted overrides of recipe ``name`` (a copy); a ValueError naming the known ones otherwise."""
    if name not in RECIPES:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(RECIPES)}")
    return dict(RECIPES[name])
