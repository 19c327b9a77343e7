"""`april bench server`: the server's targets of issue 6, measured through real HTTP on a real SQLite file,
and its read and ingest figures again on a real PostgreSQL (issue 38).

- ``list_runs_p95_ms``: ``GET /api/runs`` with a filter (status, env) over 1,000 runs, returning all
  that match (limit 1000); p95 over repeated requests. Target < 100 ms.
- ``read_100k_metrics_cold_ms``: ``GET /api/runs/{id}/metrics`` of a run holding 100,000 points (10
  keys × 10,000 steps), each read the first after a write to the run (one more point through its
  sink: the server's memoised answer is stale, so the database is read); the median over repeats.
  Target < 300 ms. ``read_100k_metrics_cached_ms``: the same read repeated with no write between
  (the server's memoised answer); the median.
- ``ingest_points_per_s``: two spawned writer processes (the worker's own :class:`DBSink`) write
  metrics as fast as they can while 20 reader threads poll the API every 0.2 s (10 read a writer's
  new points with ``since_step``, 10 list runs); points in the database / wall time. Target ≥ 5,000.
  ``lost_points`` = points written − points stored; ``locked_errors`` = "database is locked" seen by
  writers (retried) plus reader responses that failed. Both targets 0.
- ``http_ingest_points_per_s``: one spawned worker-like process reports metrics as fast as it can
  through the HTTP sink (``StoreSink`` over ``HTTPStore``, the ingestion API with a run token,
  batches of 2,000); points stored / its time. Target ≥ 5,000. ``http_lost_points``: a second one
  does the same while the dashboard is restarted in the middle (terminated, started again on the
  same port and file); points reported − points stored (also checked: none stored twice). Target 0.
- ``sse_latency_ms``: a writer process reports one metric every 100 ms through its sink's
  background flush; a client on ``/api/runs/{id}/events`` measures arrival − the ``sink.metric``
  call (same clock); the p95 (also measured under the ingest load). Target < 1,000 ms.

The server is ``python -m server`` in a subprocess (dispatcher and viewer off), so its event loop
does not share a GIL with the load generators.

``backend``: the read and ingest figures — ``list_p95_ms``, ``read_100k_metrics_cold_ms``,
``read_100k_metrics_cached_ms``, ``ingest_pts_per_s``, ``lost`` — on each backend, ``sqlite`` (the
run above) and ``postgres``: the same server, seed and load on a fresh database of a PostgreSQL
server this command starts in a temporary folder (:mod:`benchmarks.postgres`; fsync on,
``synchronous_commit=off`` — like SQLite's ``synchronous=NORMAL`` in WAL mode, a commit is not
waited on to reach the disk). Targets: PostgreSQL's reads within 2× of SQLite's, ingest ≥ 5,000
points/s and 0 lost on both.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import random
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from april.config import RunConfig
from april.results import markdown_table, write_results
from benchmarks.process import ServerProcess

log = logging.getLogger(__name__)

TARGETS = {
    "list_runs_p95_ms": ("<", 100.0),
    "read_100k_metrics_cold_ms": ("<", 300.0),
    "ingest_points_per_s": (">=", 5000.0),
    "lost_points": ("==", 0),
    "locked_errors": ("==", 0),
    "sse_latency_ms": ("<", 1000.0),
    "http_ingest_points_per_s": (">=", 5000.0),
    "http_lost_points": ("==", 0),
}


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(int(round(q * (len(ordered) - 1))), len(ordered) - 1)]


def _claimed_run(db_url: str, name: str) -> tuple[int, str]:
    """A run claimed as the dispatcher claims one, with its attempt's run token."""
    from server.store import crud, hash_token, make_run_token
    from server.store.db import make_engine, write_session

    run_id = _new_run(db_url, name)
    engine = make_engine(db_url)
    with write_session(engine) as s:
        run = crud.get_run(s, run_id=run_id)
        assert run is not None
        run.status, run.attempts = "running", 1
        token = make_run_token(run_id, 1)
        crud.set_run_token(s, run=run, token_hash=hash_token(token))
    engine.dispose()
    return run_id, token


