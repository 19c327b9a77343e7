"""The viewer in a real headless Chromium, on the dashboard's real Run page (issue 8's browser test).

The dashboard (the real FastAPI app with the built web UI and the viser viewer, served by uvicorn
on a free port) runs over the demo database; the browser opens the Run page of the perceived-input
run, finds the embedded viser canvas and the sliders panel, moves a semantic slider and sees the
decoded image change, then opens an episode from the episode list and plays it to its last step.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn

from server.main import AprilServer, create_app
from server.settings import Settings
from tests.support.server import free_port
from tests.web.conftest import ensure_web_dist

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]

SHOTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "viewer"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.timeout(300),
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian chromium is not installed (apt-get install chromium)"
    ),
]


@pytest.fixture(scope="module")
def dashboard(demo) -> Iterator[Any]:
    """The dashboard app (API, web UI, viewer; no dispatcher: the demo runs are rows, not jobs)
    served by uvicorn in a thread, so the test can look at the viewer's sessions too."""
    settings = Settings(
        database_url=demo.database_url,
        artifacts_dir=demo.artifacts_dir,
        port=free_port(),
        viser_port=0,
        dispatcher=False,
        web_dist=ensure_web_dist(),
    )
    app = create_app(settings)
    server = AprilServer(uvicorn.Config(app, host="127.0.0.1", port=settings.port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="dashboard", daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{settings.port}"
    deadline = time.monotonic() + 60
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the dashboard did not start"
        time.sleep(0.1)
    app.url = url  # type: ignore[attr-defined]
    yield app
    server.should_exit = True
    thread.join(timeout=30)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        yield b
        b.close()


def _row(frame, label: str, what: str):
    """The element ``what`` (xpath tail) in the GUI row whose label text is ``label``."""
    return frame.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::*[.{what}][1]{what}").first


def _session_at(viewer: Any, run: int, episode: int | None = None, timeout: float = 60) -> Any:
    """The viewer session that has selected ``run`` (and ``episode``) and finished loading."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in list(viewer.app.sessions.values()):
            if not getattr(s, "ready", False) or s.run is None or s.run.id != run:
                continue
            if s.playback is None or s.playback.view is None:
                continue
            if episode is None or str(s.episode_pick.value).endswith(f"(id {episode})"):
                return s
        time.sleep(0.1)
    raise AssertionError(f"no viewer session at run {run} episode {episode} after {timeout:.0f}s")


def test_run_page_embeds_the_viewer_drives_the_decoder_and_plays_an_episode(browser, dashboard, demo) -> None:
    run = demo.perceived_run
    first, second = demo.episodes[run][:2]
    info = httpx.get(f"{dashboard.url}/api/viewer").json()
    assert info["available"] and info["url"] == f"{dashboard.url}/viewer", info  # proxied, same origin
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{dashboard.url}/#/runs/{run}")

    # the Run page embeds the viewer at this run
    iframe = page.locator("#viewer iframe")
    iframe.wait_for(state="attached", timeout=30_000)
    assert iframe.get_attribute("src") == f"{info['url']}/?run={run}"
    frame = page.frame_locator("#viewer iframe")
    canvas = frame.locator("canvas").first
    canvas.wait_for(state="visible", timeout=60_000)
    box = canvas.bounding_box()
    assert box is not None and box["width"] > 300 and box["height"] > 300
    session = _session_at(dashboard.state.viewer, run, first)  # no episode given: the first one
    frame.get_by_text("Latent sliders").first.wait_for(timeout=30_000)
    slider = _row(frame, "gx (m)", "//*[@role='slider']")
    slider.wait_for(state="visible", timeout=30_000)
    image = _row(frame, "decoded φ_dec(z)", "//img")
    image.wait_for(state="visible", timeout=30_000)
    time.sleep(0.5)
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "run-page-viewer.png"))

    # a semantic slider (gx) to the far end of its range changes the decoded image in the page
    before = image.screenshot()
    gx = session.sliders.sliders[3]
    value_before = float(gx.value)
    to_max = gx.max - value_before > value_before - gx.min
    target = gx.max if to_max else gx.min
    slider.focus()
    slider.press("End" if to_max else "Home")
    deadline = time.time() + 20
    after = before
    while time.time() < deadline:
        after = image.screenshot()
        if after != before:
            break
        time.sleep(0.2)
    assert float(gx.value) == pytest.approx(target)
    assert float(gx.value) != pytest.approx(value_before)
    assert after != before, "the decoded image in the page did not change after moving the gx slider"

    # an episode row opens the viewer at that episode; play it to its last step
    page.locator(f'button[data-view-episode="{second}"]').click()
    page.wait_for_function(
        f"() => document.querySelector('#viewer iframe').src.endsWith('?run={run}&episode={second}')"
    )
    assert page.locator(f'tr[data-episode="{second}"]').get_attribute("class") == "selected"
    session = _session_at(dashboard.state.viewer, run, second)
    steps = session.playback.view.steps
    assert steps == len(session.playback.view.record.actions) > 1
    frame.get_by_role("button", name="play / pause").click()
    frame.get_by_text(f"t = {steps} / {steps}").first.wait_for(timeout=30_000)
    assert session.playback.t == steps
    page.screenshot(path=str(SHOTS / "run-page-viewer-played.png"))
    assert not errors, errors
    page.close()
