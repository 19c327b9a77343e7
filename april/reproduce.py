"""`april reproduce`: the paper's Tables 2 and 3 (average episode length), our figures beside theirs.

Rows are the table in ``shared/DESIGN.md``. Per env and seed:

- **The s̄ policy is trained once and shared** by the ``gt`` row and every ``perceived`` row with
  m = n, ω > 0: in the paper's procedure (§3.3, first case) that policy never sees an image, so
  its training does not depend on ω. One :func:`april.pipeline.run` with ``input=perceived``
  trains it (GP + HER on s̄) and the first such row's auto-encoder; the ``gt`` row re-evaluates
  the same policy on s̄, and each further ω fits its own auto-encoder on the same exploration
  frames and evaluates render → encode → act. A row's ``wall_s`` is the shared training (the
  base run less its own perception fit and test) plus that row's own fit and test.
- **Latent-input rows** (m < n, ω = 0, gt+perceived) each train their own policy on φ_enc of
  simulator frames (:func:`april.variants.run_latent`), with the budget in :data:`LATENT`.

- **The budget-matched row** (Table 3, ``budget`` = ``latent``): (6,6) trained as the s̄ row but
  with the latent rows' simulator budget (:data:`LATENT`: its RL loop adds ``sim_per_iter``
  simulator episodes per iteration), so the paper's (8,6) < (6,6) claim is judged at equal
  simulator episodes and renders; the table shows both (6,6) rows with their ``sim_episodes`` and
  ``renders``.

Figures are each seed's average over the fixed **test** resets (:mod:`april.splits`: nothing is
tuned there), summarised over seeds by :mod:`april.stats`: the mean, the sample std (ddof = 1, blank
with one seed) and a 95% bootstrap interval ``[ci_low, ci_high]`` over seeds × test episodes; each
ordering the paper's table states is a claim, judged on the paired difference (:data:`CLAIMS`).
Writes ``results/table{2,3}.csv``, ``.json`` and ``.md``, with the command line and the machine
(``--quick`` writes ``table{2,3}_quick.*`` instead, so a smoke run never overwrites a result).
Given a ``store`` (``april reproduce`` unless ``--no-db``), every (row, seed) is also a run in the
dashboard's database, group ``reproduce-table{2,3}`` (``-quick``): :mod:`server.reproduce_store`.

**Variants** (``april reproduce --set KEY=VALUE --tag NAME``): the same rows with config overrides on
every row (a second camera, another budget), checked against every row before anything runs
(:func:`check_overrides`); the fields that make the rows (:data:`ROW_FIELDS`) are refused. They
write ``table{2,3}_<tag>.*`` (group ``reproduce-table{2,3}-<tag>``), so the paper's protocol in
``table{2,3}.*`` is never overwritten, and the overrides head the table.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from april import stats
from april.config import ConfigError, ExploreConfig, RunConfig
from april.metrics import (
    FINAL_LEN,
    FINAL_ORACLE_LEN,
    FINAL_SIM_EPISODES,
    FINAL_SUCCESS,
    FINAL_WALL_S,
    PHASE_EVALUATE,
    PHASE_EXPLORE,
    PHASE_FIT_PERCEPTION,
    NullSink,
    Sink,
    TeeSink,
)
from april.results import RESULTS_DIR, markdown_table, write_results
from april.splits import split_meta

log = logging.getLogger(__name__)

COLUMNS = [
    "env",
    "input",
    "n",
    "m",
    "omega",
    "budget",
    "seeds",
    "mean_len",
    "std_len",
    "ci_low",
    "ci_high",
    "success",
    "sim_episodes",
    "renders",
    "wall_s",
    "paper",
    "ratio",
    "oracle_len",
    "per_seed",
]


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


def table_rows(table: int) -> list[Row]:
    """The rows ``april reproduce --table N`` runs: the paper's, then ours (:data:`MATCHED`)."""
    return [r for r in (*ROWS, *MATCHED) if r.table == table]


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
SEEDS = 5  # `april reproduce --seeds` default: the committed tables' seeds 0-4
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
    for row in (*ROWS, *MATCHED):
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
    """The results files' stem: ``table3``, ``table3_quick``, ``table3_twoview``, ``table3_twoview_quick``."""
    return f"table{table}{'_' + tag if tag else ''}{'_quick' if quick else ''}"


