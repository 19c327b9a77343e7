"""Issue 33 in a real headless Chromium: scrubbing the slider the probes name "box …" moves a drawn box.

The dashboard (the real app with its viewer, served by uvicorn; the viewer's own page, opened through the
dashboard's proxy at ``/viewer/?run=…``) runs over a demo database on `reach_obstacle` whose perceived
run's ``perception.pt`` is the short default (8,6) fit of tests/support/box_decoder.py and whose
``probes.json`` is that model's (:func:`april.probes.write_probes`, as a run's fit writes it). Chromium
finds the free-dim slider whose label says it holds the box's x or y, presses its arrow keys from one end
of its range to the other, and each time reads the decoded image the page shows: its box-coloured pixels
(:func:`april.decoder_checks.box_mask`, the same rule in JavaScript) are there, they are the server's, and
their centroid moves along the image.

Under the default recipe since 2026-12-25 (the free dims are keypoints of o − ō, the box's pixels weigh
1 + 100: docs/design.md, Perception) the probes name z6 "box y" (R² 0.68 here) and scrubbing it moved the
drawn box's centroid from column 83 to 195 of 256; under eq. 9's plain mean no probe named one.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from april.decoder_checks import BOX_BLUE_MIN, BOX_BLUE_RATIO, box_mask, centroid
from april.probes import ARTIFACT_PROBES, write_probes
from benchmarks.viewer_demo import DemoDB, build_demo_db, serve_dashboard
from server.viewer.playback import UPSCALE, upscale
from server.viewer.source import DatabaseSource
from tests.support.box_decoder import box_decoder
from tests.viewer.test_browser import CHROMIUM, SHOTS

pytestmark = [
    pytest.mark.browser,
    pytest.mark.timeout(900),
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian chromium is not installed (apt-get install chromium)"
    ),
]

FRACTIONS = (0.0, 0.5, 1.0)
MIN_BOX_PX = 3  # of the 64² image, at each setting
MIN_MOVE_PX = 2.0  # the box's centroid between the two ends of the range (64² pixels)
LABEL = "decoded φ_dec(z)"

READ_BLUE = """(label) => {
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
    if (d[i + 2] >= RATIO * Math.max(d[i], d[i + 1]) && d[i + 2] >= MIN) {
      const p = i / 4; n++; sx += p % c.width; sy += Math.floor(p / c.width);
    }
  }
  return { n, cx: n ? sx / n : null, cy: n ? sy / n : null };
}""".replace("RATIO", str(BOX_BLUE_RATIO)).replace("MIN", str(BOX_BLUE_MIN))


@pytest.fixture(scope="module")
def box_demo(tmp_path_factory) -> DemoDB:
    """The demo database on `reach_obstacle`, its perceived run's decoder and probes the short fit's."""
    trained = box_decoder()
    demo = build_demo_db(
        tmp_path_factory.mktemp("box-viewer-db"),
        env="reach_obstacle",
        episodes=2,
        max_steps=12,
        perception_cfg=trained.model.cfg,
    )
    src = DatabaseSource(demo.database_url, demo.artifacts_dir)
    path = src.artifact(demo.perceived_run, "perception.pt")
    probes = src.artifact(demo.perceived_run, ARTIFACT_PROBES)
    assert path is not None and probes is not None
    trained.model.save(path)
    write_probes(trained.model, trained.model_env, probes)
    return demo


@pytest.fixture(scope="module")
def dashboard(box_demo) -> Iterator[Any]:
    with serve_dashboard(box_demo) as app:
        yield app


def _session(viewer: Any, run: int, timeout: float = 180) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in list(viewer.app.sessions.values()):
            if getattr(s, "ready", False) and s.run is not None and s.run.id == run and s.sliders is not None:
                return s
        time.sleep(0.1)
    raise AssertionError(f"no viewer session at run {run} after {timeout:.0f}s")


def _blue(image: np.ndarray) -> dict[str, Any]:
    mask = box_mask(image)
    c = centroid(mask)
    return {
        "n": int(mask.sum()),
        "cx": None if c is None else float(c[0]),
        "cy": None if c is None else float(c[1]),
    }


def _same(a: dict[str, Any] | None, b: dict[str, Any]) -> bool:
    if a is None or a["n"] != b["n"]:
        return False
    return a["n"] == 0 or (abs(a["cx"] - b["cx"]) < 1e-6 and abs(a["cy"] - b["cy"]) < 1e-6)


def test_scrubbing_the_box_dim_moves_box_coloured_pixels_in_the_decoded_image(
    page, dashboard, box_demo
) -> None:
    run = box_demo.perceived_run
    probes = json.loads(
        httpx.get(f"{dashboard.url}/api/runs/{run}/artifacts/{ARTIFACT_PROBES}", timeout=30).content
    )
    named = [d for d in probes["dims"] if d["dim"] >= probes["m"] and d["holds"] in ("box x", "box y")]
    assert named, probes  # the probes name a free dim for the box
    dim = max(named, key=lambda d: d["r2"])
    info = httpx.get(f"{dashboard.url}/api/viewer", timeout=30).json()
    assert info["available"], info
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{info['url']}/?run={run}&tab=boxsliders01")
    page.get_by_text("Latent sliders").first.wait_for(timeout=180_000)
    session = _session(dashboard.state.viewer, run)
    handle = session.sliders.sliders[dim["dim"]]
    assert handle.label == dim["label"]  # the slider says what the dim holds
    slider = page.locator(  # the label's text, whole: viser breaks a long one after its '.' (<wbr>)
        f"xpath=//label[normalize-space(.)='{dim['label']}']/ancestor::*[.//*[@role='slider']][1]//*[@role='slider']"
    ).first
    slider.wait_for(state="visible", timeout=60_000)
    page.wait_for_function(f"() => ({READ_BLUE})({LABEL!r}) !== null", timeout=60_000)
    lo, hi, step = float(handle.min), float(handle.max), float(handle.step)
    slider.focus()
    slider.press("Home")
    done, seen = 0, []
    for f in FRACTIONS:
        presses = round(f * (hi - lo) / step)
        for _ in range(presses - done):
            slider.press("ArrowRight")
        done = presses
        target = lo + presses * step
        deadline = time.monotonic() + 90
        while abs(float(handle.value) - target) > step / 2:
            assert time.monotonic() < deadline, f"{dim['label']} is {handle.value}, not {target}"
            time.sleep(0.05)
        want = _blue(upscale(np.asarray(session.decoder.decode(session.sliders.latent()[None]))[0]))
        while True:  # the server decodes that value and the page shows that image
            shown = page.evaluate(f"() => ({READ_BLUE})({LABEL!r})")
            if _same(_blue(session.sliders.decoded()), want) and _same(shown, want):
                break
            assert time.monotonic() < deadline, f"page {shown}, due {want}"
            time.sleep(0.1)
        seen.append((f, round(float(handle.value), 3), shown["n"] / UPSCALE**2, shown["cx"], shown["cy"]))
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "box-slider.png"))
    print(f"{dim['label']} (fraction, value, box px of 64², centroid col, row of 256²): {seen}")  # noqa: T201
    assert all(n >= MIN_BOX_PX for _, _, n, _, _ in seen), seen
    ends = np.array([[seen[0][3], seen[0][4]], [seen[-1][3], seen[-1][4]]]) / UPSCALE
    assert np.linalg.norm(ends[1] - ends[0]) >= MIN_MOVE_PX, seen
    assert not errors, errors
