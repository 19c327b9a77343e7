"""Running a table: each seed's rows (the shared s̄ base run first), seeds in parallel processes
(``jobs``), finished seeds kept in a state folder so a stopped table resumes where it stopped."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from april.config import RunConfig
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
from april.reproduce.report import EPISODES, summarise, write_table
from april.reproduce.rows import SEEDS, Row, check_overrides, check_tag, row_config, table_name, table_rows
from april.results import RESULTS_DIR

log = logging.getLogger(__name__)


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
    # Lazy on purpose (here and in run_seed): the simulator, torch and gpytorch load only when a row runs,
    # so `april reproduce --check`, the report and the server's reproduce store import this package light.
    from april.envs import make
    from april.envs.dataset import Dataset
    from april.evaluate import evaluate, observe_gt
    from april.pipeline import EXPLORE_DATA, load_policy, resolve_device
    from april.variants import PerceivedObserver, fit_perception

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
        model, _ = fit_perception(rcfg, ds, sink or NullSink(), own, resolve_device(cfg.device))
        observe = PerceivedObserver(model, with_gt=False)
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


def run_seed(
    table: int,
    seed: int,
    quick: bool,
    work: Path,
    *,
    extra: dict[str, Any] | None = None,
    bar: Any = None,
    keep_dir: Path | None = None,
    store: RowStore | None = None,
    tag: str = "",
    on_row: Callable[[RowReport], None] | None = None,
    threads: int | None = None,
) -> dict[Row, dict[str, Any]]:
    """Every row of one table for one seed, in ``work``: the final metrics of each row (with the test
    episodes' lengths under :data:`EPISODES`). ``threads`` replaces the rows' torch threads (parallel
    seeds share the cores)."""
    from april.pipeline import EXPLORE_DATA, run

    rows = table_rows(table)
    out: dict[Row, dict[str, Any]] = {}
    base_row = next(r for r in rows if r.shares_base and r.input == "perceived")
    # The base run first (its exploration data is reused), then the partially semantic rows, then
    # the budget-matched ones (trained runs of their own).
    latent = sorted((r for r in rows if not r.semantic), key=lambda r: (r.input != "perceived", -(r.m or 0)))
    order = [base_row, *latent, *(r for r in rows if r.semantic and not r.shares_base)]
    explore_s, explore_file = 0.0, None
    for row in order:
        cfg = _threads(row_config(row, seed, quick, extra), threads)
        with _stored(store, row, cfg, quick, tag=tag) as rec:
            run_dir = (
                rec.run_dir
                if rec is not None
                else work / f"t{table}-seed{seed}-{row.input}-n{row.n}-m{row.m}-w{row.omega}{row.budget}"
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
                final[FINAL_WALL_S] += explore_s  # the exploration it reused (april.pipeline.run)
            if rec is not None:
                rec.finish(final)
        if on_row is not None:
            on_row(RowReport(row, seed, dict(final), dict(timer.seconds), run_dir, None))
        out[row] = {**final, EPISODES: timer.lengths()}
        if bar is not None:
            bar.update(1)
        if row is not base_row:
            continue
        explore_s, explore_file = timer.seconds.get(PHASE_EXPLORE, 0.0), run_dir / EXPLORE_DATA
        shared = (
            final[FINAL_WALL_S]
            - timer.seconds.get(PHASE_FIT_PERCEPTION, 0.0)
            - timer.seconds.get(PHASE_EVALUATE, 0.0)
        )
        for other in rows:
            if other.shares_base and other is not base_row:
                own_cfg = _threads(row_config(other, seed, quick, extra), threads)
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
                out[other] = {**res, EPISODES: lengths}
                if bar is not None:
                    bar.update(1)
    return out


def _threads(cfg: RunConfig, threads: int | None) -> RunConfig:
    return cfg if threads is None else cfg.model_copy(update={"threads": threads})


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
    jobs: int = 1,
    state_dir: Path | None = None,
    store_factory: Callable[[], RowStore] | None = None,
) -> list[dict[str, Any]]:
    """Every row of one table for ``seeds`` seeds (0..seeds-1, or ``seed_ids``); returns the result
    rows (see COLUMNS). ``on_row`` hears of every finished (row, seed) with its phase seconds.

    ``on_update`` gets the rows so far after every finished seed (rows not run yet have ``seeds`` 0),
    so a run that is stopped early still leaves its figures behind. With a ``store`` every (row, seed)
    is also recorded as a run (its folder replaces the temp one, its sink gets the reports); ``tag``
    names a variant (its group and its reconstructions' file names).

    ``jobs`` > 1 runs that many seeds at once, each in a process of its own (spawned; torch threads
    split between them), recording through ``store_factory()`` (a picklable callable) instead of
    ``store``. ``state_dir`` keeps each finished seed's figures (:func:`seed_state_path`); a later call
    with the same folder and the same row configs takes them instead of running the seed again.
    """
    rows = table_rows(table)
    wanted = sorted(set(seed_ids if seed_ids is not None else range(seeds)))
    done: dict[int, dict[Row, dict[str, Any]]] = {}
    for s in wanted:
        kept = _load_seed(state_dir, table, s, quick, extra, tag) if state_dir is not None else None
        if kept is not None:
            done[s] = kept
            log.info("table %d seed %d: kept from %s", table, s, state_dir)
            if bar is not None:
                bar.update(len(rows))

    def summaries() -> list[dict[str, Any]]:
        return [summarise(r, [done[s][r] for s in sorted(done)]) for r in rows]

    def finished(seed: int, finals: dict[Row, dict[str, Any]]) -> None:
        done[seed] = finals
        if state_dir is not None:
            _save_seed(state_dir, table, seed, quick, extra, tag, finals)
        if on_update is not None:
            on_update(summaries())

    if done and on_update is not None:
        on_update(summaries())
    todo = [s for s in wanted if s not in done]
    if jobs <= 1 or len(todo) <= 1:
        with _workdir(work_dir) as work:
            for s in todo:
                finals = run_seed(
                    table, s, quick, work, extra=extra, bar=bar, keep_dir=keep_dir, store=store, tag=tag,
                    on_row=on_row,
                )  # fmt: skip
                finished(s, finals)
    else:
        _run_parallel(
            table, todo, quick, finished, jobs=jobs, extra=extra, work_dir=work_dir, bar=bar,
            keep_dir=keep_dir, store_factory=store_factory, tag=tag, on_row=on_row,
        )  # fmt: skip
    return summaries()


def seed_state_path(state_dir: Path, table: int, seed: int, quick: bool, tag: str = "") -> Path:
    """Where one finished seed of a table is kept: ``<state_dir>/<table name>-seed<N>.json``."""
    return Path(state_dir) / f"{table_name(table, quick, tag)}-seed{seed}.json"


def _fingerprint(table: int, seed: int, quick: bool, extra: dict[str, Any] | None) -> str:
    """What must match for a kept seed to be taken: every row's config (not its threads or device)."""
    cfgs = [
        row_config(r, seed, quick, extra).model_dump(mode="json", exclude={"threads", "device", "resources"})
        for r in table_rows(table)
    ]
    return hashlib.sha256(json.dumps(cfgs, sort_keys=True).encode()).hexdigest()


def _save_seed(
    state_dir: Path,
    table: int,
    seed: int,
    quick: bool,
    extra: dict[str, Any] | None,
    tag: str,
    finals: dict[Row, dict[str, Any]],
) -> None:
    path = seed_state_path(state_dir, table, seed, quick, tag)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = table_rows(table)
    data = {
        "table": table,
        "seed": seed,
        "fingerprint": _fingerprint(table, seed, quick, extra),
        "finals": [finals[r] for r in rows],
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data))
    tmp.replace(path)


def _load_seed(
    state_dir: Path, table: int, seed: int, quick: bool, extra: dict[str, Any] | None, tag: str
) -> dict[Row, dict[str, Any]] | None:
    path = seed_state_path(state_dir, table, seed, quick, tag)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        rows = table_rows(table)
        if data.get("fingerprint") != _fingerprint(table, seed, quick, extra) or len(data["finals"]) != len(
            rows
        ):
            log.warning("%s: made with other row configs; running the seed again", path)
            return None
        return dict(zip(rows, data["finals"], strict=True))
    except (OSError, ValueError, KeyError, TypeError) as e:
        log.warning("%s: unreadable (%s); running the seed again", path, e)
        return None


class _QueueBar:
    """A child process's stand-in for the parent's tqdm bar: what it is told goes to the parent."""

    def __init__(self, queue: Any) -> None:
        self.queue = queue

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.queue.put(("postfix", s))

    def update(self, n: int = 1) -> None:
        self.queue.put(("update", n))


def _seed_job(
    table: int,
    seed: int,
    quick: bool,
    extra: dict[str, Any] | None,
    work_dir: str | None,
    keep_dir: str | None,
    store_factory: Callable[[], RowStore] | None,
    tag: str,
    threads: int,
    queue: Any,
) -> dict[int, dict[str, Any]]:
    """One seed in a spawned process: its rows' finals by row index (Row objects cross as indices)."""
    store = store_factory() if store_factory is not None else None
    try:
        with _workdir(Path(work_dir) / f"seed{seed}" if work_dir else None) as work:
            finals = run_seed(
                table, seed, quick, work, extra=extra, bar=_QueueBar(queue),
                keep_dir=Path(keep_dir) if keep_dir else None, store=store, tag=tag,
                on_row=lambda rep: queue.put(("row", rep)), threads=threads,
            )  # fmt: skip
    finally:
        close = getattr(store, "close", None)
        if close is not None:
            close()
    rows = table_rows(table)
    return {rows.index(r): f for r, f in finals.items()}


def _run_parallel(
    table: int,
    seeds: list[int],
    quick: bool,
    finished: Callable[[int, dict[Row, dict[str, Any]]], None],
    *,
    jobs: int,
    extra: dict[str, Any] | None,
    work_dir: Path | None,
    bar: Any,
    keep_dir: Path | None,
    store_factory: Callable[[], RowStore] | None,
    tag: str,
    on_row: Callable[[RowReport], None] | None,
) -> None:
    """``seeds`` in ``jobs`` spawned processes; the parent relays their progress and keeps the results."""
    import multiprocessing as mp
    import os
    import threading
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # EGL contexts and torch threads do not survive a fork
    cores = os.cpu_count() or 1
    if jobs > cores:  # each process holds ~1.5 GB and a core's worth of work: more only thrash
        log.warning("--jobs %d: this machine has %d cores; running %d seeds at a time", jobs, cores, cores)
    jobs = min(jobs, len(seeds), cores)
    threads = max(1, cores // jobs)
    rows = table_rows(table)
    with ctx.Manager() as manager:
        queue = manager.Queue()

        def relay() -> None:
            while True:
                kind, value = queue.get()
                if kind == "stop":
                    return
                if kind == "update" and bar is not None:
                    bar.update(value)
                elif kind == "postfix" and bar is not None:
                    bar.set_postfix_str(value)
                elif kind == "row" and on_row is not None:
                    on_row(value)

        relayer = threading.Thread(target=relay, name="reproduce-relay", daemon=True)
        relayer.start()
        try:
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                futures = {
                    pool.submit(
                        _seed_job, table, s, quick, extra, str(work_dir) if work_dir else None,
                        str(keep_dir) if keep_dir else None, store_factory, tag, threads, queue,
                    ): s
                    for s in seeds
                }  # fmt: skip
                for fut in as_completed(futures):
                    by_index = fut.result()  # a seed that failed raises here, as in one process
                    finished(futures[fut], {rows[i]: f for i, f in by_index.items()})
        finally:
            queue.put(("stop", None))
            relayer.join(timeout=10)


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
    jobs: int = 1,
    state_dir: Path | None = None,
    store_factory: Callable[[], RowStore] | None = None,
) -> dict[int, list[dict[str, Any]]]:
    """Run the rows of ``tables`` for ``seeds`` seeds and write the results files (module doc);
    with a ``store`` every (row, seed) is also recorded there (``april reproduce`` without
    ``--no-db``: the dashboard's database, see :mod:`server.reproduce_store`). ``extra``: overrides
    on every row (checked first, :func:`check_overrides`); ``tag`` names the variant they make.
    ``jobs``, ``state_dir``, ``store_factory``: :func:`run_table` (``--jobs``, ``--state``)."""
    from tqdm.auto import tqdm

    for t in tables:
        if t not in (2, 3):
            raise ValueError(f"--table: must be 2 or 3, got {t}")
    if seeds < 1:
        raise ValueError(f"--seeds: must be ≥ 1, got {seeds}")
    if jobs < 1:
        raise ValueError(f"--jobs: must be ≥ 1, got {jobs}")
    if tag:
        check_tag(tag)
    check_overrides(extra or {}, tables, quick)
    total = sum(len(table_rows(t)) for t in tables) * seeds
    out: dict[int, list[dict[str, Any]]] = {}
    with tqdm(total=total, desc="reproduce", unit="row-seed", dynamic_ncols=True) as bar:
        for t in tables:
            t0 = time.perf_counter()
            kept = [
                s
                for s in range(seeds)
                if state_dir is not None and _load_seed(state_dir, t, s, quick, extra, tag) is not None
            ]

            def partial(
                rows: list[dict[str, Any]], t: int = t, t0: float = t0, kept: list[int] = kept
            ) -> None:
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
                    kept_seeds=kept,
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
                jobs=jobs,
                state_dir=state_dir,
                store_factory=store_factory,
            )
            partial(rows)
            out[t] = rows
    return out
