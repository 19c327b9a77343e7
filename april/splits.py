"""Reset-seed ranges: which episodes train, which tune and monitor, which the committed tables test on.

- **train**: exploration and RL simulator episodes draw reset seeds from ``TRAIN_SEED_BASE`` up
  (``1000 · seed`` apart per run seed), far from both ranges below.
- **validation**: ``VALIDATION_SEED`` .. + ``VALIDATION_EPISODES``: everything that tunes, benches,
  ablates or monitors (``april bench speed`` evaluates there).
- **test**: ``budget.eval_seed`` (default ``TEST_SEED``) .. + ``budget.eval_episodes``: the final
  evaluation of a run and the committed tables of ``april reproduce``.
"""

from __future__ import annotations

TRAIN_SEED_BASE = 1_000_000
TEST_SEED = 10_000
TEST_EPISODES = 100
VALIDATION_SEED = 50_000
VALIDATION_EPISODES = 100