def row_config(row: Row, seed: int, quick: bool, extra: dict[str, Any] | None = None) -> RunConfig:
    """The RunConfig of one row and seed (for a semantic row: the shared base run)."""
    from april.config import load_config

    ov: dict[str, Any] = {
        "env.name": row.env,
        "seed": seed,
        "name": f"t{row.table}-{row.input}",
        "threads": 2,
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


class _PhaseTimer(NullSink):
    """Seconds spent per phase (from the progress calls), a tqdm postfix, and the length of every
    final-evaluation episode reported (``eval_lengths``, by episode index: what april.stats resamples)."""

    def __init__(self, bar: Any, label: str) -> None:
        self.bar, self.label = bar, label
        self.seconds: dict[str, float] = {}
        self.eval_lengths: dict[int, float] = {}
        self._phase, self._since, self._shown = "", time.perf_counter(), ""

    def episode(self, record: Any) -> None:
        if record.phase == "eval":
            self.eval_lengths[int(record.index)] = float(record.length)

    def lengths(self) -> list[float]:
        return [self.eval_lengths[i] for i in sorted(self.eval_lengths)]

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        now = time.perf_counter()
        if self._phase:
            self.seconds[self._phase] = self.seconds.get(self._phase, 0.0) + now - self._since
        self._phase, self._since = phase, now
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.label} · {phase}", refresh=phase != self._shown)
            self._shown = phase


@dataclass(frozen=True)
class RowReport:
    """One finished (row, seed), for :func:`run_table`'s ``on_row``: its final metrics, the seconds
    it spent per phase (a derived row: its own fit and test only; ``base`` names the shared run it
    re-used), and its run folder."""

    row: Row
    seed: int
    final: dict[str, float]
    phases: dict[str, float]
    run_dir: Path
    base: Row | None


class StoredRow(Protocol):
    """One (row, seed) recorded as a run (``server.reproduce_store.StoredRun``): a context manager
    that records the run as failed when its block raises."""

    run_id: int
    run_dir: Path  # the row's persistent folder, used instead of one in the temp work dir
    sink: Sink  # tee'd with the row's _PhaseTimer

    def finish(self, final: dict[str, float]) -> None: ...

    def __enter__(self) -> StoredRow: ...

    def __exit__(self, *exc: Any) -> Any: ...


class RowStore(Protocol):
    """Where each (row, seed) is also recorded (``server.reproduce_store.ReproduceStore``: the
    dashboard's database; the core never imports it). ``base``: the base run a derived row uses."""

    def start(
        self, row: Row, cfg: RunConfig, *, quick: bool, base: Any = None, tag: str = ""
    ) -> StoredRow: ...


def _stored(
    store: RowStore | None,
    row: Row,
    cfg: RunConfig,
    quick: bool,
    base: StoredRow | None = None,
    tag: str = "",
) -> AbstractContextManager[StoredRow | None]:
    return nullcontext() if store is None else store.start(row, cfg, quick=quick, base=base, tag=tag)


def _evaluate_semantic(
    row: Row,
    cfg: RunConfig,
    base_dir: Path,
    timer: _PhaseTimer,
    sink: Sink | None = None,
    out_dir: Path | None = None,
) -> tuple[dict[str, float], float, list[float]]:
    """A gt or further-ω row from the shared base run: its own (fit +) test; returns final, own secs
    and the test episodes' lengths.

    With a ``sink`` (the row's stored run) the fit and the recorded test episodes are reported to it;
    a further ω's auto-encoder goes to ``out_dir`` (default: ``omega<ω>`` in the base folder)."""
    from april.envs import make
    from april.envs.dataset import Dataset
    from april.evaluate import evaluate, observe_gt
    from april.pipeline import EXPLORE_DATA, load_policy, resolve_device
    from april.variants import fit_perception_phase

    t = time.perf_counter()
    agent = load_policy(base_dir / "policy.pt")
    policy = agent.policy(deterministic=cfg.budget.eval_deterministic)
    if row.input == "gt":
        env, observe = make(cfg.env, render=False), observe_gt
    else:
        rcfg = cfg.model_copy(update={"perception": cfg.perception.model_copy(update={"omega": row.omega})})
        own = out_dir or base_dir / f"omega{row.omega}"
        ds = Dataset.load(base_dir / EXPLORE_DATA)
        timer.progress(PHASE_FIT_PERCEPTION, 0.0)
        _, observe = fit_perception_phase(rcfg, ds, sink or NullSink(), own, resolve_device(cfg.device))
        env = make(cfg.env, render=True)
    timer.progress(PHASE_EVALUATE, 0.0)
    try:
        res = evaluate(
            env,
            policy,
            cfg.budget.eval_episodes,
            cfg.budget.eval_seed,
            observe,
            record=sink is not None,
            record_frames=cfg.budget.record_frames,
        )
    finally:
        env.close()
    for record in res.records if sink is not None else []:
        sink.episode(record)
    final = {FINAL_LEN: res.avg_len, FINAL_SUCCESS: res.success_rate}
    return final, time.perf_counter() - t, [float(v) for v in res.lengths]