def _http_writer(url: str, run_id: int, token: str, points: int, out: Any) -> None:
    """A worker-like process reporting ``points`` metric calls through the HTTP sink."""
    from server.jobs.http_store import HTTPStore
    from server.jobs.sink import StoreSink

    folder = Path(tempfile.mkdtemp(prefix="april-bench-worker-"))
    store = HTTPStore(url, run_id, token, folder, give_up_s=60)
    sink = StoreSink(store, folder, max_batch=2000)
    t0 = time.perf_counter()
    for i in range(points):
        sink.metric("k", float(i), i)
        if i % 5000 == 4999:
            time.sleep(0.05)  # a core computes between reports; lets the restart land mid-stream
    sink.close()
    out.put({"run_id": run_id, "points": points, "seconds": time.perf_counter() - t0,
             "written": sink.points_written, "retries": store.retries})  # fmt: skip


def _seed_runs(db_url: str, count: int) -> None:
    """``count`` finished and queued runs over both envs, several ω/m settings and seeds."""
    from server.models import RunStatus
    from server.store import crud
    from server.store.db import init_db, make_engine, write_session

    engine = make_engine(db_url)
    init_db(engine)
    rng = random.Random(0)
    statuses = [RunStatus.succeeded, RunStatus.failed, RunStatus.queued, RunStatus.cancelled]
    with write_session(engine) as s:
        for i in range(count):
            cfg = RunConfig.model_validate({
                "name": f"bench-{i}", "group": f"g{i % 20}", "seed": i % 5,
                "input": rng.choice(["gt", "perceived"]), "env": {"name": rng.choice(["reach", "reach_obstacle"])},
                "perception": {"omega": rng.choice([0.0, 0.5, 1.0]), "m": rng.choice([0, 6])},
                # m < n or ω = 0 learns from the simulator: a config that says so (refused otherwise)
                "budget": {"sim_per_iter": 8, "max_sim_episodes": 400},
            })  # fmt: skip
            run = crud.create_run(s, cfg=cfg)
            status = statuses[i % len(statuses)]
            if status != RunStatus.queued:
                crud.set_status(s, run_id=run.id or 0, status=status,
                                final={"final/avg_len": rng.uniform(3, 50), "final/success": rng.random()})  # fmt: skip
    engine.dispose()


def _new_run(db_url: str, name: str) -> int:
    from server.store import crud
    from server.store.db import make_engine, write_session

    engine = make_engine(db_url)
    with write_session(engine) as s:
        run_id = int(crud.create_run(s, cfg=RunConfig(name=name)).id or 0)
    engine.dispose()
    return run_id


def _seed_metrics(db_url: str, run_id: int, keys: int, steps: int) -> None:
    from server.jobs.sink import DBSink
    from server.store.db import make_engine

    engine = make_engine(db_url)
    sink = DBSink(engine, run_id, Path(tempfile.gettempdir()), max_batch=20_000, background=False)
    for step in range(steps):
        for k in range(keys):
            sink.metric(f"bench/key{k}", step * 0.001 + k, step)
    sink.close()
    engine.dispose()


