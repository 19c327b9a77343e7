"""The rows of the paper's Tables 2 and 3, their budgets and configs, and the claims between them.

Rows are the table in ``shared/DESIGN.md``. Per env and seed:

- **The s̄ policy is trained once and shared** by the ``gt`` row and every ``perceived`` row with
  m = n, ω > 0: in the paper's procedure (§3.3, first case) that policy never sees an image, so
  its training does not depend on ω. One :func:`april.pipeline.run` with ``input=perceived``
  trains it (GP + HER on s̄) and the first such row's auto-encoder; the ``gt`` row re-evaluates
  the same policy on s̄, and each further ω fits its own auto-encoder on the same exploration
  frames and evaluates render → encode → act. A row's ``wall_s`` is the shared training (the
  base run less its own perception fit and test) plus that row's own fit and test.
- **Latent-input rows** (m < n, ω = 0, gt+perceived) each train their own policy on φ_enc of
  simulator frames (:func:`april.pipeline.run`), with the budget in :data:`LATENT`.

- **The budget-matched row** (Table 3, ``budget`` = ``latent``): (6,6) trained as the s̄ row but
  with the latent rows' simulator budget (:data:`LATENT`: its RL loop adds ``sim_per_iter``
  simulator episodes per iteration), so the paper's (8,6) < (6,6) claim is judged at equal
  simulator episodes and renders; the table shows both (6,6) rows with their ``sim_episodes`` and
  ``renders``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from april.config import ConfigError, ExploreConfig, RunConfig, load_config


@dataclass(frozen=True)
class Row:
    """One row of the paper's tables."""

    table: int
    env: str
    input: str
    n: int | None
    m: int | None
    omega: float | None
    paper: float
    budget: str = ""  # "latent": the latent rows' simulator budget (LATENT) on a row that has its own

    @property
    def semantic(self) -> bool:
        """Trained on s̄ (gt, or perceived with m = n and ω > 0)."""
        return self.input == "gt" or (
            self.input == "perceived" and self.m == self.n and (self.omega or 0) > 0
        )

    @property
    def shares_base(self) -> bool:
        """Evaluated from the shared s̄ base run (a semantic row at the paper's budget)."""
        return self.semantic and not self.budget

    @property
    def budget_name(self) -> str:
        """The budget column: ``latent`` (LATENT's simulator episodes) or ``paper`` (exploration only)."""
        return "latent" if self.budget or not self.semantic else "paper"

    @property
    def label(self) -> str:
        base = self.input if self.n is None else f"{self.input} n={self.n} m={self.m} ω={self.omega}"
        return base + (f" ({self.budget} budget)" if self.budget else "")


ROWS: tuple[Row, ...] = (
    Row(2, "reach", "gt", None, None, None, 3.10),
    Row(2, "reach", "perceived", 6, 6, 1.0, 12.42),
    Row(2, "reach", "perceived", 6, 6, 0.5, 17.06),
    Row(2, "reach", "perceived", 6, 0, 0.0, 30.94),
    Row(3, "reach_obstacle", "gt", None, None, None, 8.45),
    Row(3, "reach_obstacle", "gt+perceived", 6, 0, 0.0, 5.44),
    Row(3, "reach_obstacle", "perceived", 16, 0, 0.0, 37.04),
    Row(3, "reach_obstacle", "perceived", 6, 6, 1.0, 28.55),
    Row(3, "reach_obstacle", "perceived", 8, 6, 1.0, 20.83),
)
# Rows of our own beside the paper's: (6,6) at the latent rows' budget, for the (8,6) < (6,6) claim
# at equal simulator episodes and renders (not a dashboard preset: the paper has no such row).
MATCHED: tuple[Row, ...] = (Row(3, "reach_obstacle", "perceived", 6, 6, 1.0, 28.55, budget="latent"),)


