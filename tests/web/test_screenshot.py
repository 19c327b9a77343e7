"""``scripts/screenshot.py`` on a small real database (issue 22): the README's pictures come from a real
database, served by the real dashboard, shot in Chromium, and the database is left as it was.

The database is made here: one tiny ``input=gt`` run finished by a real dashboard (dispatcher and
worker on), then one run queued with the dispatcher off. The script, run as the lead runs it (a
subprocess), must write a 1280×800 Runs page and a Compare page of the group, leave the run count and
the statuses as they were, and leave the queued run queued (its dashboard runs no jobs).
"""

from __future__ import annotations

import sqlite3
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from april.results import REPO_ROOT
from tests.support.server import TINY, ThreadServer, free_port

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

GROUP = "shot-test"


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; fails on anything that is not a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def runs(db: Path) -> list[tuple[int, str]]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute("SELECT id, status FROM run ORDER BY id").fetchall()
    finally:
        con.close()


def make_db(folder: Path) -> tuple[Path, Path]:
    """experiments.db with one succeeded tiny gt run and one queued run, and its artifacts folder."""
    from server.settings import Settings

    db, arts = folder / "experiments.db", folder / "artifacts"
    base: dict[str, Any] = {"database_url": f"sqlite:///{db}", "artifacts_dir": arts, "viewer": False,
                            "web_dist": folder / "no-web", "poll_s": 0.1}  # fmt: skip
    body = {**TINY, "input": "gt", "group": GROUP}
    with ThreadServer(Settings(**base, port=free_port())) as live:
        r = live.client.post("/api/runs", json={**body, "name": "shot gt"})
        assert r.status_code == 201, r.text
        live.wait_status(r.json()["id"], {"succeeded"}, timeout=180)
    with ThreadServer(Settings(**base, port=free_port(), dispatcher=False)) as live:
        r = live.client.post("/api/runs", json={**body, "name": "shot queued", "seed": 1})
        assert r.status_code == 201, r.text
    return db, arts


def test_screenshot_script_shoots_a_real_database_and_leaves_it_unchanged(
    web_dist: Path, tmp_path: Path
) -> None:
    db, arts = make_db(tmp_path / "data")
    before = runs(db)
    assert [s for _, s in before] == ["succeeded", "queued"]
    out, cmp_out = tmp_path / "shots" / "dashboard.png", tmp_path / "shots" / "compare.png"
    cmd = [sys.executable, str(REPO_ROOT / "scripts" / "screenshot.py"), "--db", str(db), "--artifacts", str(arts),
           "--out", str(out), "--compare", GROUP, "--compare-out", str(cmp_out)]  # fmt: skip
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{out}: 2 runs shown of 2 in the database" in done.stdout, done.stdout
    assert f"{cmp_out}: 1 compare rows of group {GROUP}" in done.stdout, done.stdout
    assert png_size(out) == (1280, 800) and out.stat().st_size > 10_000
    width, height = png_size(cmp_out)
    assert width == 1280 and height >= 800 and cmp_out.stat().st_size > 10_000
    assert runs(db) == before, "the screenshot changed the runs (the queued one must stay queued)"
    # a group with no succeeded runs: one clear error line, not a blank picture or a traceback
    cmd[cmd.index(GROUP)] = "no-such-group"
    cmd[cmd.index(str(cmp_out))] = str(tmp_path / "none.png")
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "the Compare page has no rows" in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "none.png").exists()


def test_screenshot_script_refuses_a_database_another_server_holds(web_dist: Path, tmp_path: Path) -> None:
    from server.settings import Settings

    db = tmp_path / "experiments.db"
    settings = Settings(database_url=f"sqlite:///{db}", artifacts_dir=tmp_path / "artifacts", port=free_port(),
                        viewer=False, dispatcher=False, web_dist=tmp_path / "no-web")  # fmt: skip
    out = tmp_path / "dashboard.png"
    with ThreadServer(settings):
        cmd = [sys.executable, str(REPO_ROOT / "scripts" / "screenshot.py"), "--db", str(db),
               "--artifacts", str(tmp_path / "artifacts"), "--out", str(out)]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "already served by" in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not out.exists()
