"""The README's pictures from a real database: the Runs page (and optionally a group's Compare page) in
headless Chromium, served by the real dashboard over that database (issue 22).

    .venv/bin/python scripts/screenshot.py --db experiments.db --artifacts artifacts
    .venv/bin/python scripts/screenshot.py --db experiments.db --artifacts artifacts \\
        --compare reproduce-table2 --out docs/dashboard.png --compare-out docs/compare.png

The dashboard (``server.main.create_app`` in a thread of this process, :class:`benchmarks.process.
ThreadServer`) is started on a free loopback port over ``--db`` and ``--artifacts``, with the job
dispatcher off (queued runs stay queued, runs left ``running`` are not re-queued or interrupted) and the
3-D viewer off; the built page is ``web/dist`` (``make web``). The database is opened as the server
opens it: the schema is made or migrated when it is older than this server's (a current file is left
as it is), and the server takes the file's lock (``<db>.lock``), so no other dashboard may serve that
file while the script runs (stop ``april serve`` first; the script says so and exits 1 otherwise).
Only GET requests reach it. Before and after, the script counts the rows of every table and digests
the runs' ids, statuses and progress; it exits 1 if anything changed.

The page is Debian's Chromium (``/usr/bin/chromium``, never a downloaded browser) through Playwright,
at 1280×800 by default. The Runs page is shot once its table has loaded (the page sets
``data-ready`` and marks ``april:runs-drawn`` after laying it out; the page has a CSP, so the waits
are functions); the Compare page once its table has rows and its learning-curve chart has drawn.
"""

from __future__ import annotations

import argparse
import hashlib
import sqlite3
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

WAIT_MS = 30_000


