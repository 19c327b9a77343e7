"""`april reproduce`: the paper's Tables 2 and 3 (average episode length), our figures beside theirs.

The rows, their budgets and the shared s̄ base run: :mod:`april.reproduce.rows`.

Figures are each seed's average over the fixed **test** resets (:mod:`april.splits`: nothing is
tuned there), summarised over seeds by :mod:`april.stats`: the mean, the sample std (ddof = 1, blank
with one seed) and a 95% bootstrap interval ``[ci_low, ci_high]`` over seeds × test episodes; each
ordering the paper's table states is a claim, judged on the paired difference by a t-interval over
seeds, no verdict under 5 seeds (:data:`CLAIMS`, :func:`april.stats.compare_claim`).
Writes ``results/table{2,3}.csv``, ``.json`` and ``.md``, with the command line and the machine
(``--quick`` writes ``table{2,3}_quick.*`` instead, so a smoke run never overwrites a result).
Given a ``store`` (``april reproduce`` unless ``--no-db``), every (row, seed) is also a run in the
dashboard's database, group ``reproduce-table{2,3}`` (``-quick``): :mod:`server.reproduce_store`.

**Variants** (``april reproduce --set KEY=VALUE --tag NAME``): the same rows with config overrides on
every row (a second camera, another budget), checked against every row before anything runs
(:func:`check_overrides`); the fields that make the rows (:data:`ROW_FIELDS`) are refused. They
write ``table{2,3}_<tag>.*`` (group ``reproduce-table{2,3}-<tag>``), so the paper's protocol in
``table{2,3}.*`` is never overwritten, and the overrides head the table.

**Long tables** (``--jobs N``, ``--state DIR``): seeds run N at a time, each in a spawned process
of its own with the torch threads split between them (rendering is single-threaded, so two seeds
on two cores keep both busy); every finished seed's figures are kept in ``DIR`` under a fingerprint
of its rows' configs, and a later ``april reproduce`` with the same ``--state`` takes them instead of
running the seed again (a table of 5 seeds × 20 min survives a stop).

**The atlas** (``--atlas``, :mod:`april.reproduce.atlas`): the ω × (n − m) points as tables of
their own (4, 5; 6 the smoke atlas), run by the same machinery → ``results/atlas.*``.

Modules: :mod:`~april.reproduce.rows` (the rows and their configs), :mod:`~april.reproduce.running`
(a seed's rows, parallel seeds, kept seeds), :mod:`~april.reproduce.report` (summaries, claims,
targets, the results files).
"""

from april.reproduce.report import COLUMNS, EPISODES, claims, summarise, targets, write_table
from april.reproduce.rows import (
    CLAIMS,
    LATENT,
    MATCHED,
    QUICK,
    QUICK_LATENT,
    ROW_FIELDS,
    ROWS,
    SEEDS,
    Row,
    RowId,
    check_overrides,
    check_tag,
    row_config,
    table_name,
    table_rows,
)
from april.reproduce.running import RowReport, RowStore, StoredRow, main, run_seed, run_table, seed_state_path

__all__ = [
    "CLAIMS",
    "COLUMNS",
    "EPISODES",
    "LATENT",
    "MATCHED",
    "QUICK",
    "QUICK_LATENT",
    "ROWS",
    "ROW_FIELDS",
    "SEEDS",
    "Row",
    "RowId",
    "RowReport",
    "RowStore",
    "StoredRow",
    "check_overrides",
    "check_tag",
    "claims",
    "main",
    "row_config",
    "run_seed",
    "run_table",
    "seed_state_path",
    "summarise",
    "table_name",
    "table_rows",
    "targets",
    "write_table",
]
