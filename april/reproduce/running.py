"""Running a table: each seed's rows (the shared s̄ base run first), seeds in parallel processes
(``jobs``), finished seeds kept in a state folder so a stopped table resumes where it stopped."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from april.config import RunConfig, key_dump
from april.files import write_text_whole
from april.metrics import (
    FINAL_LEN,
    FINAL_LEN_STD,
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
        # told (new phase, seconds so far) when the phase changes: how run_seed's lanes learn that
        # the base run's exploration data is on disk
        self.on_phase: Callable[[str, dict[str, float]], None] | None = None

    def episode(self, record: Any) -> None:
        if record.phase == "eval":
            self.eval_lengths[int(record.index)] = float(record.length)

    def lengths(self) -> list[float]:
        return [self.eval_lengths[i] for i in sorted(self.eval_lengths)]

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        now = time.perf_counter()
        if self._phase:
            self.seconds[self._phase] = self.seconds.get(self._phase, 0.0) + now - self._since
        changed = phase != self._phase
        self._phase, self._since = phase, now
        if changed and self.on_phase is not None:
            self.on_phase(phase, self.seconds)
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.label} · {phase}", refresh=phase != self._shown)
            self._shown = phase


@dataclass(frozen=True)
class RowReport:
    """One finished (row, seed), for :func:`run_table`'s ``on_row``: its final metrics, the seconds
    it spent per phase (a derived row: its own fit and test only; ``base`` names the shared run it
    re-used), its run folder and the process that ran it."""

    row: Row
    seed: int
    final: dict[str, float]
    phases: dict[str, float]
    run_dir: Path
    base: Row | None
    pid: int = dataclasses.field(default_factory=os.getpid)  # the process that ran it (lanes)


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
    final = {FINAL_LEN: res.avg_len, FINAL_LEN_STD: res.std_len, FINAL_SUCCESS: res.success_rate}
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
    lanes: int = 1,
    store_factory: Callable[[], RowStore] | None = None,
) -> dict[Row, dict[str, Any]]:
    """Every row of one table for one seed, in ``work``: the final metrics of each row (with the test
    episodes' lengths under :data:`EPISODES`). ``threads`` replaces the rows' torch threads (parallel
    seeds share the cores).

    ``lanes`` > 1 runs the rows that train a policy of their own (the latent and budget-matched ones)
    beside the shared base run, ``lanes`` at a time: once the base run's exploration is on disk, they
    go to ``lanes − 1`` spawned processes, and the base run's process takes them too when its own rows
    are done (one torch thread each; the auto-encoder on 2 threads is only ≈ 1.1× faster than on one,
    so two rows on two cores finish sooner than one row on both). Every row runs exactly as it would
    alone, so its figures are the same; a store then needs ``store_factory`` (each process opens its
    own), else the rows run one after another."""
    rows = table_rows(table)
    out: dict[Row, dict[str, Any]] = {}
    first = next((r for r in rows if r.shares_base and r.input == "perceived"), None)
    # The base run first (its exploration data is reused), then the partially semantic rows, then
    # the budget-matched ones (trained runs of their own).
    latent = sorted((r for r in rows if not r.semantic), key=lambda r: (r.input != "perceived", -(r.m or 0)))
    own = [*latent, *(r for r in rows if r.semantic and not r.shares_base)]
    if first is None:  # no shared s̄ run (an atlas table of own rows): the first own row explores for all
        first, own = own[0], own[1:]
    base_row = first
    lanes = lanes if own and (store is None or store_factory is not None) else 1
    if lanes > 1:
        threads = 1
    ctx = _OwnRows(table, seed, quick, work, extra, keep_dir, tag, threads)

    def report(rep: RowReport, lengths: list[float]) -> None:
        if on_row is not None:
            on_row(rep)
        out[rep.row] = {**rep.final, EPISODES: lengths}
        if bar is not None:
            bar.update(1)

    if lanes <= 1:
        base = ctx.run(base_row, store, bar, base=True)
        report(*base)
        _derived_rows(ctx, rows, base_row, base[0], store, bar, report)
        for row in own:
            report(*ctx.run(row, store, bar))
        return out
    _with_lanes(ctx, rows, base_row, own, lanes, store, store_factory, bar, report)
    return out


def _copy_fit(base_dir: Path, run_dir: Path) -> None:
    """The base run's auto-encoder and the key saying how it was fitted, when both are there:
    :func:`april.pipeline.run` takes it only if this row would fit it exactly so
    (:func:`april.variants.fit_key`: config, seed, threads, device, data), else fits its own."""
    from april.perception import ARTIFACT_MODEL, ARTIFACT_RECONSTRUCTIONS
    from april.variants import FIT_KEY

    if (base_dir / ARTIFACT_MODEL).is_file() and (base_dir / FIT_KEY).is_file():
        for name in (ARTIFACT_MODEL, FIT_KEY, ARTIFACT_RECONSTRUCTIONS):
            if (base_dir / name).is_file():
                shutil.copy(base_dir / name, run_dir / name)


@dataclass
class _OwnRows:
    """What every row of one seed needs to run (in this process or a spawned one)."""

    table: int
    seed: int
    quick: bool
    work: Path
    extra: dict[str, Any] | None
    keep_dir: Path | None
    tag: str
    threads: int | None
    explore_file: Path | None = None  # the base run's exploration data, once on disk
    explore_s: float = 0.0
    base_rec: Any = None  # the base run's stored run (derived rows name it)

    def run(
        self,
        row: Row,
        store: RowStore | None,
        bar: Any,
        *,
        base: bool = False,
        on_explored: Callable[[Path, float], None] | None = None,
    ) -> tuple[RowReport, list[float]]:
        """One row's own run, its report and test lengths: the ``base`` run explores (and
        ``on_explored(file, seconds)`` hears when that data is on disk); the others reuse it."""
        explore_file, explore_s = (None, 0.0) if base else (self.explore_file, self.explore_s)
        from april.pipeline import EXPLORE_DATA, run

        table, seed = self.table, self.seed
        cfg = _threads(row_config(row, seed, self.quick, self.extra), self.threads)
        with _stored(store, row, cfg, self.quick, tag=self.tag) as rec:
            run_dir = (
                rec.run_dir
                if rec is not None
                else self.work / f"t{table}-seed{seed}-{row.input}-n{row.n}-m{row.m}-w{row.omega}{row.budget}"
            )
            run_dir.mkdir(parents=True, exist_ok=True)
            if explore_file is not None:  # same env, seed and explore config: same random episodes
                shutil.copy(explore_file, run_dir / EXPLORE_DATA)
                if row.semantic:  # the budget-matched row: the base run's fit, if done, is its own too
                    _copy_fit(explore_file.parent, run_dir)
            timer = _PhaseTimer(bar, f"table {table} seed {seed} {row.label}")
            if explore_file is None and on_explored is not None:
                timer.on_phase = lambda phase, secs: self._explored(
                    run_dir / EXPLORE_DATA, phase, secs, on_explored
                )
            sink = timer if rec is None else TeeSink(timer, rec.sink)
            final = run(cfg, sink, run_dir, resume=explore_file is not None)
            timer.progress("done", 1.0)
            if self.keep_dir is not None and seed == 0 and not row.budget:
                _keep_reconstructions(run_dir, self.keep_dir, table, row, self.tag)
            final["renders"] = _renders(run_dir)
            if not row.semantic:
                final[FINAL_WALL_S] += explore_s  # the exploration it reused (april.pipeline.run)
            if explore_file is None:
                self.explore_file = run_dir / EXPLORE_DATA
                self.explore_s = timer.seconds.get(PHASE_EXPLORE, 0.0)
                self.base_rec = rec
            if rec is not None:
                rec.finish(final)
        return RowReport(row, seed, dict(final), dict(timer.seconds), run_dir, None), timer.lengths()

    def _explored(
        self, path: Path, phase: str, secs: dict[str, float], hook: Callable[[Path, float], None]
    ) -> None:
        """The base run left its exploration phase (so its data is saved): tell ``hook`` once."""
        if phase != PHASE_EXPLORE and PHASE_EXPLORE in secs and self.explore_file is None and path.exists():
            self.explore_file, self.explore_s = path, secs.get(PHASE_EXPLORE, 0.0)
            hook(path, self.explore_s)


def _derived_rows(
    ctx: _OwnRows,
    rows: list[Row],
    base_row: Row,
    base: RowReport,
    store: RowStore | None,
    bar: Any,
    report: Callable[[RowReport, list[float]], None],
) -> None:
    """The rows that reuse the base run's s̄ policy (gt, further ω): their own fit and test."""
    table, seed = ctx.table, ctx.seed
    cfg = _threads(row_config(base_row, seed, ctx.quick, ctx.extra), ctx.threads)
    final, run_dir = base.final, base.run_dir
    timer_s = base.phases
    shared = final[FINAL_WALL_S] - timer_s.get(PHASE_FIT_PERCEPTION, 0.0) - timer_s.get(PHASE_EVALUATE, 0.0)
    rec = ctx.base_rec
    for other in rows:
        if not (other.shares_base and other is not base_row):
            continue
        own_cfg = _threads(row_config(other, seed, ctx.quick, ctx.extra), ctx.threads)
        with _stored(store, other, own_cfg, ctx.quick, base=rec, tag=ctx.tag) as orec:
            own_dir = orec.run_dir if orec is not None else run_dir / f"omega{other.omega}"
            otimer = _PhaseTimer(bar, f"table {table} seed {seed} {other.label}")
            res, own, lengths = _evaluate_semantic(
                other, cfg, run_dir, otimer, orec.sink if orec is not None else None, own_dir
            )
            otimer.progress("done", 1.0)
            if ctx.keep_dir is not None and seed == 0 and other.input != "gt":
                _keep_reconstructions(own_dir, ctx.keep_dir, table, other, ctx.tag)
            res[FINAL_WALL_S] = shared + own
            # gt needs no images: only the episodes its s̄ policy used (no perception ones)
            res[FINAL_SIM_EPISODES] = (
                final[FINAL_SIM_EPISODES] if other.input != "gt" else cfg.explore.episodes
            )
            res[FINAL_ORACLE_LEN] = final[FINAL_ORACLE_LEN]  # same test set
            res["renders"] = final["renders"] if other.input != "gt" else 0
            if orec is not None:
                orec.finish(res)
        report(RowReport(other, seed, dict(res), dict(otimer.seconds), own_dir, base_row), lengths)