@contextmanager
def _workdir(path: Path | None) -> Iterator[Path]:
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    tmp = Path(tempfile.mkdtemp(prefix="april-reproduce-"))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_table(
    table: int,
    seeds: int,
    quick: bool,
    *,
    extra: dict[str, Any] | None = None,
    work_dir: Path | None = None,
    bar: Any = None,
    on_update: Callable[[list[dict[str, Any]]], None] | None = None,
    keep_dir: Path | None = None,
    store: RowStore | None = None,
    tag: str = "",
    seed_ids: list[int] | None = None,
    on_row: Callable[[RowReport], None] | None = None,
) -> list[dict[str, Any]]:
    """Every row of one table for ``seeds`` seeds (0..seeds-1, or ``seed_ids``); returns the result
    rows (see COLUMNS). ``on_row`` hears of every finished (row, seed) with its phase seconds.

    ``on_update`` gets the rows so far after every finished run (rows not run yet have ``seeds`` 0),
    so a run that is stopped early still leaves its figures behind. With a ``store`` every (row, seed)
    is also recorded as a run (its folder replaces the temp one, its sink gets the reports); ``tag``
    names a variant (its group and its reconstructions' file names).
    """
    from april.pipeline import EXPLORE_DATA, run

    rows = table_rows(table)
    per: dict[Row, list[dict[str, float]]] = {r: [] for r in rows}
    base_row = next(r for r in rows if r.shares_base and r.input == "perceived")
    # The base run first (its exploration data is reused), then the partially semantic rows, then
    # the budget-matched ones (trained runs of their own).
    latent = sorted((r for r in rows if not r.semantic), key=lambda r: (r.input != "perceived", -(r.m or 0)))
    order = [base_row, *latent, *(r for r in rows if r.semantic and not r.shares_base)]
    with _workdir(work_dir) as work:
        for seed in seed_ids if seed_ids is not None else range(seeds):
            explore_s, explore_file = 0.0, None
            for row in order:
                cfg = row_config(row, seed, quick, extra)
                with _stored(store, row, cfg, quick, tag=tag) as rec:
                    run_dir = (
                        rec.run_dir
                        if rec is not None
                        else work
                        / f"t{table}-seed{seed}-{row.input}-n{row.n}-m{row.m}-w{row.omega}{row.budget}"
                    )
                    run_dir.mkdir(parents=True, exist_ok=True)
                    if explore_file is not None:  # same env, seed and explore config: same random episodes
                        shutil.copy(explore_file, run_dir / EXPLORE_DATA)
                    timer = _PhaseTimer(bar, f"table {table} seed {seed} {row.label}")
                    sink = timer if rec is None else TeeSink(timer, rec.sink)
                    final = run(cfg, sink, run_dir, resume=row is not base_row)
                    timer.progress("done", 1.0)
                    if keep_dir is not None and seed == 0 and not row.budget:
                        _keep_reconstructions(run_dir, keep_dir, table, row, tag)
                    final["renders"] = _renders(run_dir)
                    if not row.semantic:
                        final[FINAL_WALL_S] += explore_s  # the exploration it reused (run_latent)
                    if rec is not None:
                        rec.finish(final)
                if on_row is not None:
                    on_row(RowReport(row, seed, dict(final), dict(timer.seconds), run_dir, None))
                per[row].append({**final, EPISODES: timer.lengths()})
                if bar is not None:
                    bar.update(1)
                if row is not base_row:
                    if on_update is not None:
                        on_update([_summarise(r, per[r]) for r in rows])
                    continue
                explore_s, explore_file = timer.seconds.get(PHASE_EXPLORE, 0.0), run_dir / EXPLORE_DATA
                shared = (
                    final[FINAL_WALL_S]
                    - timer.seconds.get(PHASE_FIT_PERCEPTION, 0.0)
                    - timer.seconds.get(PHASE_EVALUATE, 0.0)
                )
                for other in rows:
                    if other.shares_base and other is not base_row:
                        own_cfg = row_config(other, seed, quick, extra)
                        with _stored(store, other, own_cfg, quick, base=rec, tag=tag) as orec:
                            own_dir = orec.run_dir if orec is not None else run_dir / f"omega{other.omega}"
                            otimer = _PhaseTimer(bar, f"table {table} seed {seed} {other.label}")
                            res, own, lengths = _evaluate_semantic(
                                other, cfg, run_dir, otimer, orec.sink if orec is not None else None, own_dir
                            )
                            otimer.progress("done", 1.0)
                            if keep_dir is not None and seed == 0 and other.input != "gt":
                                _keep_reconstructions(own_dir, keep_dir, table, other, tag)
                            res[FINAL_WALL_S] = shared + own
                            # gt needs no images: only the episodes its s̄ policy used (no perception ones)
                            res[FINAL_SIM_EPISODES] = (
                                final[FINAL_SIM_EPISODES] if other.input != "gt" else cfg.explore.episodes
                            )
                            res[FINAL_ORACLE_LEN] = final[FINAL_ORACLE_LEN]  # same test set
                            res["renders"] = final["renders"] if other.input != "gt" else 0
                            if orec is not None:
                                orec.finish(res)
                        if on_row is not None:
                            on_row(RowReport(other, seed, dict(res), dict(otimer.seconds), own_dir, row))
                        per[other].append({**res, EPISODES: lengths})
                        if bar is not None:
                            bar.update(1)
                if on_update is not None:
                    on_update([_summarise(r, per[r]) for r in rows])
    return [_summarise(r, per[r]) for r in rows]


