"""Load (issue 23): N concurrent clients reading the API while M runs execute, for a fixed time.

``april bench load`` (or ``python -m benchmarks.load``)
writes ``results/load.json`` / ``.md``:

- ``clients`` (the largest count), ``jobs``, ``duration_s``, ``requests``, ``errors``,
  ``read_p50_ms``, ``read_p95_ms``, ``read_p99_ms``: the run at the largest client count;
- ``by_clients.<N>`` for each N (1, 10, 50): the same figures plus ``throughput_rps``.

The server is ``python -m server`` in a subprocess on a fresh SQLite file (loopback only), seeded
with 200 finished runs in 4 groups, 20 of them holding 5,000 metric points each; with ``jobs`` > 0
its dispatcher executes that many tiny-budget runs at once (``APRIL_CONCURRENCY``) during the whole
measurement, their workers ``APRIL_WORKER_NICE`` (default 10) nicer than the server. Each client is
an asyncio task with its own connection, requesting in turn the read routes the dashboard polls:
the runs list (50, no config), one run, one run's metrics (downsampled to 500 points) and the
compare table of one group. A response other than 200, or a transport error,
is an error. Targets: 0 errors, read p95 < 200 ms at the largest count, throughput at the largest
count ≥ throughput at one client.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from april.config import RunConfig
from april.results import markdown_table, write_results
from benchmarks.loadgen import hey_binary, hey_version, measure_hey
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
    from server.models import RunStatus
    from server.store import crud
    from server.store.db import init_db, make_engine, write_session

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


class _Connection:
    """One keep-alive HTTP/1.1 connection to the server, speaking just enough of the protocol for
    GETs (status line, headers, a Content-Length or chunked body).

    httpx's AsyncClient spent about 5 ms of the load generator's CPU per request at 50 clients, as
    much as the server spent answering; on a 2-core machine that CPU (and its scheduling delay) was
    measured as server latency. This costs a fraction of a millisecond.
    """

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def _open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    async def get(self, path: str, timeout: float = 30.0) -> tuple[int, bytes]:
        """``GET path``: (status, body); reconnects once if the kept-alive connection was closed."""
        for attempt in (0, 1):
            if self.writer is None:
                await self._open()
            assert self.reader is not None and self.writer is not None
            try:
                self.writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n\r\n".encode())
                return await asyncio.wait_for(self._response(), timeout)
            except TimeoutError:
                await self.close()  # a late answer would be read as the next request's
                raise
            except (ConnectionError, asyncio.IncompleteReadError) as e:
                await self.close()
                if attempt:
                    raise ConnectionError(f"{type(e).__name__}: {e}") from e
        raise AssertionError("unreachable")

    async def _response(self) -> tuple[int, bytes]:
        assert self.reader is not None
        head = await self.reader.readuntil(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split(" ", 2)[1])
        headers = {
            k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:] if line)
        }
        if "content-length" in headers:
            body = await self.reader.readexactly(int(headers["content-length"]))
        elif headers.get("transfer-encoding", "").lower() == "chunked":
            chunks = []
            while True:
                size = int((await self.reader.readuntil(b"\r\n")).split(b";")[0], 16)
                chunks.append(await self.reader.readexactly(size + 2))
                if size == 0:
                    break
            body = b"".join(c[:-2] for c in chunks)
        else:
            body = await self.reader.read()
        if (
            headers.get("connection", "").lower() == "close"
            or "content-length" not in headers
            and (headers.get("transfer-encoding", "").lower() != "chunked")
        ):
            await self.close()
        return status, body

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            try:
                await self.writer.wait_closed()
            except (ConnectionError, OSError):
                pass
        self.reader = self.writer = None


def _route(url: str) -> str:
    return "compare" if url.startswith("/api/compare") else "metrics" if "/metrics" in url else (
        "list" if url.startswith("/api/runs?") else "run")  # fmt: skip


async def _client(conn: _Connection, urls: list[str], deadline: float, lat: list[tuple[str, float]],
                  errors: list[str], offset: int) -> None:  # fmt: skip
    i = offset
    while time.perf_counter() < deadline:
        url = urls[i % len(urls)]
        i += 1
        t = time.perf_counter()
        try:
            status, _body = await conn.get(url)
            if status != 200:
                errors.append(f"{url}: {status}")
        except (TimeoutError, OSError, ValueError, asyncio.LimitOverrunError) as e:
            errors.append(f"{url}: {type(e).__name__}")
        lat.append((_route(url), (time.perf_counter() - t) * 1000))


def _urls(ids: list[int], seed: int) -> list[str]:
    """The read routes the dashboard polls, in turn: the runs list (50, no config), one run, one
    run's metrics (downsampled to 500 points), one group's compare table."""
    rng = random.Random(seed)
    urls = []
    for _ in range(64):
        run_id = rng.choice(ids[:20]) if rng.random() < 0.5 else rng.choice(ids)
        urls += [
            "/api/runs?sort=id&order=desc&limit=50&offset=0&config=false",
            f"/api/runs/{run_id}",
            f"/api/runs/{rng.choice(ids[:20])}/metrics?max_points=500",
            f"/api/compare?group={rng.choice(GROUPS)}",
        ]
    return urls


def _cpu_s(pid: int | None = None) -> float:
    """CPU seconds (user + system) of a process (this one by default)."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _measure(base: str, clients: int, duration_s: float, ids: list[int], server_pid: int | None = None,
                   ) -> dict[str, Any]:  # fmt: skip
    urls = _urls(ids, 0)  # the same requests at every client count (was seeded by the count: other runs)
    host, _, port = base.removeprefix("http://").partition(":")
    lat: list[tuple[str, float]] = []
    errors: list[str] = []
    conns = [_Connection(host, int(port)) for _ in range(clients)]  # one connection per client
    try:
        await asyncio.gather(*[c.get("/api/health") for c in conns])
        load_avg = os.getloadavg()[0]
        cpu0, server0 = _cpu_s(), _cpu_s(server_pid) if server_pid else 0.0
        t0 = time.perf_counter()
        deadline = t0 + duration_s
        await asyncio.gather(*[_client(c, urls, deadline, lat, errors, k * 7) for k, c in enumerate(conns)])
        wall = time.perf_counter() - t0
        cpu1, server1 = _cpu_s(), _cpu_s(server_pid) if server_pid else 0.0
    finally:
        await asyncio.gather(*[c.close() for c in conns])
    ms = [v for _, v in lat]
    n = max(len(ms), 1)
    return {
        "clients": clients, "duration_s": round(wall, 2), "requests": len(ms), "errors": len(errors),
        "read_p50_ms": round(_pct(ms, 0.50), 2), "read_p95_ms": round(_pct(ms, 0.95), 2),
        "read_p99_ms": round(_pct(ms, 0.99), 2), "throughput_rps": round(len(ms) / wall, 1),
        "route_p95_ms": {r: round(_pct([v for k, v in lat if k == r], 0.95), 2)
                         for r in ("list", "run", "metrics", "compare")},
        "server_cpu_ms_per_request": round(1000 * (server1 - server0) / n, 2) if server_pid else None,
        "client_cpu_ms_per_request": round(1000 * (cpu1 - cpu0) / n, 2),
        "load_avg_1m_at_start": round(load_avg, 2),
        "error_examples": sorted(set(errors))[:5],
    }  # fmt: skip