# --- the atlas (issue 34, `april reproduce --atlas`): the ω × (n − m) space, tables of their own --
# 4: reach (6,6) over ω (0: a latent-input policy; ω > 0: the shared s̄ policy, each ω its own
# auto-encoder); 5: reach_obstacle n − m at m = 6, ω = 1 (every point at the latent budget, so
# (6,6) is the budget-matched row), and ω at (8,6); 6: the smoke atlas (2 points, --quick) the tests run.
_NAN = float("nan")  # no paper figure
ATLAS: tuple[Row, ...] = (
    *(Row(4, "reach", "perceived", 6, 6, w, _NAN) for w in (0.1, 0.25, 0.5, 1.0, 2.0, 4.0)),
    Row(4, "reach", "perceived", 6, 6, 0.0, _NAN),
    Row(5, "reach_obstacle", "perceived", 6, 6, 1.0, _NAN, budget="latent"),
    *(Row(5, "reach_obstacle", "perceived", 6 + k, 6, 1.0, _NAN) for k in (2, 4, 6)),
    *(Row(5, "reach_obstacle", "perceived", 8, 6, w, _NAN) for w in (0.25, 4.0)),
    Row(6, "reach", "perceived", 6, 6, 0.5, _NAN),
    Row(6, "reach", "perceived", 6, 6, 1.0, _NAN),
)
ATLAS_TABLES: dict[int, str] = {4: "atlas_reach", 5: "atlas_reach_obstacle", 6: "atlas_smoke"}
ATLAS_CLAIMS: dict[int, tuple[tuple[RowId, RowId], ...]] = {}  # filled below CLAIMS (RowId)


def table_rows(table: int) -> list[Row]:
    """The rows ``april reproduce --table N`` runs: the paper's, then ours (:data:`MATCHED`); an
    atlas table's (:data:`ATLAS`)."""
    return [r for r in (*ROWS, *MATCHED, *ATLAS) if r.table == table]


# The orderings the paper's tables state, each judged on the paired difference (april.stats):
# adjacent rows in the paper's order, "A < B" (shorter episodes). Rows named (input, n, m, ω, budget).
RowId = tuple[str, int | None, int | None, float | None, str]
CLAIMS: dict[int, tuple[tuple[RowId, RowId], ...]] = {
    2: (
        (("gt", None, None, None, ""), ("perceived", 6, 6, 1.0, "")),
        (("perceived", 6, 6, 1.0, ""), ("perceived", 6, 6, 0.5, "")),
        (("perceived", 6, 6, 0.5, ""), ("perceived", 6, 0, 0.0, "")),
    ),
    3: (
        (("gt+perceived", 6, 0, 0.0, ""), ("gt", None, None, None, "")),
        (("gt", None, None, None, ""), ("perceived", 8, 6, 1.0, "")),
        # the auxiliary-dims claim at equal budgets: (8,6) against (6,6) with the latent budget
        (("perceived", 8, 6, 1.0, ""), ("perceived", 6, 6, 1.0, "latent")),
        (("perceived", 6, 6, 1.0, ""), ("perceived", 16, 0, 0.0, "")),
    ),
}

# The atlas's claims ("more free dims help on the obstacle", "ω matters above 0.1"), judged as the
# tables' are; "reversed" says the setting matters the other way.
ATLAS_CLAIMS.update(
    {
        4: (
            (("perceived", 6, 6, 1.0, ""), ("perceived", 6, 6, 0.1, "")),
            (("perceived", 6, 6, 4.0, ""), ("perceived", 6, 6, 0.1, "")),
            (("perceived", 6, 6, 0.1, ""), ("perceived", 6, 6, 0.0, "")),
        ),
        5: (
            (("perceived", 8, 6, 1.0, ""), ("perceived", 6, 6, 1.0, "latent")),
            (("perceived", 12, 6, 1.0, ""), ("perceived", 6, 6, 1.0, "latent")),
            (("perceived", 8, 6, 4.0, ""), ("perceived", 8, 6, 0.25, "")),
        ),
        6: ((("perceived", 6, 6, 1.0, ""), ("perceived", 6, 6, 0.5, "")),),
    }
)

# Budgets on top of the RunConfig defaults (dotted overrides). Latent-input rows need simulator
# episodes (the GP imagines only the semantic dims, and nothing at all for ω = 0; see
# april.variants), so every one of them gets the same extra simulator budget.
_LATENT_ITERATIONS, _LATENT_SIM_PER_ITER = 40, 4
LATENT: dict[str, Any] = {
    "budget.iterations": _LATENT_ITERATIONS,
    "budget.sim_per_iter": _LATENT_SIM_PER_ITER,
    # exploration + RL: every episode the loop may roll out
    "budget.max_sim_episodes": ExploreConfig().total(images=True) + _LATENT_SIM_PER_ITER * _LATENT_ITERATIONS,
}
SEEDS = 10  # `april reproduce --seeds` default: the committed tables' seeds 0-9 (issue 34: claims need ≥ 5)
QUICK: dict[str, Any] = {
    "explore.episodes": 4,
    "explore.perception_episodes": 2,
    "explore.goal_resamples": 1,
    "perception.epochs": 2,
    "perception.channels": [8, 16, 16, 32],
    "perception.hidden": 64,
    "budget.iterations": 3,
    "budget.imagined_per_iter": 32,
    "budget.updates_per_iter": 5,
    "budget.eval_episodes": 5,
    "budget.eval_every": 0,
}
QUICK_LATENT: dict[str, Any] = {"budget.sim_per_iter": 2, "budget.max_sim_episodes": 12}


