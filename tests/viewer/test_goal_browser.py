"""Issue 26 in a real headless Chromium: moving the gx slider moves the red sphere in the decoded image.

The dashboard (the real app with its viewer, served by uvicorn; no web UI: the viewer's own page,
opened through the dashboard's proxy at ``/viewer/?run=…``) runs over a demo database on `reach`
whose perceived run's ``perception.pt`` is the short default fit of tests/support/goal_decoder.py
with its drawing decoder (the run's config carries the same perception section). Chromium presses
the gx slider's arrow keys to a quarter, the middle and three quarters of its range, and each time
reads the pixels of the decoded image the page shows (drawn into a canvas): its goal-coloured
pixels (r − max(g, b) > 60, :mod:`april.decoder_checks`) are there, they are the ones of the image
the server decoded, and their centroid moves forward along gx's image direction.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from april.decoder_checks import RED_MARGIN, centroid, goal_mask
from benchmarks.viewer_demo import DemoDB, build_demo_db, serve_dashboard
from server.viewer.playback import UPSCALE, upscale
from server.viewer.source import DatabaseSource
from tests.support.goal_decoder import goal_decoder
from tests.viewer.test_browser import CHROMIUM, SHOTS

pytestmark = [
    pytest.mark.browser,
    pytest.mark.timeout(600),
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian chromium is not installed (apt-get install chromium)"
    ),
]

GX = 3
FRACTIONS = (0.25, 0.5, 0.75)
MIN_RED_PX = 2  # of the 64² image
MIN_STEP_PX = 1.0  # forward along gx's image direction between two settings (64² pixels)
LABEL = "decoded φ_dec(z)"

# The decoded image's goal-coloured pixels as the page shows them: {n, cx, cy} in the image's own
# pixels (256² for a 64² decode), null until the image is loaded.
READ_RED = """(label) => {
  const row = document.evaluate(`//*[normalize-space(text())='${label}']/ancestor::*[.//img][1]//img`,
    document, null, XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
  if (!row || !row.complete || !row.naturalWidth) return null;
  const c = document.createElement('canvas');
  c.width = row.naturalWidth; c.height = row.naturalHeight;
  const g = c.getContext('2d');
  g.drawImage(row, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data;
  let n = 0, sx = 0, sy = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (d[i] - Math.max(d[i + 1], d[i + 2]) > MARGIN) { const p = i / 4; n++; sx += p % c.width; sy += Math.floor(p / c.width); }
  }
  return { n, cx: n ? sx / n : null, cy: n ? sy / n : null, src: row.src.slice(0, 64) };
}""".replace("MARGIN", str(RED_MARGIN))


@pytest.fixture(scope="module")
def goal_demo(tmp_path_factory) -> DemoDB:
    """The demo database on `reach`, its perceived run's decoder replaced by the goal-drawing one."""
    trained = goal_decoder()
    demo = build_demo_db(
        tmp_path_factory.mktemp("goal-viewer-db"),
        env="reach",
        episodes=2,
        max_steps=12,
        perception_cfg=trained.model.cfg,
    )
    path = DatabaseSource(demo.database_url, demo.artifacts_dir).artifact(demo.perceived_run, "perception.pt")
    assert path is not None
    trained.model.save(path)
    return demo


@pytest.fixture(scope="module")
def dashboard(goal_demo) -> Iterator[Any]:
    with serve_dashboard(goal_demo) as app:
        yield app


def _session(viewer: Any, run: int, timeout: float = 120) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in list(viewer.app.sessions.values()):
            if getattr(s, "ready", False) and s.run is not None and s.run.id == run and s.sliders is not None:
                return s
        time.sleep(0.1)
    raise AssertionError(f"no viewer session at run {run} after {timeout:.0f}s")


def _red(image: np.ndarray) -> dict[str, float]:
    """READ_RED's figures of an upscaled image (as the page gets it)."""
    mask = goal_mask(image)
    c = centroid(mask)
    return {
        "n": int(mask.sum()),
        "cx": None if c is None else float(c[0]),
        "cy": None if c is None else float(c[1]),
    }


def _server_red(session: Any) -> dict[str, float]:
    """The figures of the image the server last sent."""
    return _red(session.sliders.decoded())


def _due_red(session: Any) -> dict[str, float]:
    """The figures of the image the sliders' values now decode to (what the server must end up showing:
    a slider's value lands before its callback has decoded it)."""
    return _red(upscale(np.asarray(session.decoder.decode(session.sliders.latent()[None]))[0]))


def _same(a: dict[str, Any] | None, b: dict[str, Any]) -> bool:
    if a is None or a["n"] != b["n"]:
        return False
    return a["n"] == 0 or (abs(a["cx"] - b["cx"]) < 1e-6 and abs(a["cy"] - b["cy"]) < 1e-6)


def test_moving_the_gx_slider_moves_the_red_sphere_in_the_decoded_image(page, dashboard, goal_demo) -> None:
    run = goal_demo.perceived_run
    info = httpx.get(f"{dashboard.url}/api/viewer").json()
    assert info["available"], info
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{info['url']}/?run={run}&tab=goalsliders01")
    page.get_by_text("Latent sliders").first.wait_for(timeout=120_000)
    session = _session(dashboard.state.viewer, run)
    assert session.decoder.drawer is not None  # the goal-drawing decoder, not the demo's own
    slider = page.locator(
        "xpath=//*[normalize-space(text())='gx (m)']/ancestor::*[.//*[@role='slider']][1]//*[@role='slider']"
    ).first
    slider.wait_for(state="visible", timeout=60_000)
    page.wait_for_function(f"() => ({READ_RED})({LABEL!r}) !== null", timeout=60_000)

    gx = session.sliders.sliders[GX]
    lo, hi, step = float(gx.min), float(gx.max), float(gx.step)
    direction = goal_decoder().directions[GX]
    slider.focus()
    slider.press("Home")
    done = 0
    seen = []
    for f in FRACTIONS:
        presses = round(f * (hi - lo) / step)
        for _ in range(presses - done):
            slider.press("ArrowRight")
        done = presses
        target = lo + presses * step
        deadline = time.monotonic() + 60
        while abs(float(gx.value) - target) > step / 2:  # the last key's update reached the server
            assert time.monotonic() < deadline, f"gx is {gx.value}, not {target}"
            time.sleep(0.05)
        want = _due_red(session)
        while True:  # the server decodes that value and the page shows the same image
            shown = page.evaluate(f"() => ({READ_RED})({LABEL!r})")
            if _same(_server_red(session), want) and _same(shown, want):
                break
            assert time.monotonic() < deadline, f"page {shown}, server {_server_red(session)}, due {want}"
            time.sleep(0.1)
        n64 = shown["n"] / UPSCALE**2
        pos = None if not shown["n"] else float(np.array([shown["cx"], shown["cy"]]) @ direction) / UPSCALE
        seen.append((f, round(float(gx.value), 3), n64, pos))
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "goal-slider.png"))
    print(f"gx slider (fraction, value m, red px of 64², position along gx's direction): {seen}")  # noqa: T201
    assert all(n >= MIN_RED_PX for _, _, n, _ in seen), seen
    pos = [p for *_, p in seen]
    assert all(b - a >= MIN_STEP_PX for a, b in zip(pos, pos[1:], strict=False)), seen
    assert not errors, errors