OWN = "april-load (benchmarks/load.py: asyncio, minimal HTTP/1.1, one keep-alive connection a client)"


def _hey_urls(ids: list[int]) -> dict[str, str]:
    """One URL per route for hey (it requests one URL a process): the first of the own client's."""
    first = {}
    for url in _urls(ids, 0):
        first.setdefault(_route(url), url)
    return first


def _pin(core: int | None) -> set[int] | None:
    """Pin this process's main thread (the own client's event loop) to ``core``; the old mask."""
    if core is None:
        return None
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    return old


def measure(
    *,
    clients: tuple[int, ...] = (1, 10, 50),
    jobs: int = 2,
    duration_s: float = 30.0,
    work: Path | None = None,
    generators: tuple[str, ...] = ("own", "hey"),
    profile_s: float = 0.0,
) -> dict[str, Any]:
    """Start a seeded server (executing ``jobs`` runs), measure each client count with each
    generator (the server pinned to core 0, the generator to core 1 where there are two); the
    figures. ``profile_s``: then a fresh server sampled by py-spy while hey's 50 clients read that long."""
    load_avg = os.getloadavg()  # the machine may be shared: a reader needs to know how busy it was
    tmp = Path(work or tempfile.mkdtemp(prefix="april-load-"))
    db_url = f"sqlite:///{tmp / 'experiments.db'}"
    ids = seed(db_url)
    pinned = (os.cpu_count() or 1) >= 2
    server_core, client_core = (0, 1) if pinned else (None, None)
    hey = hey_binary() if "hey" in generators else None
    if "hey" in generators and hey is None:
        raise RuntimeError("hey not found: run `make loadgen` (or set APRIL_HEY), or pass --generators own")
    srv = ServerProcess.in_folder(tmp, dispatcher=bool(jobs), concurrency=max(jobs, 1), token=None)
    if pinned:  # its threads, and the workers it spawns, inherit the mask
        srv.argv = ["taskset", "-c", str(server_core), *srv.argv]
    assert srv.db_url == db_url
    base = srv.url
    srv.start()
    try:
        if jobs:
            _start_jobs(base, jobs)
        for url in sorted(set(_urls(ids, 0)), key=_route):  # steady state: every table once, imports done
            httpx.get(f"{base}{url}", timeout=120).raise_for_status()
        server_pid = srv.proc.pid if srv.proc else None
        by: dict[str, dict[str, Any]] = {g: {} for g in generators}
        for n in clients:
            for g in generators:
                before, cpu0 = os.getloadavg()[0], _cpu_s(server_pid) if server_pid else 0.0
                if g == "own":
                    old = _pin(client_core)
                    try:
                        f = asyncio.run(_measure(base, n, duration_s, ids, server_pid=server_pid))
                    finally:
                        if old is not None:
                            os.sched_setaffinity(0, old)
                    f["generator"] = OWN
                else:
                    assert hey is not None
                    f = measure_hey(hey, base, _hey_urls(ids), n, duration_s, client_core)
                    f["generator"] = hey_version(hey)
                    used = (_cpu_s(server_pid) - cpu0) if server_pid else None
                    f["server_cpu_ms_per_request"] = (
                        round(1000 * used / max(f["requests"], 1), 2) if used is not None else None
                    )
                f["load_avg_1m_before"], f["load_avg_1m_after"] = (
                    round(before, 2),
                    round(os.getloadavg()[0], 2),
                )
                by[g][str(n)] = f
                log.warning("load %s: %s", g, json.dumps({k: v for k, v in f.items() if k != "routes"}))
        running = httpx.get(f"{base}/api/runs", params={"status": "running", "config": "false"}).json()[
            "count"
        ]
    finally:
        srv.close()
    profile = _profile(tmp, ids, hey, profile_s, server_core, client_core) if profile_s and hey else None
    first = generators[0]
    top = by[first][str(max(clients))]
    return {
        "clients": max(clients), "jobs": jobs, "jobs_running_at_end": running, "duration_s": duration_s,
        "worker_nice": srv.settings.worker_nice, "pinned": {"server_core": server_core, "client_core": client_core},
        "load_avg_at_start": {"1m": round(load_avg[0], 2), "5m": round(load_avg[1], 2), "15m": round(load_avg[2], 2)},
        "load_avg_1m_at_end": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
        **{k: top.get(k) for k in ("requests", "errors", "read_p50_ms", "read_p95_ms", "read_p99_ms")},
        "by_clients": by.get("own", by[first]), "by_generator": by, "profile": profile,
    }  # fmt: skip