def _with_lanes(
    ctx: _OwnRows,
    rows: list[Row],
    base_row: Row,
    own: list[Row],
    lanes: int,
    store: RowStore | None,
    store_factory: Callable[[], RowStore] | None,
    bar: Any,
    report: Callable[[RowReport, list[float]], None],
) -> None:
    """:func:`run_seed` with ``lanes`` > 1: the own rows in spawned processes beside the base run."""
    import multiprocessing as mp
    import threading
    from concurrent.futures import Future, ProcessPoolExecutor

    pending = list(own)
    lock = threading.Lock()
    futures: list[tuple[int, Future[Any]]] = []
    closed = threading.Event()
    pool = ProcessPoolExecutor(max_workers=lanes - 1, mp_context=mp.get_context("spawn"))

    def pump() -> None:
        """Hand pending rows to the pool while it has a free process."""
        with lock:
            if ctx.explore_file is None or closed.is_set():
                return
            while pending and sum(not f.done() for _, f in futures) < lanes - 1:
                row = pending.pop(0)
                fut = pool.submit(
                    _row_job, ctx.table, rows.index(row), ctx.seed, ctx.quick, str(ctx.work), ctx.extra,
                    str(ctx.keep_dir) if ctx.keep_dir else None, ctx.tag, str(ctx.explore_file),
                    ctx.explore_s, store_factory,
                )  # fmt: skip
                futures.append((rows.index(row), fut))
                fut.add_done_callback(lambda _f: threading.Thread(target=pump, daemon=True).start())

    try:
        base = ctx.run(base_row, store, bar, base=True, on_explored=lambda _p, _s: pump())
        report(*base)
        pump()  # an exploration read back (no progress call) also lets the rows go
        _derived_rows(ctx, rows, base_row, base[0], store, bar, report)
        while True:  # this process is free: it takes rows too
            with lock:
                row = pending.pop(0) if pending else None
            if row is None:
                break
            report(*ctx.run(row, store, bar))
        done = 0
        while done < len(futures) or pending:
            with lock:
                current = list(futures)
            for index, fut in current[done:]:
                rep, lengths = fut.result()  # a row that failed raises here, as in one process
                report(dataclasses.replace(rep, row=rows[index]), lengths)  # this process's Row
                done += 1
            pump()
    finally:
        closed.set()
        pool.shutdown(wait=True, cancel_futures=True)


