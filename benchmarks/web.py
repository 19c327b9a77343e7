"""`april bench web`: the dashboard measured in headless Chromium against a real server.

Two figures of issue 7 ("Quality"):

- ``load_500_runs_ms``: a fresh page load (new browser context, cold cache) of the Runs page with
  500 runs in the database, from navigation start to the frame after the table was laid out with
  all 500 runs loaded and sorted (the page's ``april:runs-drawn`` performance mark); the median
  over several loads. The table is virtualised: the rows near the viewport are in the DOM.
- Responsiveness while 2 runs stream: two runs write metrics and progress through the real ingest
  path (:class:`server.jobs.sink.DBSink`, the worker's sink) while one Run page and one Runs page
  are open; the Run page records its frame gaps (``requestAnimationFrame``), long tasks
  (PerformanceObserver) and the delay of a click on a control, and how many streamed points reached
  its charts.

The server is a real ``uvicorn`` subprocess over a SQLite file in a temporary folder, with the job
dispatcher off (the seeded runs are rows, not jobs): :class:`benchmarks.process.ServerProcess`.
:func:`launch_chromium` is also what the browser tests (``tests/web``) use.
"""

from __future__ import annotations

import logging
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
from april.results import REPO_ROOT, markdown_table, write_results
from benchmarks.process import ServerProcess

log = logging.getLogger(__name__)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
WEB_DIST = REPO_ROOT / "web" / "dist"


def launch_chromium(playwright: Any, webgl: bool = False) -> Any:
    """Debian's Chromium through Playwright (never a downloaded browser)."""
    if not Path(CHROMIUM).exists():
        raise RuntimeError(f"{CHROMIUM} is missing: apt-get install -y chromium")
    args = CHROMIUM_ARGS + (["--use-angle=swiftshader", "--enable-unsafe-swiftshader"] if webgl else [])
    return playwright.chromium.launch(executable_path=CHROMIUM, args=args, headless=True)


# --- seeding ----------------------------------------------------------------------------------
def seed_runs(db_url: str, count: int, seed: int = 0) -> list[int]:
    """Store ``count`` runs of varied configs and states (most succeeded with final metrics)."""
    from server.models import RunStatus
    from server.store import crud
    from server.store.db import init_db, make_engine, write_session

    rng = random.Random(seed)
    engine = make_engine(db_url)
    init_db(engine)
    ids: list[int] = []
    settings = [
        ("reach", "gt", 6, 6, 1.0), ("reach", "perceived", 6, 6, 1.0), ("reach", "perceived", 6, 6, 0.5),
        ("reach", "perceived", 6, 0, 0.0), ("reach_obstacle", "gt+perceived", 6, 0, 0.0),
        ("reach_obstacle", "perceived", 8, 6, 1.0),
    ]  # fmt: skip
    with write_session(engine) as session:
        for i in range(count):
            env, inp, n, m, w = settings[i % len(settings)]
            cfg = RunConfig.model_validate(
                {
                    "name": f"bench-{i}",
                    "group": f"sweep-{i // 50}",
                    "seed": i % 5,
                    "input": inp,
                    "env": {"name": env},
                    "perception": {"n": n, "m": m, "omega": w},
                    # m < n or ω = 0 learns from the simulator: a config that says so (refused otherwise)
                    "budget": {"sim_per_iter": 8, "max_sim_episodes": 400},
                }
            )
            run = crud.create_run(session, cfg=cfg)
            ids.append(int(run.id or 0))
            roll = rng.random()
            if roll < 0.8:
                final = {
                    "final/avg_len": rng.uniform(3, 40),
                    "final/success": rng.random(),
                    "final/std_len": 2.0,
                }
                crud.set_status(session, run_id=run.id or 0, status=RunStatus.succeeded, final=final)
            elif roll < 0.9:
                crud.set_status(session, run_id=run.id or 0, status=RunStatus.failed, error="RuntimeError: x")
    engine.dispose()
    return ids


def start_running(db_url: str, run_ids: list[int]) -> None:
    """Mark runs ``running`` (the dispatcher is off: the streams below play their workers)."""
    from server.models import RunStatus
    from server.store import crud
    from server.store.db import make_engine, write_session

    engine = make_engine(db_url)
    with write_session(engine) as session:
        for rid in run_ids:
            crud.set_status(session, run_id=rid, status=RunStatus.running)
    engine.dispose()


def stream(db_url: str, folder: Path, run_id: int, seconds: float, steps_per_s: float, stop: threading.Event,
           out: dict[str, int]) -> None:  # fmt: skip
    """Write 12 metric keys and a progress report per step through the worker's DBSink."""
    from server.jobs.sink import DBSink
    from server.store.db import make_engine

    engine = make_engine(db_url)
    sink = DBSink(engine, run_id, folder / str(run_id))
    keys = ["rl/loss", "rl/loss_value", "rl/loss_policy", "rl/entropy", "rl/grad_norm", "rl/log_std",
            "rl/imagined_len", "rl/imagined_success", "gp/rmse_m", "perception/loss", "eval/avg_len",
            "eval/success"]  # fmt: skip
    step, t0 = 0, time.monotonic()
    while not stop.is_set() and time.monotonic() - t0 < seconds:
        for j, k in enumerate(keys):
            sink.metric(k, 1.0 / (1 + step) + 0.01 * j, step)
        sink.progress("update", min(step / (seconds * steps_per_s), 1.0), f"step {step}")
        step += 1
        time.sleep(max(0.0, t0 + step / steps_per_s - time.monotonic()))
    sink.close()
    out["points"] = out.get("points", 0) + step * len(keys)
    engine.dispose()