def _start_jobs(base: str, jobs: int) -> None:
    job = {"budget": JOB_BUDGET, "explore": {"episodes": 2, "perception_episodes": 1},
           "gp": {"train_iters": 5}, "threads": 1}  # fmt: skip
    for j in range(jobs):
        httpx.post(f"{base}/api/runs", json={**job, "name": f"load job {j}"}, timeout=30).raise_for_status()
    t = time.monotonic()
    while time.monotonic() - t < 120:  # measure while they really execute (past their imports)
        runs = httpx.get(f"{base}/api/runs", params={"status": "running", "config": "false"}).json()
        if runs["count"] >= jobs and all(r["progress"] > 0 for r in runs["data"]):
            break
        time.sleep(0.5)


def _profile(tmp: Path, ids: list[int], hey: Path, seconds: float, server_core: int | None,
             client_core: int | None, clients: int = 50) -> dict[str, Any]:  # fmt: skip
    """py-spy samples a fresh, warmed-up server (every thread, 100 Hz, idle samples left out) while
    hey's ``clients`` read for ``seconds``: the load window only, not the start or the imports. The
    five functions most often on top of a stack (their own time) and the five of the server's own
    (``server/``) that most often appear in one (their cumulative time), each as a share of the samples."""
    from collections import Counter

    out = tmp / "server.pyspy.txt"
    srv = ServerProcess.in_folder(tmp, dispatcher=False, token=None)
    if server_core is not None:
        srv.argv = ["taskset", "-c", str(server_core), *srv.argv]
    srv.start()
    try:
        for url in sorted(set(_urls(ids, 0)), key=_route):
            httpx.get(f"{srv.url}{url}", timeout=120).raise_for_status()
        assert srv.proc is not None
        spy = [
            str(Path(sys.executable).with_name("py-spy")),
            "record",
            "--pid",
            str(srv.proc.pid),
            "--rate",
            "100",
            "--duration",
            str(max(1, round(seconds))),
            "--format",
            "raw",
            "--output",
            str(out),
            "--nonblocking",
        ]
        if client_core is not None:  # the sampler beside the load generator, not on the server's core
            spy = ["taskset", "-c", str(client_core), *spy]
        sampler = subprocess.Popen(spy, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        f = measure_hey(hey, srv.url, _hey_urls(ids), clients, seconds, client_core)
        err = sampler.communicate(timeout=seconds + 60)[1]
    finally:
        srv.stop()
    own: Counter[str] = Counter()
    cumulative: Counter[str] = Counter()
    total = 0
    for line in out.read_text().splitlines() if out.exists() else ():
        stack, _, n = line.rpartition(" ")
        frames = [fr for fr in stack.split(";") if fr and not fr.startswith(("process ", "thread ("))]
        if not frames or not n.isdigit():
            continue
        total += int(n)
        own[frames[-1]] += int(n)
        for fr in set(frames):  # the server's own functions (the event loop's frames are in every stack)
            if "(server/" in fr and not fr.startswith(("<module> (server/__main__", "serve (server/main.py")):
                cumulative[fr] += int(n)
    if not total:
        raise RuntimeError(f"py-spy recorded nothing: {err.strip()[-500:]}")

    def rows(c: Counter[str]) -> list[dict[str, Any]]:
        return [{"function": fr, "samples": k, "share": round(k / total, 3)} for fr, k in c.most_common(5)]

    return {"clients": clients, "seconds": seconds, "requests": f["requests"], "samples": total,
            "sampler": "py-spy record --rate 100 (all threads, idle left out)",
            "top5_by_own_time": rows(own), "top5_by_cumulative_time": rows(cumulative)}  # fmt: skip


def run(quick: bool = False, **kw: Any) -> dict[str, Any]:
    """``april bench load``: 1, 10 and 50 clients for 30 s each with 2 running jobs, through the own
    client and through hey, then 20 s of hey's 50 clients on a server py-spy samples (``--quick``: 3 s
    each, no job, no profile; written to ``load_quick``, never over the real figures)."""
    if quick:
        kw = {"duration_s": 3.0, "jobs": 0, "profile_s": 0.0, **kw}
    kw.setdefault("profile_s", 20.0)
    results_dir = kw.pop("results_dir", None)
    command = kw.pop("command", None) or "april bench load" + (" --quick" if quick else "")
    data = measure(**kw)
    by = data["by_generator"]
    judged = "hey" if "hey" in by else next(iter(by))  # the targets are judged on the external generator
    counts = sorted(by[judged], key=int)
    mid = by[judged]["10"] if "10" in by[judged] else by[judged][counts[0]]
    hi = by[judged][counts[-1]]
    data["targets_judged_on"] = judged
    data["targets"] = {
        "errors == 0": hi["errors"] == 0,
        "read_p95_ms < 200": hi["read_p95_ms"] is not None and hi["read_p95_ms"] < 200,
        f"throughput at {counts[-1]} clients >= at {mid['clients']}": hi["throughput_rps"]
        >= mid["throughput_rps"],
    }
    cols = ["generator", "clients", "requests", "errors", "read_p95_ms", "throughput_rps",
            "server_cpu_ms_per_request", "load_avg_1m_before", "load_avg_1m_after"]  # fmt: skip
    rows = [{**{k: f.get(k) for k in cols}, "generator": g} for g, fs in by.items() for f in fs.values()]
    routes = [{"generator": g, "clients": f["clients"], **{f"{r}_p95_ms": v for r, v in f["route_p95_ms"].items()}}
              for g, fs in by.items() for f in fs.values()]  # fmt: skip
    la = data["load_avg_at_start"]
    pin = data["pinned"]
    names = "; ".join(f"`{g}`: {next(iter(fs.values()))['generator']}" for g, fs in by.items())
    body = (
        f"`python -m server` on a seeded SQLite file (200 finished runs, 100k metric rows), {data['jobs']} run(s) "
        f"executing ({data['jobs_running_at_end']} still running at the end; their workers "
        f"`APRIL_WORKER_NICE={data['worker_nice']}` nicer than the server), loopback HTTP; the server "
        f"pinned to core {pin['server_core']}, the load generator to core {pin['client_core']} (`taskset`). "
        f"Generators — {names}. See `benchmarks/load.py`, `benchmarks/loadgen.py` and docs/reliability.md "
        "(Load) for why the two differ.\n\n"
        f"**Machine load at the start**: 1-minute load average {la['1m']} on {data['cpus']} CPUs (5 min "
        f"{la['5m']}, 15 min {la['15m']}; {data['load_avg_1m_at_end']} at the end); each row has the load "
        "average before and after its count. The machine may be shared: re-run on a quiet one with "
        "`make loadgen && april bench load`.\n\n"
        + markdown_table(rows, cols)
        + "\nhey's `read_p95_ms` is the largest of its four routes' p95 (an upper bound on the p95 over all "
        "requests: each route runs in its own hey process).\n\n### p95 by route (ms)\n\n"
        + markdown_table(
            routes, ["generator", "clients", "list_p95_ms", "run_p95_ms", "metrics_p95_ms", "compare_p95_ms"]
        )  # fmt: skip
    )
    prof = data.get("profile")
    if prof:
        body += (
            f"\n### Where the server's time goes at {prof['clients']} clients (py-spy)\n\n"
            f"hey, {prof['clients']} clients for {prof['seconds']:g} s ({prof['requests']} requests) against the "
            f"same database on a fresh server (no job), sampled by {prof['sampler']}: {prof['samples']} samples. "
            "The five functions most often on top of the stack (their own time):\n\n"
            + markdown_table(prof["top5_by_own_time"], ["function", "samples", "share"])
            + "\nand the five of the server's own code (`server/`) most often anywhere in it (their cumulative "
            "time):\n\n" + markdown_table(prof["top5_by_cumulative_time"], ["function", "samples", "share"])
        )
    body += f"\n## Targets (judged on `{judged}`)\n\n" + markdown_table(
        [{"target": k, "met": "yes" if v else "NO"} for k, v in data["targets"].items()]
    )
    write_results("load_quick" if quick else "load", data, body, title="Load (issues 23, 35)", command=command,
                  results_dir=results_dir)  # fmt: skip
    return data


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.load", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="3 s per client count, no job (load_quick.*)")
    p.add_argument("--duration", type=float, help="seconds per client count (default 30)")
    p.add_argument("--jobs", type=int, help="runs executing meanwhile (default 2)")
    p.add_argument("--clients", type=str, help="comma-separated client counts (default 1,10,50)")
    p.add_argument("--results-dir", type=Path, help="write load.json / .md here (default results/): a trial "
                   "run that leaves the committed figures alone")  # fmt: skip
    p.add_argument(
        "--generators", type=str, help="comma-separated: own, hey (default own,hey; hey: `make loadgen`)"
    )
    p.add_argument(
        "--profile-s",
        type=float,
        help="seconds of hey's 50 clients on a server py-spy samples (default 20; 0: none)",
    )
    a = p.parse_args(argv)
    kw: dict[str, Any] = {"command": " ".join(["python -m benchmarks.load", *(argv or sys.argv[1:])])}
    if a.duration is not None:
        kw["duration_s"] = a.duration
    if a.jobs is not None:
        kw["jobs"] = a.jobs
    if a.clients:
        kw["clients"] = tuple(int(c) for c in a.clients.split(","))
    if a.results_dir is not None:
        kw["results_dir"] = a.results_dir
    if a.generators:
        kw["generators"] = tuple(g.strip() for g in a.generators.split(","))
    if a.profile_s is not None:
        kw["profile_s"] = a.profile_s
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    data = run(quick=a.quick, **kw)
    print(json.dumps({k: v for k, v in data.items() if k != "by_clients"}, indent=2))  # noqa: T201


if __name__ == "__main__":
    main()