def _row_job(
    table: int,
    row_index: int,
    seed: int,
    quick: bool,
    work: str,
    extra: dict[str, Any] | None,
    keep_dir: str | None,
    tag: str,
    explore_file: str,
    explore_s: float,
    store_factory: Callable[[], RowStore] | None,
) -> tuple[RowReport, list[float]]:
    """One own row of a seed in a spawned process (:func:`_with_lanes`)."""
    store = store_factory() if store_factory is not None else None
    try:
        ctx = _OwnRows(table, seed, quick, Path(work), extra, Path(keep_dir) if keep_dir else None, tag, 1,
                       Path(explore_file), explore_s)  # fmt: skip
        return ctx.run(table_rows(table)[row_index], store, None)
    finally:
        close = getattr(store, "close", None)
        if close is not None:
            close()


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
    ``store``; with one seed to run, its rows share the ``jobs`` processes instead (:func:`run_seed`'s
    ``lanes``). ``state_dir`` keeps each finished seed's figures (:func:`seed_state_path`); a later call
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
        # one seed to run and several processes allowed: its rows share them (run_seed's lanes)
        lanes = min(jobs, os.cpu_count() or 1) if len(todo) == 1 else 1
        with _workdir(work_dir) as work:
            for s in todo:
                finals = run_seed(
                    table, s, quick, work, extra=extra, bar=bar, keep_dir=keep_dir, store=store, tag=tag,
                    on_row=on_row, lanes=lanes, store_factory=store_factory,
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
    """What must match for a kept seed to be taken: every row's config (not its threads or device;
    :func:`april.config.key_dump`)."""
    cfgs = [key_dump(row_config(r, seed, quick, extra), exclude={"threads", "device", "resources"})
            for r in table_rows(table)]  # fmt: skip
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
    rows = table_rows(table)
    data = {
        "table": table,
        "seed": seed,
        "fingerprint": _fingerprint(table, seed, quick, extra),
        "finals": [finals[r] for r in rows],
    }
    write_text_whole(path, json.dumps(data))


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