def _keep_reconstructions(run_dir: Path, keep_dir: Path, table: int, row: Row, tag: str = "") -> None:
    """Seed 0's reconstructions grid (input | reconstruction, the paper's Fig. 3 / Fig. 5) into results/."""
    src = run_dir / "reconstructions.png"
    if src.exists():
        keep_dir.mkdir(parents=True, exist_ok=True)
        name = (
            f"{table_name(table, False, tag)}_reconstructions_{row.input}_n{row.n}_m{row.m}_w{row.omega}.png"
        )
        shutil.copy(src, keep_dir / name.replace("+", "_"))


def _renders(run_dir: Path) -> int:
    p = run_dir / "final.json"
    return int(json.loads(p.read_text()).get("counts", {}).get("renders", 0)) if p.exists() else 0


EPISODES = "episode_lengths"  # per (row, seed): the test episodes' lengths, in reset order


def _summarise(row: Row, finals: list[dict[str, Any]]) -> dict[str, Any]:
    """One result row: the seeds' figures summarised by :mod:`april.stats` (rows not run yet: NaN)."""
    if not finals:  # not run yet
        finals = [
            {
                FINAL_LEN: math.nan,
                FINAL_SUCCESS: math.nan,
                FINAL_SIM_EPISODES: math.nan,
                FINAL_WALL_S: math.nan,
            }
        ]
        empty = True
    else:
        empty = False
    lens = np.array([f[FINAL_LEN] for f in finals])
    episodes = [list(f.get(EPISODES) or []) for f in finals]
    summary = stats.summarise(lens, episodes if all(episodes) else None)
    mean = float(np.mean(lens)) if empty else summary.mean
    return {
        "env": row.env,
        "input": row.input,
        "n": row.n,
        "m": row.m,
        "omega": row.omega,
        "budget": row.budget_name,
        "seeds": 0 if empty else len(finals),
        "mean_len": mean,
        "std_len": None if empty else summary.std,
        "ci_low": None if empty else summary.ci_low,
        "ci_high": None if empty else summary.ci_high,
        "success": float(np.mean([f[FINAL_SUCCESS] for f in finals])),
        "sim_episodes": float(np.mean([f[FINAL_SIM_EPISODES] for f in finals])),
        "renders": float(np.mean([f.get("renders", 0) for f in finals])),
        "wall_s": float(np.mean([f[FINAL_WALL_S] for f in finals])),
        "paper": row.paper,
        "ratio": mean / row.paper,
        "oracle_len": float(np.mean([f.get(FINAL_ORACLE_LEN, math.nan) for f in finals])),
        "per_seed": " ".join(f"{v:.2f}" for v in lens),
        EPISODES: [] if empty else episodes,
    }


