"""Load (issue 23): N concurrent clients reading the API while M runs execute, for a fixed time.

``april bench load`` (or ``python -m benchmarks.load``)
writes ``results/load.json`` / ``.md``:

- ``clients`` (the largest count), ``jobs``, ``duration_s``, ``requests``, ``errors``,
  ``read_p50_ms``, ``read_p95_ms``, ``read_p99_ms``: the run at the largest client count;
- ``by_clients.<N>`` for each N (1, 10, 50): the same figures plus ``throughput_rps``.

The server is ``python -m server`` in a subprocess on a fresh SQLite file (loopback only), seeded
with 200 finished runs in 4 groups, 20 of them holding 5,000 metric points each; with ``jobs`` > 0
its dispatcher executes that many tiny-budget runs at once (``APRIL_CONCURRENCY``) during the whole
measurement. Each client is an asyncio task with its own connection, requesting in turn the read
routes the dashboard polls: the runs list (50, no config), one run, one run's metrics (downsampled
to 500 points) and the compare table of one group. A response other than 200, or a transport error,
is an error. Targets: 0 errors, read p95 < 200 ms at the largest count, throughput at the largest
count ≥ throughput at one client.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from april.config import RunConfig
from april.results import markdown_table, write_results
from benchmarks.process import ServerProcess

log = logging.getLogger(__name__)

GROUPS = ("load-a", "load-b", "load-c", "load-d")
JOB_BUDGET = {"iterations": 100_000, "imagined_per_iter": 16, "updates_per_iter": 2, "eval_episodes": 3,
              "checkpoint_every": 50, "eval_every": 0}  # fmt: skip


def _pct(values: list[float], q: float) -> float:
    xs = sorted(values)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def seed(db_url: str, runs: int = 200, with_metrics: int = 20, points: int = 5000) -> list[int]:
    """A database of finished runs (some with long metric series); returns their ids."""
    from server import crud
    from server.db import init_db, make_engine, write_session
    from server.models import RunStatus

    engine = make_engine(db_url)
    init_db(engine)
    ids: list[int] = []
    rng = random.Random(0)
    with write_session(engine) as s:
        for i in range(runs):
            cfg = RunConfig(name=f"load {i}", group=GROUPS[i % len(GROUPS)], seed=i // len(GROUPS))
            run = crud.create_run(s, cfg=cfg)
            final = {"final/avg_len": 3 + rng.random(), "final/success": rng.random()}
            crud.set_status(s, run_id=int(run.id or 0), status=RunStatus.succeeded, final=final)
            ids.append(int(run.id or 0))
    keys = 10
    for run_id in ids[:with_metrics]:
        with write_session(engine) as s:
            pts = [(f"k{k}", step, rng.random(), 0.0) for k in range(keys) for step in range(points // keys)]
            crud.add_metrics(s, run_id=run_id, points=pts)
    engine.dispose()
    return ids


async def _client(http: httpx.AsyncClient, urls: list[str], deadline: float, lat: list[float],
                  errors: list[str], offset: int) -> None:  # fmt: skip
    i = offset
    while time.perf_counter() < deadline:
        url = urls[i % len(urls)]
        i += 1
        t = time.perf_counter()
        try:
            r = await http.get(url)
            if r.status_code != 200:
                errors.append(f"{url}: {r.status_code}")
            await r.aread()
        except httpx.HTTPError as e:
            errors.append(f"{url}: {type(e).__name__}")
        lat.append((time.perf_counter() - t) * 1000)


async def _measure(base: str, clients: int, duration_s: float, ids: list[int]) -> dict[str, Any]:
    rng = random.Random(clients)
    urls = []
    for _ in range(64):
        run_id = rng.choice(ids[:20]) if rng.random() < 0.5 else rng.choice(ids)
        urls += [
            "/api/runs?sort=id&order=desc&limit=50&offset=0&config=false",
            f"/api/runs/{run_id}",
            f"/api/runs/{rng.choice(ids[:20])}/metrics?max_points=500",
            f"/api/compare?group={rng.choice(GROUPS)}",
        ]
    lat: list[float] = []
    errors: list[str] = []
    # One client, one connection of its own (a shared pool of 50 costs the load generator more per
    # request than the server spends answering it).
    https = [httpx.AsyncClient(base_url=base, timeout=30, limits=httpx.Limits(max_connections=1))
             for _ in range(clients)]  # fmt: skip
    try:
        await asyncio.gather(*[h.get("/api/health") for h in https])
        t0 = time.perf_counter()
        deadline = t0 + duration_s
        await asyncio.gather(*[_client(h, urls, deadline, lat, errors, k * 7) for k, h in enumerate(https)])
        wall = time.perf_counter() - t0
    finally:
        await asyncio.gather(*[h.aclose() for h in https])
    return {
        "clients": clients, "duration_s": round(wall, 2), "requests": len(lat), "errors": len(errors),
        "read_p50_ms": round(_pct(lat, 0.50), 2), "read_p95_ms": round(_pct(lat, 0.95), 2),
        "read_p99_ms": round(_pct(lat, 0.99), 2), "throughput_rps": round(len(lat) / wall, 1),
        "error_examples": sorted(set(errors))[:5],
    }  # fmt: skip


def measure(
    *,
    clients: tuple[int, ...] = (1, 10, 50),
    jobs: int = 2,
    duration_s: float = 30.0,
    work: Path | None = None,
) -> dict[str, Any]:
    """Start a seeded server (executing ``jobs`` runs), measure each client count; the figures."""
    tmp = Path(work or tempfile.mkdtemp(prefix="april-load-"))
    db_url = f"sqlite:///{tmp / 'experiments.db'}"
    ids = seed(db_url)
    srv = ServerProcess.in_folder(tmp, dispatcher=bool(jobs), concurrency=max(jobs, 1), token=None)
    assert srv.db_url == db_url
    base = srv.url
    srv.start()
    try:
        if jobs:
            job = {"budget": JOB_BUDGET, "explore": {"episodes": 2, "perception_episodes": 1},
                   "gp": {"train_iters": 5}, "threads": 1}  # fmt: skip
            for j in range(jobs):
                httpx.post(
                    f"{base}/api/runs", json={**job, "name": f"load job {j}"}, timeout=30
                ).raise_for_status()
            t = time.monotonic()
            while time.monotonic() - t < 120:  # measure while they really execute (past their imports)
                runs = httpx.get(f"{base}/api/runs", params={"status": "running", "config": "false"}).json()
                if runs["count"] >= jobs and all(r["progress"] > 0 for r in runs["data"]):
                    break
                time.sleep(0.5)
        by: dict[str, Any] = {}
        for n in clients:
            by[str(n)] = asyncio.run(_measure(base, n, duration_s, ids))
            log.warning("load: %s", json.dumps(by[str(n)]))
        running = httpx.get(f"{base}/api/runs", params={"status": "running", "config": "false"}).json()[
            "count"
        ]
    finally:
        srv.close()
    top = by[str(max(clients))]
    return {
        "clients": max(clients), "jobs": jobs, "jobs_running_at_end": running, "duration_s": duration_s,
        **{k: top[k] for k in ("requests", "errors", "read_p50_ms", "read_p95_ms", "read_p99_ms")},
        "by_clients": by,
    }  # fmt: skip


def run(quick: bool = False, **kw: Any) -> dict[str, Any]:
    """``april bench load``: 1, 10 and 50 clients for 30 s each with 2 running jobs (``--quick``:
    3 s each, no job; written to ``load_quick``, never over the real figures)."""
    if quick:
        kw = {"duration_s": 3.0, "jobs": 0, **kw}
    results_dir = kw.pop("results_dir", None)
    command = kw.pop("command", None) or "april bench load" + (" --quick" if quick else "")
    data = measure(**kw)
    lo, hi = (
        data["by_clients"][str(min(data["by_clients"], key=int))],
        data["by_clients"][str(data["clients"])],
    )
    data["targets"] = {
        "errors == 0": data["errors"] == 0,
        "read_p95_ms < 200": data["read_p95_ms"] < 200,
        "throughput at the most clients >= at the fewest": hi["throughput_rps"] >= lo["throughput_rps"],
    }
    rows = [{k: v for k, v in f.items() if k != "error_examples"} for f in data["by_clients"].values()]
    body = (
        f"`python -m server` on a seeded SQLite file, {data['jobs']} run(s) executing, loopback HTTP; see "
        "`benchmarks/load.py`.\n\n"
        + markdown_table(
            rows,
            [
                "clients",
                "duration_s",
                "requests",
                "errors",
                "read_p50_ms",
                "read_p95_ms",
                "read_p99_ms",
                "throughput_rps",
            ],
        )  # fmt: skip
        + "\n## Targets\n\n"
        + markdown_table([{"target": k, "met": "yes" if v else "NO"} for k, v in data["targets"].items()])
    )
    write_results("load_quick" if quick else "load", data, body, title="Load (issue 23)", command=command,
                  results_dir=results_dir)  # fmt: skip
    return data


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.load", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="3 s per client count, no job (load_quick.*)")
    p.add_argument("--duration", type=float, help="seconds per client count (default 30)")
    p.add_argument("--jobs", type=int, help="runs executing meanwhile (default 2)")
    p.add_argument("--clients", type=str, help="comma-separated client counts (default 1,10,50)")
    a = p.parse_args(argv)
    kw: dict[str, Any] = {"command": " ".join(["python -m benchmarks.load", *(argv or sys.argv[1:])])}
    if a.duration is not None:
        kw["duration_s"] = a.duration
    if a.jobs is not None:
        kw["jobs"] = a.jobs
    if a.clients:
        kw["clients"] = tuple(int(c) for c in a.clients.split(","))
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    data = run(quick=a.quick, **kw)
    print(json.dumps({k: v for k, v in data.items() if k != "by_clients"}, indent=2))  # noqa: T201


if __name__ == "__main__":
    main()