def _writer(db_url: str, run_id: int, points: int, out: Any) -> None:
    """A worker-like process: ``points`` metric calls through the real DBSink, as fast as it can."""
    from server.jobs.sink import DBSink
    from server.store.db import make_engine

    engine = make_engine(db_url)
    sink = DBSink(engine, run_id, Path(tempfile.gettempdir()))
    t0 = time.perf_counter()
    for i in range(points):
        sink.metric(f"ingest/key{i % 5}", float(i), i // 5)
    sink.close()
    out.put({"run_id": run_id, "points": points, "seconds": time.perf_counter() - t0,
             "locked_errors": sink.locked_errors, "written": sink.points_written})  # fmt: skip


def _ticker(db_url: str, run_id: int, count: int, period_s: float) -> None:
    """Reports one metric every ``period_s`` through the sink's background flush (no explicit flush)."""
    from server.jobs.sink import DBSink
    from server.store.db import make_engine

    engine = make_engine(db_url)
    sink = DBSink(engine, run_id, Path(tempfile.gettempdir()))
    for i in range(count):
        sink.metric("probe/tick", float(i), i)
        time.sleep(period_s)
    time.sleep(0.5)
    sink.close()


def _sse_latencies(url: str, run_id: int, count: int, ready: threading.Event, out: list[float]) -> None:
    with httpx.Client(base_url=url, timeout=httpx.Timeout(10, read=60)) as c:
        with c.stream("GET", f"/api/runs/{run_id}/events", params={"kinds": "metrics"}) as r:
            event = ""
            for line in r.iter_lines():
                if line.startswith("event:"):
                    event = line[6:].strip()
                    if event == "ready":
                        ready.set()
                elif line.startswith("data:") and event == "metrics":
                    now = time.time()
                    for _key, _step, _value, t in json.loads(line[5:])["points"]:
                        out.append((now - t) * 1000)
                    if len(out) >= count:
                        return


def _sse_probe(srv: ServerProcess, count: int, ctx: Any) -> list[float]:
    run_id = _new_run(srv.db_url, "sse-probe")
    lat: list[float] = []
    ready = threading.Event()
    t = threading.Thread(target=_sse_latencies, args=(srv.url, run_id, count, ready, lat), daemon=True)
    t.start()
    ready.wait(30)
    p = ctx.Process(target=_ticker, args=(srv.db_url, run_id, count, 0.1))
    p.start()
    t.join(timeout=count * 0.1 + 60)
    p.join(timeout=60)
    return lat


def _reader(url: str, run_id: int | None, stop: threading.Event, stats: dict[str, Any]) -> None:
    since = -1
    with httpx.Client(base_url=url, timeout=30) as c:
        while not stop.is_set():
            t = time.perf_counter()
            try:
                if run_id is None:
                    r = c.get("/api/runs", params={"status": "succeeded", "limit": 50})
                else:
                    r = c.get(f"/api/runs/{run_id}/metrics", params={"since_step": since})
                    if r.status_code == 200 and r.json()["last_step"] is not None:
                        since = r.json()["last_step"]
                ok = r.status_code == 200
                if not ok and "locked" in r.text:
                    stats["locked"] += 1
            except httpx.HTTPError:
                ok = False
            stats["latency_ms"].append((time.perf_counter() - t) * 1000)
            stats["requests"] += 1
            stats["errors"] += 0 if ok else 1
            stop.wait(0.2)


def _runs_and_reads(srv: ServerProcess, client: httpx.Client, n_runs: int, metric_steps: int,
                    repeats: int) -> dict[str, Any]:  # fmt: skip
    """Seed ``n_runs`` runs; the filtered list's times; 100k points read cold and cached."""
    _seed_runs(srv.db_url, n_runs)
    params = {"status": "succeeded", "env": "reach", "limit": 1000}
    matched = client.get("/api/runs", params=params).json()["count"]
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        r = client.get("/api/runs", params=params)
        times.append((time.perf_counter() - t) * 1000)
        assert r.status_code == 200
    page = []
    for _ in range(repeats):
        t = time.perf_counter()
        client.get("/api/runs", params={"status": "succeeded", "omega": 0.5, "limit": 50})
        page.append((time.perf_counter() - t) * 1000)
    data: dict[str, Any] = dict(
        runs_in_db=n_runs, list_runs_matched=matched, list_runs_p95_ms=_pct(times, 0.95),
        list_runs_median_ms=statistics.median(times), list_page50_p95_ms=_pct(page, 0.95),
    )  # fmt: skip

    big = _new_run(srv.db_url, "big")
    _seed_metrics(srv.db_url, big, 10, metric_steps)
    from server.jobs.sink import DBSink
    from server.store.db import make_engine

    engine = make_engine(srv.db_url)
    sink = DBSink(engine, big, Path(tempfile.gettempdir()), background=False)
    cold, cached = [], []
    for i in range(max(repeats // 10, 5)):
        sink.metric("bench/touch", float(i), i)
        sink.flush()  # the run's last write: the next read is the first after it
        t = time.perf_counter()
        body = client.get(f"/api/runs/{big}/metrics").content
        cold.append((time.perf_counter() - t) * 1000)
        for _ in range(4):
            t = time.perf_counter()
            client.get(f"/api/runs/{big}/metrics")
            cached.append((time.perf_counter() - t) * 1000)
    sink.close()
    engine.dispose()
    got = sum(len(s["steps"]) for k, s in json.loads(body)["series"].items() if k != "bench/touch")
    data.update(read_points=got, read_100k_metrics_cold_ms=statistics.median(cold),
                read_100k_metrics_cold_max_ms=max(cold), read_100k_metrics_cached_ms=statistics.median(cached),
                read_bytes=len(body))  # fmt: skip
    return data


def _ingest(srv: ServerProcess, client: httpx.Client, ingest_points: int, ctx: Any,
            sse_count: int | None) -> dict[str, Any]:  # fmt: skip
    """Ingest from 2 writer processes while 20 clients read (and, with ``sse_count``, the SSE probe listens)."""
    writers = [_new_run(srv.db_url, f"writer-{i}") for i in range(2)]
    stop = threading.Event()
    stats: dict[str, Any] = {"latency_ms": [], "requests": 0, "errors": 0, "locked": 0}
    readers = [threading.Thread(target=_reader, args=(srv.url, writers[i % 2] if i < 10 else None, stop, stats),
                                daemon=True) for i in range(20)]  # fmt: skip
    for th in readers:
        th.start()
    time.sleep(1.0)
    out = ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(srv.db_url, w, ingest_points // 2, out)) for w in writers]
    load_lat: list[float] = []
    probe = None
    if sse_count:
        probe = threading.Thread(target=lambda: load_lat.extend(_sse_probe(srv, sse_count, ctx)), daemon=True)
    t0 = time.perf_counter()
    for p in procs:
        p.start()
    if probe is not None:
        probe.start()
    reports = [out.get(timeout=600) for _ in procs]
    wall = time.perf_counter() - t0
    for p in procs:
        p.join(timeout=60)
    if probe is not None:
        probe.join(timeout=120)
    stop.set()
    for th in readers:
        th.join(timeout=30)
    # throughput over the writers' own time: the slower writer's span from its first call
    span = max(r["seconds"] for r in reports)
    stored = sum(
        sum(len(s["steps"]) for s in client.get(f"/api/runs/{w}/metrics").json()["series"].values())
        for w in writers
    )
    locked = sum(r["locked_errors"] for r in reports) + stats["locked"]
    data = dict(
        ingest_points=ingest_points, ingest_points_stored=stored, ingest_points_per_s=stored / span,
        ingest_wall_s=wall, lost_points=ingest_points - stored, locked_errors=locked,
        reader_requests=stats["requests"], reader_errors=stats["errors"],
        reader_p95_ms=_pct(stats["latency_ms"], 0.95) if stats["latency_ms"] else None,
    )  # fmt: skip
    if sse_count:
        data["sse_latency_under_load_ms"] = _pct(load_lat, 0.95) if load_lat else None
    return data


def _backend_figures(data: dict[str, Any]) -> dict[str, Any]:
    """The figures compared across backends (module doc), under the issue's names."""
    return {
        "list_p95_ms": data["list_runs_p95_ms"],
        "read_100k_metrics_cold_ms": data["read_100k_metrics_cold_ms"],
        "read_100k_metrics_cached_ms": data["read_100k_metrics_cached_ms"],
        "ingest_pts_per_s": data["ingest_points_per_s"],
        "lost": data["lost_points"],
        "locked_errors": data["locked_errors"],
        "reader_errors": data["reader_errors"],
        "read_points": data["read_points"],
        "list_runs_matched": data["list_runs_matched"],
    }


def _on_postgres(
    n_runs: int, metric_steps: int, ingest_points: int, repeats: int, ctx: Any
) -> dict[str, Any]:
    """The read and ingest figures on a fresh PostgreSQL database, the same server and load."""
    from benchmarks.postgres import PostgresServer

    durable = {"synchronous_commit": "off"}  # fsync on (module doc)
    with (
        tempfile.TemporaryDirectory(prefix="april-bench-server-pg-") as tmp,
        PostgresServer(settings=durable) as pg,
    ):
        url = pg.create_database("bench")
        with ServerProcess.in_folder(Path(tmp), database_url=url, dispatcher=False) as srv:
            client = httpx.Client(base_url=srv.url, timeout=30)
            data = _runs_and_reads(srv, client, n_runs, metric_steps, repeats)
            data.update(_ingest(srv, client, ingest_points, ctx, sse_count=None))
            client.close()
    data["load_avg_1m_at_end"] = round(os.getloadavg()[0], 2)
    return data


def run(quick: bool = False) -> dict[str, Any]:
    """Measure every target; write results/server.json and .md (``server_quick`` with ``quick``)."""
    n_runs, metric_steps, ingest_points, sse_count, repeats = (
        (200, 2_000, 10_000, 10, 10) if quick else (1_000, 10_000, 60_000, 50, 100)
    )
    ctx = mp.get_context("spawn")
    data: dict[str, Any] = {"quick": quick, "load_avg_1m_at_start": round(os.getloadavg()[0], 2)}
    with (
        tempfile.TemporaryDirectory(prefix="april-bench-server-") as tmp,
        ServerProcess.in_folder(Path(tmp), db_name="bench.db", dispatcher=False) as srv,
    ):
        client = httpx.Client(base_url=srv.url, timeout=30)
        # 1-2. list runs with a filter; read 100k metric points of one run, cold and cached
        data.update(_runs_and_reads(srv, client, n_runs, metric_steps, repeats))

        # 3. SSE latency, idle
        lat = _sse_probe(srv, sse_count, ctx)
        data.update(sse_latency_ms=_pct(lat, 0.95), sse_latency_median_ms=statistics.median(lat),
                    sse_latency_max_ms=max(lat), sse_samples=len(lat))  # fmt: skip

        # 4. ingest from 2 writers while 20 clients read (and the SSE probe listens)
        data.update(_ingest(srv, client, ingest_points, ctx, sse_count))
        # 5. HTTP ingestion (the ingestion API), then again with a dashboard restart in the middle
        http_points = ingest_points // 2
        run_a, token_a = _claimed_run(srv.db_url, "http-writer")
        out = ctx.Queue()
        p = ctx.Process(target=_http_writer, args=(srv.url, run_a, token_a, http_points, out))
        p.start()
        rep_a = out.get(timeout=600)
        p.join(timeout=60)
        run_b, token_b = _claimed_run(srv.db_url, "http-writer-restart")
        p = ctx.Process(target=_http_writer, args=(srv.url, run_b, token_b, http_points, out))
        p.start()

        def stored_count(run_id: int) -> int:
            series = client.get(f"/api/runs/{run_id}/metrics", params={"keys": "k"}).json()["series"]
            return len(series.get("k", {}).get("steps", []))

        deadline = time.monotonic() + 120
        while (before_restart := stored_count(run_b)) == 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # restart once the worker has begun reporting: in the middle of its stream
        outage = srv.restart(1.0)
        client.close()
        client = httpx.Client(base_url=srv.url, timeout=30)
        rep_b = out.get(timeout=600)
        p.join(timeout=60)

        def stored_steps(run_id: int) -> list[int]:
            return client.get(f"/api/runs/{run_id}/metrics").json()["series"].get("k", {}).get("steps", [])

        steps_a, steps_b = stored_steps(run_a), stored_steps(run_b)
        data.update(
            http_ingest_points=http_points, http_ingest_points_stored=len(steps_a),
            http_ingest_points_per_s=len(steps_a) / rep_a["seconds"], http_lost_points=http_points - len(set(steps_b)),
            http_duplicated_points=len(steps_b) - len(set(steps_b)), http_restart_outage_s=outage,
            http_restart_retries=rep_b["retries"], http_restart_writer_s=rep_b["seconds"],
            http_restart_points_stored_before=before_restart,
            http_restart_mid_stream=0 < before_restart < http_points and rep_b["retries"] > 0,
        )  # fmt: skip
        client.close()
    data["load_avg_1m_after_sqlite"] = round(os.getloadavg()[0], 2)

    # 6. the read and ingest figures again on PostgreSQL
    pg = _on_postgres(n_runs, metric_steps, ingest_points, repeats, ctx)
    data["backend"] = {"sqlite": _backend_figures(data), "postgres": {**_backend_figures(pg),
                       "load_avg_1m_at_end": pg["load_avg_1m_at_end"]}}  # fmt: skip
    sq, pq = data["backend"]["sqlite"], data["backend"]["postgres"]
    data["postgres_cold_read_ratio"] = pq["read_100k_metrics_cold_ms"] / sq["read_100k_metrics_cold_ms"]
    data["postgres_list_ratio"] = pq["list_p95_ms"] / sq["list_p95_ms"]

    rows = []
    for key, (op, target) in TARGETS.items():
        value = data[key]
        ok = {"<": value < target, ">=": value >= target, "==": value == target}[op]
        data[f"{key}_ok"] = ok
        rows.append(
            {"figure": key, "value": value, "target": f"{op} {target:g}", "met": "yes" if ok else "NO"}
        )
    pg_targets = {
        "read_100k_metrics_cold_ms": ("<", 300.0),
        "ingest_pts_per_s": (">=", 5000.0),
        "lost": ("==", 0),
    }
    for key, (op, target) in pg_targets.items():
        value = pq[key]
        ok = {"<": value < target, ">=": value >= target, "==": value == target}[op]
        rows.append({"figure": f"postgres {key}", "value": value, "target": f"{op} {target:g}",
                     "met": "yes" if ok else "NO"})  # fmt: skip
    for key in ("postgres_cold_read_ratio", "postgres_list_ratio"):
        rows.append(
            {"figure": key, "value": data[key], "target": "<= 2", "met": "yes" if data[key] <= 2 else "NO"}
        )
    backends = [{"figure": k, "sqlite": sq[k], "postgres": pq[k]} for k in sq]
    extra = [{"figure": k, "value": v} for k, v in data.items()
             if k not in TARGETS and not k.endswith("_ok") and k != "backend"]  # fmt: skip
    body = (
        "Measured through real HTTP against `python -m server` on a SQLite file (WAL), dispatcher off, then "
        "its read and ingest figures on a PostgreSQL database (a server this command started); "
        f"the machine's 1-minute load average at the start: {data['load_avg_1m_at_start']}, after the SQLite "
        f"part {data['load_avg_1m_after_sqlite']}, at the end {pq['load_avg_1m_at_end']}, on {os.cpu_count()} "
        "CPUs (it may be shared).\n"
        "See `benchmarks/server.py` for what each figure measures.\n\n## Targets\n\n"
        + markdown_table(rows, ["figure", "value", "target", "met"])
        + "\n## Both backends\n\n"
        + markdown_table(backends, ["figure", "sqlite", "postgres"])
        + "\n## Details\n\n"
        + markdown_table(extra, ["figure", "value"])
    )
    # --quick (a smoke run of the benchmark itself) never overwrites the real figures.
    write_results("server_quick" if quick else "server", data, body, title="Server benchmark (issue 6)")
    log.warning("server bench:\n%s", markdown_table(rows, ["figure", "value", "target", "met"]))
    return data
