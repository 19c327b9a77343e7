"""An external load generator beside the load benchmark's own client: ``hey`` (rakyll/hey, Go).

``make loadgen`` builds it into ``.tools/bin/hey`` (``go install`` through the Go module proxy,
pinned to :data:`HEY_MODULE`); ``APRIL_HEY`` names another binary. hey requests one URL per
process, so the benchmark's four read routes (runs list, one run, its metrics, a compare table) are
four hey processes side by side, the N clients split between them (10 → 3, 3, 2, 2); below four
clients the four routes run one after the other, a quarter of the time each, so there are never
more than N requests in flight. hey prints each process's latency percentiles, status codes and
transport errors; the p95 over all requests is bounded by the routes' (the largest route p95 is
an upper bound on it, the smallest a lower one), and the benchmark reports the upper bound.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
HEY_MODULE = "github.com/rakyll/hey@v0.1.5"
ROUTES = ("list", "run", "metrics", "compare")


def hey_binary() -> Path | None:
    """``$APRIL_HEY``, else ``.tools/bin/hey`` (``make loadgen``), else ``hey`` on the PATH."""
    for candidate in (os.environ.get("APRIL_HEY"), REPO_ROOT / ".tools" / "bin" / "hey", shutil.which("hey")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return Path(candidate)
    return None


def hey_version(binary: Path) -> str:
    """'hey v0.1.5 (go1.26.8)' from the binary's build info (hey has no --version)."""
    try:
        info = subprocess.run(
            ["go", "version", "-m", str(binary)], capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return "hey (version unknown)"
    mod = re.search(r"^\s*mod\s+(\S+)\s+(\S+)", info, re.MULTILINE)
    go = re.search(r":\s*(go[\d.]+)", info)
    return (
        f"hey {mod.group(2) if mod else '?'} ({mod.group(1) if mod else '?'}, {go.group(1) if go else '?'})"
    )


def parse_summary(text: str) -> dict[str, Any]:
    """A hey summary's figures: requests (responses), non-200 responses, transport errors, p50/p95/p99
    (ms), requests/s."""
    status = {int(c): int(n) for c, n in re.findall(r"\[(\d{3})\]\s+(\d+) responses", text)}
    errors = 0
    if "Error distribution:" in text:
        errors = sum(
            int(n) for n in re.findall(r"^\s*\[(\d+)\]\s", text.split("Error distribution:", 1)[1], re.M)
        )

    def pct(q: int) -> float | None:
        m = re.search(rf"^\s*{q}%+ in ([\d.]+) secs", text, re.MULTILINE)
        return round(float(m.group(1)) * 1000, 2) if m else None

    rps = re.search(r"Requests/sec:\s+([\d.]+)", text)
    return {
        "responses": sum(status.values()), "non_200": sum(n for c, n in status.items() if c != 200),
        "transport_errors": errors, "p50_ms": pct(50), "p95_ms": pct(95), "p99_ms": pct(99),
        "rps": float(rps.group(1)) if rps else 0.0,
    }  # fmt: skip


def split_clients(clients: int) -> list[int]:
    """N clients over the four routes: as even as can be (10 → [3, 3, 2, 2])."""
    return [clients // 4 + (1 if i < clients % 4 else 0) for i in range(4)]


def _hey(binary: Path, url: str, clients: int, seconds: float, core: int | None) -> subprocess.Popen[str]:
    argv = [str(binary), "-z", f"{seconds:g}s", "-c", str(clients), "-t", "30", url]
    if core is not None:
        argv = ["taskset", "-c", str(core), *argv]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def measure_hey(
    binary: Path, base: str, urls: dict[str, str], clients: int, duration_s: float, core: int | None
) -> dict[str, Any]:
    """One client count through hey: the four routes' summaries and their totals (module doc)."""
    per: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    if clients >= 4:
        procs = {
            r: _hey(binary, base + urls[r], c, duration_s, core)
            for r, c in zip(ROUTES, split_clients(clients), strict=True)
        }
        for r, p in procs.items():
            per[r] = parse_summary(p.communicate(timeout=duration_s + 120)[0])
    else:
        for r in ROUTES:
            p = _hey(binary, base + urls[r], clients, duration_s / 4, core)
            per[r] = parse_summary(p.communicate(timeout=duration_s + 120)[0])
    wall = time.perf_counter() - t0
    requests = sum(f["responses"] + f["transport_errors"] for f in per.values())
    p95s = [f["p95_ms"] for f in per.values() if f["p95_ms"] is not None]
    return {
        "clients": clients, "duration_s": round(wall, 2), "requests": requests,
        "errors": sum(f["non_200"] + f["transport_errors"] for f in per.values()),
        "read_p95_ms": max(p95s) if p95s else None, "read_p95_ms_lower_bound": min(p95s) if p95s else None,
        "throughput_rps": round(sum(f["responses"] for f in per.values()) / wall, 1),
        "route_p95_ms": {r: f["p95_ms"] for r, f in per.items()},
        "route_clients": dict(zip(ROUTES, split_clients(clients), strict=True)) if clients >= 4 else
        {r: clients for r in ROUTES},
        "routes": per,
    }  # fmt: skip
