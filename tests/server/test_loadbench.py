"""The load benchmark itself (issue 23): its figures and keys, on a tiny run (1 s per client count)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx

from benchmarks.load import run
from tests.support.server import Live


def test_load_bench_writes_the_figures_the_issue_names(tmp_path: Path) -> None:
    data = run(clients=(1, 4), jobs=0, duration_s=1.0, work=tmp_path / "work", results_dir=tmp_path)
    written = json.loads((tmp_path / "load.json").read_text())
    for d in (data, written):
        assert d["clients"] == 4 and d["jobs"] == 0 and d["duration_s"] == 1.0
        for key in ("requests", "errors", "read_p50_ms", "read_p95_ms", "read_p99_ms"):
            assert key in d, key
        assert set(d["by_clients"]) == {"1", "4"}
        assert {"throughput_rps", "read_p95_ms", "errors"} <= set(d["by_clients"]["4"])
    assert data["errors"] == 0 and data["requests"] > 10, data
    assert data["read_p50_ms"] <= data["read_p95_ms"] <= data["read_p99_ms"]
    assert "| clients |" in (tmp_path / "load.md").read_text()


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