# --- browser measurements ---------------------------------------------------------------------
def measure_load(browser: Any, url: str, ids: list[int], loads: int) -> list[float]:
    """Milliseconds from navigation start to the `april:runs-drawn` mark, one fresh context each.

    The table is virtualised (only rows near the viewport are in the DOM), so the mark says how many
    runs the page holds; the first load also scrolls to the bottom and checks the oldest run is drawn.
    """
    out: list[float] = []
    for i in range(loads):
        ctx = browser.new_context(viewport={"width": 1280, "height": 800})
        page = ctx.new_page()
        page.goto(f"{url}/#/runs")
        page.wait_for_function("performance.getEntriesByName('april:runs-drawn').length > 0", timeout=30_000)
        mark = page.evaluate(
            "(() => { const m = performance.getEntriesByName('april:runs-drawn')[0];"
            " return {t: m.startTime, held: m.detail.rows,"
            " drawn: document.querySelectorAll('table.runs tbody tr.run').length}; })()"
        )
        if mark["held"] != len(ids) or mark["drawn"] < 10:
            raise RuntimeError(f"the Runs page holds {mark['held']} runs and drew {mark['drawn']} rows; "
                               f"expected {len(ids)} held and a screenful drawn")  # fmt: skip
        if i == 0:
            page.eval_on_selector(".runs-page .table-wrap", "w => { w.scrollTop = w.scrollHeight; }")
            page.wait_for_selector(f'tr.run[data-id="{min(ids)}"]', timeout=10_000)
        out.append(float(mark["t"]))
        ctx.close()
    return out


PROBE = """
(() => {
  const w = window; w.__gaps = []; w.__long = []; let last = performance.now();
  const tick = (t) => { w.__gaps.push(t - last); last = t; if (!w.__stop) requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  new PerformanceObserver((l) => { for (const e of l.getEntries()) w.__long.push(e.duration); })
    .observe({ type: "longtask", buffered: false });
})()
"""