def fingerprint(db: Path) -> dict[str, Any]:
    """Row counts of every table and a digest of the runs' (id, status, progress), read-only."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        tables = [
            r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")
        ]
        counts = {t: con.execute(f'SELECT COUNT(*) FROM "{t}"').fetchone()[0] for t in tables}
        digest = hashlib.sha256()
        if "run" in tables:
            cols = {r[1] for r in con.execute('PRAGMA table_info("run")')}
            picked = [c for c in ("id", "status", "progress", "finished_at") if c in cols]
            for row in con.execute(f"SELECT {', '.join(picked)} FROM run ORDER BY id"):
                digest.update(repr(row).encode())
        return {"counts": counts, "runs": digest.hexdigest()}
    finally:
        con.close()


def _wait_runs(page: Any) -> int:
    """Wait until the Runs table has loaded and been laid out; the number of runs it shows."""
    page.wait_for_function(
        "() => { const r = document.querySelector('[data-ready=\"1\"]');"
        " return !!r && performance.getEntriesByName('april:runs-drawn').length > 0; }",
        timeout=WAIT_MS,
    )
    error = [t.strip() for t in page.locator(".error").all_inner_texts() if t.strip()]
    if error:
        raise RuntimeError(f"the Runs page shows an error: {' | '.join(error)}")
    return int(page.evaluate("() => performance.getEntriesByName('april:runs-drawn').at(-1).detail.rows"))


def _wait_compare(page: Any) -> int:
    """Wait until the Compare table has rows and the learning-curve chart has drawn; the row count."""
    # the table is drawn once, with its rows or a line that says there are none (or the error shows)
    page.wait_for_function(
        "() => ['table.compare tbody', '.compare-error']"
        ".some((q) => (document.querySelector(q)?.textContent ?? '').trim() !== '')",
        timeout=WAIT_MS,
    )
    if page.locator("table.compare tbody tr[data-row]").count() == 0:
        shown = " | ".join(
            t.strip() for t in page.locator("table.compare tbody, .compare-error").all_inner_texts()
        )
        raise RuntimeError(f"the Compare page has no rows: {shown!r}")
    # the curves load after the table (one metric request per run): wait until the chart has its
    # points, or the page says there is nothing to draw or what failed
    page.wait_for_function(
        "() => !!document.querySelector('[data-curve-points]') || !!document.querySelector('.curve-chart .empty')"
        " || (document.querySelector('.curves-error')?.textContent ?? '').trim() !== ''",
        timeout=WAIT_MS,
    )
    page.wait_for_timeout(300)  # the frame after the last draw
    error = [t.strip() for t in page.locator(".compare-error, .curves-error").all_inner_texts() if t.strip()]
    if error:
        raise RuntimeError(f"the Compare page shows an error: {' | '.join(error)}")
    return page.locator("table.compare tbody tr[data-row]").count()


def shoot(
    db: Path,
    artifacts: Path,
    out: Path,
    *,
    compare: str | None = None,
    compare_out: Path | None = None,
    width: int = 1280,
    height: int = 800,
    full_page_compare: bool = True,
) -> dict[str, Any]:
    """Serve ``db`` and write the shots; what was shot (paths, runs shown, compare rows)."""
    from playwright.sync_api import sync_playwright

    from benchmarks.process import ThreadServer, free_port
    from benchmarks.web import launch_chromium
    from server.settings import WEB_DIST, Settings

    if not db.is_file():
        raise SystemExit(f"error: {db} is not a file (the SQLite experiments database)")
    if not (WEB_DIST / "index.html").is_file():
        raise SystemExit(f"error: the web UI is not built ({WEB_DIST}/index.html is missing): run `make web`")
    settings = Settings(
        database_url=f"sqlite:///{db.resolve()}",
        artifacts_dir=artifacts.resolve(),
        port=free_port(),
        viewer=False,
        dispatcher=False,
        web_dist=WEB_DIST,
        token=None,
    )
    before = fingerprint(db)
    result: dict[str, Any] = {}
    try:
        server = ThreadServer(settings)
    except Exception as e:  # LockHeld: another server has the file
        raise SystemExit(f"error: {e}") from e
    with server as live, sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            ctx = browser.new_context(viewport={"width": width, "height": height})
            page = ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{live.url}/#/runs")
            result["runs_shown"] = _wait_runs(page)
            page.mouse.move(0, 0)  # no hover highlight in the picture
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            result["runs_png"] = str(out)
            if compare:
                target = compare_out or out.with_name("compare.png")
                page.goto(f"{live.url}/#/compare?group={quote(compare)}")
                result["compare_rows"] = _wait_compare(page)
                page.mouse.move(0, 0)
                target.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(target), full_page=full_page_compare)
                result["compare_png"] = str(target)
            if errors:
                raise RuntimeError(f"uncaught errors in the page: {errors}")
            ctx.close()
        finally:
            browser.close()
    after = fingerprint(db)
    if after != before:
        raise SystemExit(f"error: the database changed while being shot: {before} -> {after}")
    result["runs_in_db"] = before["counts"].get("run", 0)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument(
        "--db", type=Path, required=True, help="the SQLite experiments database (e.g. experiments.db)"
    )
    ap.add_argument("--artifacts", type=Path, required=True, help="its artifacts folder (e.g. artifacts/)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "dashboard.png", help="the Runs page PNG")
    ap.add_argument("--compare", metavar="GROUP", help="also shoot the Compare page of this group")
    ap.add_argument(
        "--compare-out",
        type=Path,
        default=None,
        help="the Compare page PNG (default: compare.png beside --out)",
    )
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=800)
    ap.add_argument(
        "--viewport-compare", action="store_true", help="shoot only the Compare page's first screen"
    )
    args = ap.parse_args(argv)
    from playwright.sync_api import Error as PlaywrightError

    t = time.perf_counter()
    try:
        result = shoot(args.db, args.artifacts, args.out, compare=args.compare, compare_out=args.compare_out,
                       width=args.width, height=args.height, full_page_compare=not args.viewport_compare)  # fmt: skip
    except (RuntimeError, PlaywrightError) as e:  # a page that shows an error or never loads
        print(f"error: {e}", file=sys.stderr)  # noqa: T201
        return 1
    shown = (
        f"{result['runs_png']}: {result['runs_shown']} runs shown of {result['runs_in_db']} in the database"
    )
    print(shown)  # noqa: T201
    if "compare_png" in result:
        print(f"{result['compare_png']}: {result['compare_rows']} compare rows of group {args.compare}")  # noqa: T201
    print(f"database unchanged; {time.perf_counter() - t:.1f} s")  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())
