"""The train, validation and test reset ranges are disjoint for every run seed and episode count the
config allows, and the config's defaults point at them."""

from __future__ import annotations

import pytest

from april import pipeline, splits
from april.config import BudgetConfig, ConfigError, ExploreConfig, RunConfig, load_config


def _limit(model: type, field: str, kind: str = "le") -> int:
    """A field's bound as the config declares it (``le`` / ``ge``)."""
    for meta in model.model_fields[field].metadata:
        if hasattr(meta, kind):
            return int(getattr(meta, kind))
    raise AssertionError(f"{model.__name__}.{field} has no {kind} bound")


def test_the_three_ranges_are_disjoint_for_every_allowed_run() -> None:
    max_eval = _limit(BudgetConfig, "eval_episodes")
    max_monitor = _limit(BudgetConfig, "eval_every_episodes")
    test = splits.eval_range(splits.TEST_SEED, max_eval)
    validation = splits.eval_range(splits.VALIDATION_SEED, max_monitor)
    assert not splits.overlap(test, validation)
    # every simulator episode a run may roll out: exploration (both kinds) or the RL loop's, capped
    most = max(
        _limit(ExploreConfig, "episodes") + _limit(ExploreConfig, "perception_episodes"),
        _limit(BudgetConfig, "max_sim_episodes"),
    )
    max_seed = _limit(RunConfig, "seed")
    assert max_seed == 2**31 - 1
    for seed in (0, 1, 2, 4, 1000, max_seed):
        train = splits.train_range(seed, most)
        assert train.start >= splits.TRAIN_SEED_BASE
        assert not splits.overlap(train, test) and not splits.overlap(train, validation)
        assert train.stop < 2**63  # int64 reset seeds (numpy), no overflow
    # the default budgets: the seeds of one run never reach the next run seed's range
    assert ExploreConfig().total(images=True) + 4 * 40 <= splits.TRAIN_STRIDE
    # a range of the defaults, by value
    assert list(splits.train_range(2, 3)) == [1_002_000, 1_002_001, 1_002_002]
    assert not splits.overlap(range(0, 5), range(5, 9)) and splits.overlap(range(0, 6), range(5, 9))


def test_the_pipeline_draws_training_resets_from_the_train_range() -> None:
    assert pipeline.EXPLORE_SEED_BASE == splits.TRAIN_SEED_BASE


def test_config_defaults_test_on_test_and_monitor_on_validation() -> None:
    b = BudgetConfig()
    assert (b.eval_seed, b.eval_episodes) == (splits.TEST_SEED, splits.TEST_EPISODES)
    assert b.monitor_seed == splits.VALIDATION_SEED
    assert splits.split_of(b.eval_seed, b.eval_episodes) == "test"
    assert splits.split_of(b.monitor_seed, b.eval_every_episodes) == "validation"
    assert splits.split_of(123, 5) == "other"
    meta = splits.split_meta(b.eval_seed, b.eval_episodes)
    assert meta["split"] == "test"
    assert meta["test_seeds"] == {"first": 10_000, "count": 100}
    assert meta["validation_seeds"] == {"first": 50_000, "count": 100}
    # evaluated on validation (a tuning run): named so, the test range still recorded
    val = splits.split_meta(splits.VALIDATION_SEED, 20)
    assert val["split"] == "validation" and val["test_seeds"]["first"] == splits.TEST_SEED


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"budget.eval_seed": 999_990, "budget.eval_episodes": 20}, "budget.eval_seed"),
        ({"budget.monitor_seed": 999_999, "budget.eval_every_episodes": 2}, "budget.monitor_seed"),
        ({"budget.eval_seed": splits.TRAIN_SEED_BASE}, "budget.eval_seed"),
    ],
)
def test_evaluation_resets_inside_the_training_range_are_refused(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        load_config(overrides=overrides)


def test_no_config_description_cites_a_test_split_figure() -> None:
    """Defaults were chosen on the old test resets; their descriptions cite no figure measured there
    (the record of those tries is docs/results.md's appendix)."""
    cited = ["19.93", "13.40", "10.79", "7.23", "13.4 to 10.2", "12% of the test", "of the test resets"]
    from april.docs import config_markdown

    text = config_markdown()
    for figure in cited:
        assert figure not in text, figure