def measure_streaming(browser: Any, srv: ServerProcess, ids: list[int], seconds: float) -> dict[str, Any]:
    """Open a Run page and the Runs page, stream 2 runs, read the Run page's frame/long-task probe."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    runs_page = ctx.new_page()
    runs_page.goto(f"{srv.url}/#/runs")
    runs_page.wait_for_function("performance.getEntriesByName('april:runs-drawn').length > 0")
    page = ctx.new_page()
    page.goto(f"{srv.url}/#/runs/{ids[0]}")
    page.wait_for_selector("main .run-page .facts")
    page.evaluate(PROBE)
    stop, counts = threading.Event(), [dict[str, int](), dict[str, int]()]
    threads = [
        threading.Thread(target=stream, args=(srv.db_url, srv.artifacts, rid, seconds, 20.0, stop, c))
        for rid, c in zip(ids, counts, strict=True)
    ]
    for t in threads:
        t.start()
    delays: list[float] = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:  # a user pokes a control: input → handler delay in the page
        time.sleep(0.5)
        d = page.evaluate(
            "new Promise((res) => { const el = document.querySelector('.key-filter'); const t0 = performance.now();"
            " el.addEventListener('focus', () => res(performance.now() - t0), {once: true});"
            " setTimeout(() => el.focus(), 0); })"
        )
        delays.append(float(d) if d is not None else 0.0)
        page.evaluate("document.activeElement && document.activeElement.blur()")
    stop.set()
    for t in threads:
        t.join()
    time.sleep(1.5)  # let the last events arrive and draw
    probe = page.evaluate(
        "(() => { window.__stop = true; const g = window.__gaps.slice(1).sort((a,b)=>a-b);"
        " return {gaps: g, long: window.__long, points: Number(document.querySelector('#app > .page-host')"
        ".dataset.points || 0), charts: document.querySelectorAll('figure.chart').length}; })()"
    )
    runs_row = runs_page.evaluate(
        f"document.querySelector('tr[data-id=\"{ids[1]}\"] .progress')?.getAttribute('aria-valuenow')"
    )
    ctx.close()
    gaps = probe["gaps"] or [0.0]
    written = counts[0].get("points", 0)
    return {
        "streaming_runs": len(ids),
        "streaming_seconds": seconds,
        "streaming_points_written": sum(c.get("points", 0) for c in counts),
        "streaming_points_written_shown_run": written,
        "streaming_points_in_charts": probe["points"],
        "streaming_charts": probe["charts"],
        "streaming_frame_gap_p50_ms": statistics.median(gaps),
        "streaming_frame_gap_p95_ms": gaps[int(0.95 * (len(gaps) - 1))],
        "streaming_frame_gap_max_ms": gaps[-1],
        "streaming_long_tasks": len(probe["long"]),
        "streaming_long_task_max_ms": max(probe["long"], default=0.0),
        "streaming_input_delay_max_ms": max(delays, default=0.0),
        "streaming_runs_page_progress_pct": None if runs_row is None else int(runs_row),
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Seed 500 runs, measure the Runs page load, then responsiveness while 2 runs stream."""
    from playwright.sync_api import sync_playwright

    rows, loads, seconds = 500, (3 if quick else 10), (4.0 if quick else 10.0)
    load_avg = os.getloadavg()[0]  # the machine is shared: say how busy it was
    with tempfile.TemporaryDirectory(prefix="april-webbench-") as tmp:
        folder = Path(tmp)
        db_url = f"sqlite:///{folder / 'experiments.db'}"
        ids = seed_runs(db_url, rows)
        if not (WEB_DIST / "index.html").is_file():
            raise RuntimeError(f"{WEB_DIST}/index.html is missing: build the web UI first (make web)")
        with (
            ServerProcess.in_folder(folder, dispatcher=False, web_dist=WEB_DIST) as srv,
            sync_playwright() as p,
        ):
            assert srv.db_url == db_url
            browser = launch_chromium(p)
            times = measure_load(browser, srv.url, ids, loads)
            list_url = f"{srv.url}/api/runs?sort=id&order=desc&limit={rows}"
            list_bytes = len(httpx.get(f"{list_url}&config=false", timeout=30).content)  # the page's list
            list_bytes_config = len(httpx.get(list_url, timeout=30).content)
            streaming_ids = [ids[-1], ids[-2]]
            start_running(db_url, streaming_ids)
            streaming = measure_streaming(browser, srv, streaming_ids, seconds)
            browser.close()
    times_sorted = sorted(times)
    data: dict[str, Any] = {
        "load_500_runs_ms": statistics.median(times),
        "load_500_runs_ms_p95": times_sorted[int(0.95 * (len(times) - 1))],
        "load_500_runs_ms_max": times_sorted[-1],
        "load_500_runs_ms_all": [round(t, 1) for t in times],
        "load_target_ms": 1000,
        "loads": loads,
        "browser": f"{CHROMIUM} (headless), 1280x800",
        "machine_load_avg_1m": round(load_avg, 2),
        "list_500_runs_bytes": list_bytes,
        "list_500_runs_bytes_with_config": list_bytes_config,
        **streaming,
    }
    ok = "met" if data["load_500_runs_ms"] < 1000 else f"MISSED by {data['load_500_runs_ms'] - 1000:.0f} ms"
    table = [
        {"figure": "load_500_runs_ms (median)", "value": data["load_500_runs_ms"], "target": "< 1000", "status": ok},
        {"figure": "load p95 / max (ms)", "value": f"{data['load_500_runs_ms_p95']:.0f} / {data['load_500_runs_ms_max']:.0f}"},
        {"figure": "the page's 500-run list, config=false / with configs (KiB)",
         "value": f"{list_bytes / 1024:.0f} / {list_bytes_config / 1024:.0f}"},
        {"figure": "frame gap p50 / p95 / max while 2 runs stream (ms)",
         "value": f"{data['streaming_frame_gap_p50_ms']:.0f} / {data['streaming_frame_gap_p95_ms']:.0f} / "
                  f"{data['streaming_frame_gap_max_ms']:.0f}"},
        {"figure": "long tasks (count, max ms)",
         "value": f"{data['streaming_long_tasks']}, {data['streaming_long_task_max_ms']:.0f}"},
        {"figure": "input delay max (ms)", "value": data["streaming_input_delay_max_ms"]},
        {"figure": "points in the Run page's charts / written for that run",
         "value": f"{data['streaming_points_in_charts']} / {data['streaming_points_written_shown_run']}"},
    ]  # fmt: skip
    body = (
        f"{rows} runs in a real SQLite database behind a real `april serve` subprocess (dispatcher off); "
        f"headless Debian Chromium, a fresh browser context (cold cache) per load, {loads} loads.\n"
        f"Streaming: 2 runs write 12 metric keys and a progress report 20 times a second each through "
        f"the worker's DBSink for {seconds:.0f} s while one Run page and the Runs page are open.\n"
        f"Machine load average (1 min) at the start: {load_avg:.1f} on {os.cpu_count()} cores.\n\n"
        + markdown_table(table)
    )
    # --quick (3 loads, 4 s of streaming) is a smoke run of the benchmark: it never replaces results/web
    write_results("web_quick" if quick else "web", data, body, title="Web dashboard (issue 7)")
    log.info("web bench: %s", data)
    print(body)  # noqa: T201 - the benchmark's table, printed as the CLI promises
    return data
