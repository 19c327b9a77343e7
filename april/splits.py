"""Reset-seed ranges: which episodes train, which tune and monitor, which the committed tables test on.

- **train**: exploration and RL simulator episodes of run seed ``s`` reset with seeds
  ``TRAIN_SEED_BASE + TRAIN_STRIDE · s + i`` for its ``i``-th simulator episode (:func:`train_range`).
  Every one is ≥ ``TRAIN_SEED_BASE``, so above both ranges below for every run seed the config
  allows (``seed`` ≤ 2**31 − 1: the largest reset seed is about 2.1e12, well inside int64 and what
  gymnasium's seeding takes). A run with more than ``TRAIN_STRIDE`` simulator episodes shares
  training resets with the next run seed; that never touches validation or test.
- **validation**: ``VALIDATION_SEED`` .. + ``VALIDATION_EPISODES``: everything that tunes, benches,
  ablates or monitors (the monitoring evaluations of ``budget.eval_every`` start at
  ``budget.monitor_seed``, this range by default; ``april bench speed`` evaluates here).
- **fresh**: ``FRESH_SEED`` .. + ``FRESH_EPISODES``: in no split; only ``april bench fresh`` reads
  them (do the policies hold on resets nothing was tuned or tested on?).
- **test**: ``budget.eval_seed`` (default ``TEST_SEED``) .. + ``budget.eval_episodes``: the final
  evaluation of a run and the committed tables of ``april reproduce`` only. Nothing is tuned on it.

:func:`split_meta` is what every ``april reproduce`` results file records (``meta.split``,
``meta.test_seeds``, ``meta.validation_seeds``). ``tests/test_splits.py`` asserts the three are
disjoint for every run seed and episode count the config allows.
"""

from __future__ import annotations

from typing import Any

TRAIN_SEED_BASE = 1_000_000
TRAIN_STRIDE = 1000  # reset seeds between run seeds' training ranges
TEST_SEED = 10_000
TEST_EPISODES = 100
VALIDATION_SEED = 50_000
VALIDATION_EPISODES = 100
FRESH_SEED = 200_000  # resets outside every split: `april bench fresh` (generalisation check)
FRESH_EPISODES = 300

SPLITS = ("train", "validation", "test")


def train_range(run_seed: int, episodes: int) -> range:
    """The reset seeds of run seed ``run_seed``'s first ``episodes`` simulator episodes (exploration
    first, then the RL loop's)."""
    if run_seed < 0 or episodes < 0:
        raise ValueError(f"train_range: run seed and episodes must be ≥ 0, got {run_seed}, {episodes}")
    first = train_seed(run_seed)
    return range(first, first + episodes)


def train_seed(run_seed: int, episode: int = 0) -> int:
    """The reset seed of run seed ``run_seed``'s ``episode``-th simulator episode (:func:`train_range`):
    what exploration and the RL loop reset with."""
    return TRAIN_SEED_BASE + TRAIN_STRIDE * run_seed + episode


def eval_range(first: int, count: int) -> range:
    """Reset seeds ``first`` .. ``first + count − 1`` (a validation or test range)."""
    return range(first, first + count)


def overlap(a: range, b: range) -> bool:
    """Whether two seed ranges (step 1) share a seed."""
    return len(a) > 0 and len(b) > 0 and a.start < b.stop and b.start < a.stop


def split_of(eval_seed: int, episodes: int) -> str:
    """The split an evaluation over ``eval_seed`` .. + ``episodes`` lies in: ``test``, ``validation``
    or ``other`` (a custom range, neither)."""
    r = eval_range(eval_seed, episodes)
    if r.start >= TEST_SEED and r.stop <= TEST_SEED + TEST_EPISODES:
        return "test"
    if r.start >= VALIDATION_SEED and r.stop <= VALIDATION_SEED + VALIDATION_EPISODES:
        return "validation"
    return "other"


def split_meta(eval_seed: int, eval_episodes: int) -> dict[str, Any]:
    """The split block of a results file: the split its figures were measured on (``split``: the
    evaluation range ``eval_seeds`` is test, validation or other), and the test and validation ranges."""
    split = split_of(eval_seed, eval_episodes)
    test = (eval_seed, eval_episodes) if split == "test" else (TEST_SEED, TEST_EPISODES)
    return {
        "split": split,
        "eval_seeds": {"first": eval_seed, "count": eval_episodes},
        "test_seeds": {"first": test[0], "count": test[1]},
        "validation_seeds": {"first": VALIDATION_SEED, "count": VALIDATION_EPISODES},
        "train_seeds": {"base": TRAIN_SEED_BASE, "stride": TRAIN_STRIDE},
    }