def _row_name(rid: RowId) -> str:
    """A row in a claim's text: ``gt``, ``gt+perceived``, ``(8,6) ω=1.0``, ``(6,6) ω=1.0 [latent budget]``."""
    inp, n, m, omega, budget = rid
    name = inp if inp != "perceived" else f"({n},{m}) ω={omega}"
    return name + (f" [{budget} budget]" if budget else "")


def claims(table: int, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each ordering of the paper's table (:data:`CLAIMS`) judged on our rows (:func:`april.stats.compare_claim`):
    ``claim``, ``diff`` (A − B, steps), ``ci_low``, ``ci_high``, ``p_improve``, ``verdict``, with the
    two rows' means. A claim whose rows have not run on the same seeds yet is left out."""
    out = []
    for a_id, b_id in CLAIMS.get(table, ()):
        a, b = _find_row(rows, a_id), _find_row(rows, b_id)
        if a is None or b is None or not a["seeds"] or a["seeds"] != b["seeds"]:
            continue
        text = f"{_row_name(a_id)} < {_row_name(b_id)}"
        c = stats.compare_claim(
            text, _per_seed(a), _per_seed(b), a.get(EPISODES) or None, b.get(EPISODES) or None
        )
        out.append({**c.as_dict(), "a_mean": a["mean_len"], "b_mean": b["mean_len"],
                    "paper": [a["paper"], b["paper"]]})  # fmt: skip
    return out


def _per_seed(row: dict[str, Any]) -> list[float]:
    """The seeds' figures of a result row: from its episodes when it has them, else ``per_seed``."""
    eps = row.get(EPISODES) or []
    if eps and all(eps):
        return [float(np.mean(e)) for e in eps]
    return [float(v) for v in str(row["per_seed"]).split()]


def _find_row(rows: list[dict[str, Any]], rid: RowId) -> dict[str, Any] | None:
    inp, n, m, omega, budget = rid
    want = budget or Row(0, "", inp, n, m, omega, 0.0).budget_name
    key = (inp, n, m, omega, want)
    return next(
        (r for r in rows if (r["input"], r["n"], r["m"], r["omega"], r.get("budget", want)) == key), None
    )


def _find(
    rows: list[dict[str, Any]], inp: str, n: int | None, m: int | None, omega: float | None
) -> dict[str, Any]:
    return next(r for r in rows if (r["input"], r["n"], r["m"], r["omega"]) == (inp, n, m, omega))


def targets(
    table: int,
    rows: list[dict[str, Any]],
    total_s: float,
    seeds: int,
    judged: list[dict[str, Any]] | None = None,
) -> list[str]:
    """The issue's targets, each as a `- [x]`/`- [ ]` line with its gap; an ordering is met when
    every claim of it (``judged``, :func:`claims`) holds, not when the means are in order."""

    def line(ok: bool, text: str) -> str:
        return f"- [{'x' if ok else ' '}] {text}"

    judged = claims(table, rows) if judged is None else judged
    verdicts = {c["claim"]: c["verdict"] for c in judged}

    def ordering(names: list[str]) -> tuple[bool, str]:
        got = [verdicts.get(n, "not run") for n in names]
        return all(v == stats.HOLDS for v in got), "; ".join(
            f"{n}: {v}" for n, v in zip(names, got, strict=True)
        )

    out: list[str] = []
    if table == 2:
        w1, w05, w0 = (
            _find(rows, "perceived", 6, 6, 1.0),
            _find(rows, "perceived", 6, 6, 0.5),
            _find(rows, "perceived", 6, 0, 0.0),
        )
        for r in (w1, w05):
            out.append(
                line(
                    r["mean_len"] <= r["paper"],
                    f"perceived ω={r['omega']}: {r['mean_len']:.2f} ≤ paper "
                    f"{r['paper']:.2f} (gap {r['mean_len'] - r['paper']:+.2f})",
                )
            )
        out.append(
            line(
                w1["mean_len"] <= 6.0,
                f"perceived ω=1.0: {w1['mean_len']:.2f} ≤ our goal 6 (gap {w1['mean_len'] - 6.0:+.2f})",
            )
        )
        ok, said = ordering(["(6,6) ω=1.0 < (6,6) ω=0.5", "(6,6) ω=0.5 < (6,0) ω=0.0"])
        out.append(
            line(
                ok,
                f"ordering ω=1.0 < ω=0.5 < ω=0.0 (means {w1['mean_len']:.2f}, {w05['mean_len']:.2f}, "
                f"{w0['mean_len']:.2f}) — {said}",
            )
        )
        minutes = total_s / 60
        note = "" if seeds == 3 else f" (measured with --seeds {seeds}; the target is for --seeds 3)"
        out.append(line(seeds == 3 and minutes <= 60, f"wall time {minutes:.1f} min ≤ 60 min{note}"))
    else:
        a, b, c = (
            _find(rows, "perceived", 8, 6, 1.0),
            _find_row(rows, ("perceived", 6, 6, 1.0, "latent")) or _find(rows, "perceived", 6, 6, 1.0),
            _find(rows, "perceived", 16, 0, 0.0),
        )
        ok, said = ordering(["(8,6) ω=1.0 < (6,6) ω=1.0 [latent budget]", "(6,6) ω=1.0 < (16,0) ω=0.0"])
        out.append(
            line(
                ok,
                f"ordering (8,6) < (6,6) < (16,0), (8,6) against (6,6) at its budget (means "
                f"{a['mean_len']:.2f}, {b['mean_len']:.2f}, {c['mean_len']:.2f}) — {said}",
            )
        )
        gain = 1.0 - a["mean_len"] / b["mean_len"] if b["mean_len"] else math.nan
        out.append(
            line(
                gain >= 0.2,
                f"(8,6) at least 20% better than (6,6) at the same budget: {100 * gain:.0f}% (paper ≈ 27%)",
            )
        )
        out.append(f"- wall time {total_s / 60:.1f} min for {seeds} seed(s)")
    return out


def write_table(
    table: int,
    rows: list[dict[str, Any]],
    total_s: float,
    seeds: int,
    quick: bool,
    results_dir: Path | None = None,
    command: str | None = None,
    *,
    tag: str = "",
    extra: dict[str, Any] | None = None,
) -> tuple[Path, Path, Path]:
    """results/table{N}.csv, .json and .md (``table{N}_<tag>`` for a variant, ``_quick`` for --quick)."""
    out = Path(results_dir or RESULTS_DIR)
    out.mkdir(parents=True, exist_ok=True)
    name = table_name(table, quick, tag)  # a smoke run or a variant never overwrites a result
    csv_path = out / f"{name}.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    env = "reach" if table == 2 else "reach_obstacle"
    done = sum(r["seeds"] for r in rows)
    judged = claims(table, rows)
    first = row_config(table_rows(table)[0], 0, quick, extra).budget
    split = split_meta(first.eval_seed, first.eval_episodes)
    overrides = ", ".join(f"`{k}={json.dumps(v)}`" for k, v in (extra or {}).items())
    body = [
        *(
            [f"**Variant `{tag}`** of the paper's protocol (`april reproduce --tag {tag}`).", ""]
            if tag
            else []
        ),
        *([f"Overrides on every row: {overrides}.", ""] if overrides else []),
        *(
            [f"**INCOMPLETE**: {done} of {len(rows) * seeds} row-seeds done when this was written.", ""]
            if done < len(rows) * seeds
            else []
        ),
        f"Average episode length on `{env}` (actions to success, 50 on failure; lower is better) over "
        f"the **{split['split']}** resets {_seed_range(split['eval_seeds'])}, {seeds} seed(s): each cell is "
        "the mean over seeds `[95% interval]` (a bootstrap over seeds × test episodes, `april.stats`; "
        "none with one seed), `std` the sample std of the seeds' figures (ddof = 1, blank with one seed)"
        f"{' — QUICK smoke budget, not a result' if quick else ''}. Validation resets (tuning, "
        f"monitoring): {_seed_range(split['validation_seeds'])}.",
        "",
        markdown_table(
            [
                {
                    **r,
                    "mean_len [ci_low, ci_high]": stats.format_interval(
                        r["mean_len"], r["ci_low"], r["ci_high"]
                    ),
                    "std_len": "" if r["std_len"] is None else f"{r['std_len']:.2f}",
                }
                for r in rows
            ],
            [
                "env",
                "input",
                "n",
                "m",
                "omega",
                "budget",
                "mean_len [ci_low, ci_high]",
                "std_len",
                "success",
                "paper",
                "ratio",
                "sim_episodes",
                "renders",
                "wall_s",
                "oracle_len",
                "per_seed",
            ],
        ),
        "## Claims",
        "",
        "Each ordering of the paper's table, judged on the paired difference A − B (seed by seed, "
        "episode by episode), its 95% interval and P(A beats B) over pairs of seeds: **holds** (the "
        "interval lies below 0), **reversed** (above 0), **not resolved** (it spans 0, or one seed).",
        "",
        markdown_table(
            [
                {
                    "claim": c["claim"],
                    "paper": f"{c['paper'][0]:.2f} < {c['paper'][1]:.2f}",
                    "ours (means)": f"{c['a_mean']:.2f}, {c['b_mean']:.2f}",
                    "diff [ci_low, ci_high]": stats.format_interval(c["diff"], c["ci_low"], c["ci_high"]),
                    "p_improve": f"{c['p_improve']:.2f}",
                    "verdict": c["verdict"],
                }
                for c in judged
            ]
        ),
        "## Targets",
        "",
        *targets(table, rows, total_s, seeds, judged),
        "",
        "## How the rows were made",
        "",
        (__doc__ or "")
        .split("Rows are the table in ``shared/DESIGN.md``. ")[-1]
        .split("Figures are")[0]
        .strip(),
        "",
        f"Total wall time: {total_s:.0f} s. `sim_episodes` counts training episodes in the simulator "
        "(exploration included, evaluation not); `renders` counts every rendered frame (goal re-renders "
        "for perception data included). 1-minute load average when the table was written: "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (the machine is shared; wall times "
        "grow with it).",
    ]
    jpath, mpath = write_results(
        name,
        {
            "rows": rows,
            "claims": judged,
            "total_s": total_s,
            "seeds": seeds,
            "quick": quick,
            "tag": tag,
            "overrides": extra or {},
        },
        "\n".join(body),
        title=f"Table {table}: {env}",
        command=command,
        results_dir=out,
        meta_extra=split,
    )
    return csv_path, jpath, mpath


def _seed_range(r: dict[str, int]) -> str:
    return f"{r['first']}-{r['first'] + r['count'] - 1}"


def main(
    tables: list[int],
    seeds: int = SEEDS,
    quick: bool = False,
    *,
    extra: dict[str, Any] | None = None,
    results_dir: Path | None = None,
    work_dir: Path | None = None,
    command: str | None = None,
    store: RowStore | None = None,
    tag: str = "",
) -> dict[int, list[dict[str, Any]]]:
    """Run the rows of ``tables`` for ``seeds`` seeds and write the results files (module doc);
    with a ``store`` every (row, seed) is also recorded there (``april reproduce`` without
    ``--no-db``: the dashboard's database, see :mod:`server.reproduce_store`). ``extra``: overrides
    on every row (checked first, :func:`check_overrides`); ``tag`` names the variant they make."""
    from tqdm.auto import tqdm

    for t in tables:
        if t not in (2, 3):
            raise ValueError(f"--table: must be 2 or 3, got {t}")
    if seeds < 1:
        raise ValueError(f"--seeds: must be ≥ 1, got {seeds}")
    if tag:
        check_tag(tag)
    check_overrides(extra or {}, tables, quick)
    total = sum(len(table_rows(t)) for t in tables) * seeds
    out: dict[int, list[dict[str, Any]]] = {}
    with tqdm(total=total, desc="reproduce", unit="row-seed", dynamic_ncols=True) as bar:
        for t in tables:
            t0 = time.perf_counter()

            def partial(rows: list[dict[str, Any]], t: int = t, t0: float = t0) -> None:
                write_table(
                    t,
                    rows,
                    time.perf_counter() - t0,
                    seeds,
                    quick,
                    results_dir,
                    command,
                    tag=tag,
                    extra=extra,
                )

            rows = run_table(
                t,
                seeds,
                quick,
                extra=extra,
                work_dir=work_dir / f"table{t}" if work_dir else None,
                bar=bar,
                on_update=partial,
                keep_dir=None if quick else Path(results_dir or RESULTS_DIR),
                store=store,
                tag=tag,
            )
            write_table(
                t, rows, time.perf_counter() - t0, seeds, quick, results_dir, command, tag=tag, extra=extra
            )
            out[t] = rows
    return out
