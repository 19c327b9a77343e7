"""The load benchmark itself (issue 23): its figures and keys, on a tiny run (1 s per client count)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx

from benchmarks.load import _Connection, run
from benchmarks.loadgen import hey_binary
from tests.support.server import Live


def test_load_bench_writes_the_figures_the_issue_names(tmp_path: Path) -> None:
    """Both generators where hey is built (`make loadgen`; the suite does not build it), each count's
    issue-35 keys, and the profile's top five."""
    gens = ("own", "hey") if hey_binary() else ("own",)
    data = run(clients=(1, 4), jobs=0, duration_s=1.0, work=tmp_path / "work", results_dir=tmp_path,
               generators=gens, profile_s=2.0 if "hey" in gens else 0.0)  # fmt: skip
    written = json.loads((tmp_path / "load.json").read_text())
    for d in (data, written):
        assert d["clients"] == 4 and d["jobs"] == 0 and d["duration_s"] == 1.0
        for key in ("requests", "errors", "read_p50_ms", "read_p95_ms", "read_p99_ms"):
            assert key in d, key
        assert set(d["by_clients"]) == {"1", "4"}
        assert {"throughput_rps", "read_p95_ms", "errors"} <= set(d["by_clients"]["4"])
        assert set(d["by_clients"]["4"]["route_p95_ms"]) == {"list", "run", "metrics", "compare"}
        assert d["load_avg_at_start"]["1m"] >= 0 and d["by_clients"]["1"]["load_avg_1m_at_start"] >= 0
        assert d["by_clients"]["4"]["server_cpu_ms_per_request"] > 0
        assert d["worker_nice"] == 10  # APRIL_WORKER_NICE's default: the workers' priority is recorded
        assert set(d["by_generator"]) == set(gens)
        for g in gens:
            for n in ("1", "4"):
                f = d["by_generator"][g][n]
                for key in ("generator", "throughput_rps", "read_p95_ms", "errors", "server_cpu_ms_per_request",
                            "load_avg_1m_before", "load_avg_1m_after"):  # fmt: skip
                    assert f.get(key) is not None, (g, n, key)
                assert f["errors"] == 0 and f["requests"] > 0, (g, n, f)
        if "hey" in gens:
            assert d["by_generator"]["hey"]["4"]["generator"].startswith("hey v0.1.5")
            prof = d["profile"]
            assert len(prof["top5_by_own_time"]) == 5 and len(prof["top5_by_cumulative_time"]) == 5
            assert prof["samples"] > 50 and 0 < prof["top5_by_own_time"][0]["share"] <= 1
    assert data["errors"] == 0 and data["requests"] > 10, data
    assert data["read_p50_ms"] <= data["read_p95_ms"] <= data["read_p99_ms"]
    md = (tmp_path / "load.md").read_text()
    assert "| clients |" in md and "load average" in md
    if "hey" in gens:
        assert "(py-spy)" in md and "hey v0.1.5" in md


def test_the_load_generators_connection_reads_what_httpx_reads(live: Live) -> None:
    """benchmarks.load's minimal HTTP/1.1 client: the same status and body as httpx, several requests
    on one kept-alive connection, a 404 seen as a 404."""
    live.client.post("/api/runs", json={"name": "r"}).raise_for_status()
    host, _, port = live.url.removeprefix("http://").partition(":")

    async def read() -> list[tuple[int, bytes]]:
        conn = _Connection(host, int(port))
        try:
            return [
                await conn.get(p) for p in ("/api/runs?limit=5", "/api/health", "/api/runs/999", "/api/runs")
            ]
        finally:
            await conn.close()

    got = asyncio.run(read())
    want = [live.client.get(p) for p in ("/api/runs?limit=5", "/api/health", "/api/runs/999", "/api/runs")]
    assert [s for s, _ in got] == [r.status_code for r in want] == [200, 200, 404, 200]
    assert [json.loads(b) for _, b in got] == [r.json() for r in want]


def test_a_burst_of_more_clients_than_threads_and_connections_is_answered(live: Live) -> None:
    """200 requests at once (more than the 4 route threads and the 20 pooled connections): each sync
    route's session holds a connection until FastAPI serialises its response in the same pool, so a
    capped connection pool deadlocked here and every request timed out."""
    run_id = live.client.post("/api/runs", json={"name": "r"}).json()["id"]

    async def burst() -> list[int]:
        clients = [httpx.AsyncClient(base_url=live.url, timeout=20) for _ in range(200)]
        try:
            paths = ["/api/health", "/api/runs", f"/api/runs/{run_id}", f"/api/runs/{run_id}/metrics"]
            rs = await asyncio.gather(*[c.get(paths[i % 4]) for i, c in enumerate(clients)])
            return [r.status_code for r in rs]
        finally:
            await asyncio.gather(*[c.aclose() for c in clients])

    assert asyncio.run(burst()) == [200] * 200
