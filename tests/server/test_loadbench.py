"""The load benchmark itself (issue 23): its figures and keys, on a tiny run (1 s per client count)."""

from __future__ import annotations

import json
from pathlib import Path

from server.loadbench import run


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
