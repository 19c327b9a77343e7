"""The train, validation and test reset ranges are disjoint for every run seed and episode count the
config allows, and the config's defaults point at them."""

from __future__ import annotations

import pytest

from april import splits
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
        # issue 34: a monitoring range inside the test resets (or reaching into them from below)
        ({"budget.monitor_seed": splits.TEST_SEED}, "budget.monitor_seed"),
        (
            {"budget.monitor_seed": splits.TEST_SEED - 5, "budget.eval_every_episodes": 20},
            "budget.monitor_seed",
        ),
    ],
)
def test_evaluation_in_training_resets_or_monitoring_in_test_resets_is_refused(
    overrides: dict, field: str
) -> None:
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


def test_a_real_runs_training_episodes_reset_from_its_train_range(tmp_path) -> None:  # noqa: ANN001
    """Issue 34: not the constants but the code that runs. A tiny real run (seed 3, gt input): each of
    its exploration episodes (read back from the run's explore.npz) starts where a reset with the next
    seed of ``train_range(3, ·)`` starts; its RL simulator episodes (the loop's own sim_episodes, on the
    trained policy) reset with seeds of that range too; its test episodes with test seeds."""
    import numpy as np

    from april.envs import make
    from april.envs.dataset import Dataset
    from april.evaluate import observe_gt, sim_episodes
    from april.metrics import MemorySink
    from april.pipeline import EXPLORE_DATA, load_policy, run

    cfg = load_config(
        overrides={
            "seed": 3, "input": "gt", "threads": 1, "explore.episodes": 3, "gp.train_iters": 10,
            "budget.iterations": 1, "budget.imagined_per_iter": 8, "budget.updates_per_iter": 1,
            "budget.eval_episodes": 3, "budget.eval_every": 0, "budget.sim_per_iter": 2,
            "budget.max_sim_episodes": 6,
        }
    )  # fmt: skip
    sink = MemorySink()
    run(cfg, sink, tmp_path)
    ds = Dataset.load(tmp_path / EXPLORE_DATA)
    env = make(cfg.env, render=False)
    try:
        firsts = [ds.states[ds.episode == e][0] for e in np.unique(ds.episode)]
        want = splits.train_range(3, len(firsts))
        for first, seed in zip(firsts, want, strict=True):
            obs, _ = env.reset(seed=seed)
            assert np.allclose(first, obs["state"]), seed
        other, _ = env.reset(seed=splits.TEST_SEED)
        assert not np.allclose(firsts[0], other["state"])  # the check tells resets apart
        # the RL loop's simulator episodes, from where the run's count stood
        counts = {"sim_episodes": len(firsts), "sim_steps": 0, "renders": 0}
        agent = load_policy(tmp_path / "policy.pt")
        first = splits.train_seed(cfg.seed, counts["sim_episodes"])  # as the loop asks it
        got = sim_episodes(
            env, agent.policy(deterministic=False), cfg, first, counts, MemorySink(), 1, observe_gt, True
        )
    finally:
        env.close()
    assert got is not None
    seeds = [r.reset_seed for r in got[1]]
    assert seeds == list(splits.train_range(3, len(firsts) + 2))[len(firsts) :]
    evals = [r.reset_seed for r in sink.episodes if r.phase == "eval"]
    assert evals == list(splits.eval_range(splits.TEST_SEED, 3))
    assert all(splits.split_of(s, 1) == "test" for s in evals)
