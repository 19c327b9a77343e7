"""The viewer in a real headless Chromium, embedded in an iframe as the Run page embeds it: the scene
canvas and the sliders panel render, a semantic slider changes the decoded image, and an episode
plays to its last step."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from server.settings import Settings
from server.viewer.app import start_viewer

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
def viewer(demo):
    handle = start_viewer(
        Settings(database_url=demo.database_url, artifacts_dir=demo.artifacts_dir, viser_port=0)
    )
    yield handle
    handle.stop()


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


def test_embedded_viewer_renders_drives_the_decoder_and_plays_to_the_end(browser, viewer, demo) -> None:
    run, ep = demo.perceived_run, demo.episodes[demo.perceived_run][0]
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.set_content(
        f'<iframe id="viewer" src="{viewer.url}/?run={run}&episode={ep}" '
        'style="width:1350px;height:850px;border:0"></iframe>'
    )
    frame = page.frame_locator("#viewer")
    canvas = frame.locator("canvas").first
    canvas.wait_for(state="visible", timeout=60_000)
    box = canvas.bounding_box()
    assert box is not None and box["width"] > 300 and box["height"] > 300

    # the session picked the run and episode named in the iframe's URL
    (session,) = viewer.app.wait_ready(1, timeout=60)
    assert session.run is not None, "the session did not select a run"
    assert session.run.id == run and session.playback.view is not None
    frame.get_by_text("Latent sliders").first.wait_for(timeout=30_000)
    slider = _row(frame, "gx (m)", "//*[@role='slider']")
    slider.wait_for(state="visible", timeout=30_000)
    image = _row(frame, "decoded φ_dec(z)", "//img")
    image.wait_for(state="visible", timeout=30_000)
    time.sleep(0.5)
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "viewer-loaded.png"))
    before = image.screenshot()
    value_before = float(session.sliders.sliders[3].value)

    gx = session.sliders.sliders[3]
    to_max = gx.max - value_before > value_before - gx.min
    target = gx.max if to_max else gx.min
    slider.focus()
    slider.press("End" if to_max else "Home")  # the semantic slider gx to the far end of its range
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

    steps = session.playback.view.steps
    frame.get_by_role("button", name="play / pause").click()
    frame.get_by_text(f"t = {steps} / {steps}").first.wait_for(timeout=30_000)
    assert session.playback.t == steps
    page.screenshot(path=str(SHOTS / "viewer-played.png"))
    assert not errors, errors
    page.close()
