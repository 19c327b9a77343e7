"""`april bench agent --signed-tuning`: both advantage variants get the same tuning grid, scored on the
validation resets only, and each is tested at its own best point."""

from __future__ import annotations

from typer.testing import CliRunner

from april.bench import agent
from april.cli import app
from april.config import RunConfig
from april.splits import TEST_SEED, VALIDATION_EPISODES, VALIDATION_SEED, split_of


def test_both_variants_get_the_same_grid_on_validation() -> None:
    jobs = agent.tuning_jobs()
    points = agent.grid_points()
    assert len(points) == 8 and len(jobs) == 2 * len(points)
    by_variant: dict[bool, list[tuple[float, float, float]]] = {}
    for label, overrides in jobs:
        cfg = RunConfig.model_validate(overrides)  # every job is a valid run
        assert (cfg.budget.eval_seed, cfg.budget.eval_episodes) == (VALIDATION_SEED, VALIDATION_EPISODES)
        assert cfg.budget.eval_seed != TEST_SEED and cfg.seed == agent.TUNING_SEED
        assert cfg.seed not in (0, 1, 2)  # not a seed the tested rows train on
        assert label.split("#")[0] == ("clamped" if cfg.a2c.positive_advantage else "signed")
        by_variant.setdefault(cfg.a2c.positive_advantage, []).append(
            (cfg.a2c.lr, cfg.a2c.beta, cfg.a2c.entropy)
        )
    assert by_variant[True] == by_variant[False]  # the same tuning budget for both
    assert (1e-3, 1.0, 1e-3) in by_variant[True]  # the defaults are a point of the grid


def test_each_variant_is_tested_at_its_own_best_validation_point() -> None:
    n = len(agent.grid_points())
    scores = {f"clamped#{i}": 3.0 + i for i in range(n)} | {f"signed#{i}": 40.0 - i for i in range(n)}
    scores["signed#2"] = 5.0
    best = agent.best_points(scores)
    assert best["clamped"] == agent.grid_points()[0] and best["signed"] == agent.grid_points()[2]


def test_the_flag_is_refused_for_other_benches() -> None:
    res = CliRunner().invoke(app, ["bench", "gp", "--signed-tuning"])
    assert res.exit_code == 2 and "--signed-tuning is for `april bench agent` only" in res.output


def test_rows_and_ablations_evaluate_on_validation_not_test() -> None:
    """Issue 34: the bench's rows and ablations compare settings, so they read the validation resets."""
    for quick in (False, True):
        _, jobs = agent.row_jobs(quick, [0, 1])
        assert {label.split("#")[0] for label, _ in jobs} >= {"reach", "ablation:no_gp"}
        for _, overrides in jobs:
            cfg = RunConfig.model_validate(overrides)
            assert cfg.budget.eval_seed == VALIDATION_SEED != TEST_SEED
            assert split_of(cfg.budget.eval_seed, cfg.budget.eval_episodes) == "validation"