# What each row sets (its env, RL input, n/m/ω, seed and name): a variant's overrides may not.
ROW_FIELDS: tuple[str, ...] = (
    "env.name",
    "input",
    "perception.n",
    "perception.m",
    "perception.omega",
    "seed",
    "name",
)
TAG_RE = re.compile(r"[a-z0-9][a-z0-9_-]{0,39}")


def check_overrides(extra: dict[str, Any], tables: list[int], quick: bool = False) -> None:
    """Refuse (ConfigError, one line per problem) overrides that touch a row's own fields, or that
    some row of ``tables`` would not validate with — before anything runs."""
    problems = []
    for key in extra:
        hit = next(
            (f for f in ROW_FIELDS if key == f or f.startswith(key + ".") or key.startswith(f + ".")), None
        )
        if hit is not None:
            if hit.startswith(key + "."):
                what = f"a section holding {hit}, which each row of the table sets"
            else:
                what = "a field each row of the table sets" + (f" (inside {hit})" if key != hit else "")
            problems.append(
                f"--set {key}: {what}; the rows fix {', '.join(ROW_FIELDS)} — override any other field, "
                "one by one (e.g. env.camera.extra_azimuths=[330])"
            )
    if problems:
        raise ConfigError("\n".join(problems))
    for row in (*ROWS, *MATCHED, *ATLAS):
        if row.table in tables:
            try:
                row_config(row, 0, quick, extra)
            except ConfigError as err:
                raise ConfigError(
                    f"with the overrides, the row {row.label!r} (table {row.table}) is invalid:\n{err}"
                ) from None


def check_tag(tag: str) -> str:
    """A variant's name as it goes into file and group names: lower-case letters, digits, - and _."""
    if not TAG_RE.fullmatch(tag):
        raise ConfigError(
            f"--tag {tag!r}: use 1-40 lower-case letters, digits, '-' or '_', starting with a letter or "
            "digit (it names results/table<N>_<tag>.* and the group reproduce-table<N>-<tag>)"
        )
    return tag


def table_name(table: int, quick: bool, tag: str = "") -> str:
    """The results files' stem: ``table3``, ``table3_quick``, ``table3_twoview``, ``table3_twoview_quick``;
    an atlas table's: ``atlas_reach`` (…)."""
    stem = ATLAS_TABLES.get(table, f"table{table}")
    return f"{stem}{'_' + tag if tag else ''}{'_quick' if quick else ''}"


# The tables read the encoder alone: a row fits no drawing decoder (issue 26's, for the viewer; it leaves
# the encoder and so every figure as it is, tests/test_perception.py, and would add 3 decoder epochs to
# each perceived row). A variant may set it (`--set perception.draw_epochs=3 --tag drawn`).
TABLES: dict[str, Any] = {"perception.draw_epochs": 0}


def row_config(row: Row, seed: int, quick: bool, extra: dict[str, Any] | None = None) -> RunConfig:
    """The RunConfig of one row and seed (for a semantic row: the shared base run)."""
    ov: dict[str, Any] = {
        "env.name": row.env,
        "seed": seed,
        "name": f"t{row.table}-{row.input}",
        "threads": 2,
        **TABLES,
    }
    if row.semantic:
        ov.update(
            {
                "input": "perceived",
                "perception.n": 6,
                "perception.m": 6,
                "perception.omega": row.omega if row.omega else 1.0,
            }
        )
        if row.budget:
            ov.update(LATENT)
    else:
        ov.update(
            {"input": row.input, "perception.n": row.n, "perception.m": row.m, "perception.omega": row.omega}
        )
        ov.update(LATENT)
    if quick:
        ov.update(QUICK)
        if row.budget_name == "latent":
            ov.update(QUICK_LATENT)
    ov.update(extra or {})
    if row.budget_name == "latent" and not quick and "budget.max_sim_episodes" not in (extra or {}):
        # LATENT's cap, under the variant's own exploration and RL budgets (the default: LATENT's)
        c = load_config(overrides=ov)
        ov["budget.max_sim_episodes"] = (
            c.explore.total(images=True) + c.budget.sim_per_iter * c.budget.iterations
        )
    return load_config(overrides=ov)
