"""The viewer in a real headless Chromium, on the dashboard's real Run page (issues 8 and 22).

The dashboard (the real FastAPI app with the built web UI and the viser viewer, served by uvicorn
on a free port) runs over the demo database; the browser opens the Run page of the perceived-input
run, finds the embedded viser canvas and the sliders panel, moves a semantic slider and sees the
decoded image change, then switches to another episode from the episode list — inside the open
viewer, without reloading the iframe — and plays it to its last step. Further tests: the rounded
values, legend and labels; asking the policy a question (a goal drag, then Record).
"""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from viser import _messages as vm

from benchmarks.viewer_demo import serve_dashboard
from benchmarks.viser_client import decode_window
from benchmarks.web import CHROMIUM as WEB_CHROMIUM
from server.viewer.scene import ROOT
from tests.web.conftest import ensure_web_dist

CHROMIUM = Path(WEB_CHROMIUM)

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
    with serve_dashboard(demo, web_dist=ensure_web_dist()) as app:
        yield app


def _row(frame, label: str, what: str):
    """The element ``what`` (xpath tail) in the GUI row whose label text is ``label``."""
    return frame.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::*[.{what}][1]{what}").first


def _updates_of(messages: list[dict], uuid: str) -> list[dict]:
    """The property updates a frame's messages make to the GUI element ``uuid``."""
    return [m["updates"] for m in messages if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid]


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


def test_run_page_embeds_the_viewer_drives_the_decoder_and_plays_an_episode(page, dashboard, demo) -> None:
    run = demo.perceived_run
    first, second = demo.episodes[run][:2]
    info = httpx.get(f"{dashboard.url}/api/viewer").json()
    assert info["available"] and info["url"] == f"{dashboard.url}/viewer", info  # proxied, same origin
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    frames: list[bytes | str] = []  # every websocket frame the page (its viewer iframe too) receives
    page.on("websocket", lambda ws: ws.on("framereceived", frames.append))
    page.goto(f"{dashboard.url}/#/runs/{run}")

    # the Run page embeds the viewer at this run, in a tab it names
    iframe = page.locator("#viewer iframe")
    iframe.wait_for(state="attached", timeout=30_000)
    src = iframe.get_attribute("src")
    tab = re.fullmatch(rf"{re.escape(info['url'])}/\?run={run}&tab=([0-9a-f]{{16}})", src or "")
    assert tab is not None, src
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

    # an episode row switches the open viewer to that episode, without reloading the iframe
    viewer_frame = next(f for f in page.frames if f.url.startswith(f"{info['url']}/"))
    viewer_frame.evaluate("() => { window.__aprilMark = 'loaded once'; }")
    connections = len(dashboard.state.viewer.app.sessions)
    second_index = httpx.get(f"{dashboard.url}/api/runs/{run}/episodes/{second}").json()["index"]
    obs = _row(frame, "observation o_t", "//img")
    obs_before = obs.screenshot()
    # timed inside the browser: the click's time, and a MutationObserver in the viewer's document
    # that notes when the new episode's label appears (Date.now(): one clock for both documents)
    # ... and which observation image was drawn at that moment (issue 36.8: the label went out at
    # once and changed 1.8-3.1 s before the image did; now it travels with the episode's first frame)
    viewer_frame.evaluate(
        """(label) => { window.__aprilShownAt = null;
        const obsImg = () => document.evaluate(
          "//*[normalize-space(text())='observation o_t']/ancestor::*[.//img][1]//img", document, null,
          XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
        const srcBefore = obsImg()?.src; window.__aprilObsBefore = srcBefore;
        const seen = () => document.body.innerText.includes(label);
        window.__aprilObsAt = null;
        new MutationObserver((_, obs) => {
            if (window.__aprilShownAt === null && seen()) window.__aprilShownAt = Date.now();
            if (window.__aprilObsAt === null && obsImg()?.src !== srcBefore) window.__aprilObsAt = Date.now();
            if (window.__aprilShownAt !== null && window.__aprilObsAt !== null) obs.disconnect(); })
          .observe(document.body, { childList: true, subtree: true, characterData: true, attributes: true }); }""",
        f"eval #{second_index}",
    )
    clicked_at = page.evaluate(
        "(id) => { const t = Date.now(); document.querySelector(`button[data-view-episode='${id}']`).click(); return t; }",
        second,
    )
    frame.get_by_text(f"eval #{second_index}", exact=True).first.wait_for(timeout=30_000)
    switch_ms = viewer_frame.evaluate("() => window.__aprilShownAt") - clicked_at
    deadline = time.monotonic() + 20
    while viewer_frame.evaluate("() => window.__aprilObsAt") is None and time.monotonic() < deadline:
        time.sleep(0.05)
    label_at, obs_at = viewer_frame.evaluate("() => [window.__aprilShownAt, window.__aprilObsAt]")
    print(f"label at {label_at - clicked_at} ms, observation at {obs_at - clicked_at if obs_at else None} ms")  # noqa: T201
    assert obs_at is not None, "the observation image never changed after the episode switch"
    # the label and the new episode's first observation reach the browser in one websocket frame (one
    # viser atomic group), so the client applies them together: the property issue 36.8's fix made.
    # The DOM gap printed above is then the client's own image swap (70-112 ms alone, 383-399 ms in the
    # full suite under software WebGL), so the wire is what is asserted; with the label sent on its own
    # ahead of the episode's preparation (the bug), this fails on an idle machine too.
    switched = _session_at(dashboard.state.viewer, run, second).playback
    info_id, obs_id = switched.info._impl.uuid, switched.obs_image._impl.uuid
    label = f"eval #{second_index}"
    carrying = [
        msgs
        for msgs in (decode_window(f) for f in list(frames) if isinstance(f, bytes))
        if any(label in str(u.get("_markdown", "")) for u in _updates_of(msgs, info_id))
    ]
    assert len(carrying) == 1, f"{len(carrying)} frames set the label {label!r}"
    assert any("_data" in u for u in _updates_of(carrying[0], obs_id)), (
        "the frame that sets the new episode's label does not carry its observation image"
    )
    assert viewer_frame.evaluate("() => window.__aprilMark") == "loaded once"  # the same document
    assert iframe.get_attribute("src") == src  # the iframe was not navigated
    # the tab's address follows once the page's POST is answered, which may come after the label
    want, deadline = f"?run={run}&episode={second}&tab={tab.group(1)}", time.monotonic() + 20
    while (search := viewer_frame.evaluate("() => location.search")) != want and time.monotonic() < deadline:
        time.sleep(0.1)
    assert search == want
    assert len(dashboard.state.viewer.app.sessions) == connections  # no new viser connection
    assert page.locator(f'tr[data-episode="{second}"]').get_attribute("class") == "selected"
    session = _session_at(dashboard.state.viewer, run, second)
    deadline = time.time() + 20
    while obs.screenshot() == obs_before and time.time() < deadline:  # the new episode's frames shown
        time.sleep(0.1)
    assert obs.screenshot() != obs_before
    post_ms = page.evaluate(
        "() => performance.getEntriesByType('resource').filter(e => e.name.endsWith('/api/viewer/show')).map(e => e.duration)"
    )
    print(  # noqa: T201
        f"episode switch in Chromium: {switch_ms:.0f} ms (click → the new episode's label in the viewer); "
        f"POST /api/viewer/show {post_ms} ms; the session's part {session.switch_ms[-1:]} ms"
    )
    steps = session.playback.view.steps
    assert steps == len(session.playback.view.record.actions) > 1
    frame.get_by_role("button", name="play / pause").click()
    frame.get_by_text(f"t = {steps} / {steps}").first.wait_for(timeout=30_000)
    assert session.playback.t == steps
    page.screenshot(path=str(SHOTS / "run-page-viewer-played.png"))
    assert not errors, errors


def test_values_are_rounded_with_a_legend_and_labelled_reconstructions(page, dashboard, demo) -> None:
    run = demo.perceived_run
    page.goto(f"{dashboard.url}/#/runs/{run}")
    # the reconstructions grid says which column is which
    cols = page.locator(".recon .recon-cols").first
    cols.wait_for(timeout=30_000)
    assert "input" in cols.inner_text() and "reconstruction" in cols.inner_text()
    frame = page.frame_locator("#viewer iframe")
    frame.get_by_text("Latent sliders").first.wait_for(timeout=60_000)
    session = _session_at(dashboard.state.viewer, run)
    assert session.playback.view.steps > 1  # the default episode is not a 1-step one
    legend = frame.get_by_text("true gripper", exact=False).first  # drawn swatches, no emoji (issue 36)
    legend.wait_for(timeout=30_000)
    text = legend.inner_text()
    assert (
        "true goal" in text and "(red)" in text and "perceived gripper" in text and "perceived goal" in text
    )
    step = frame.get_by_text("perceived vs true: gripper", exact=False).first
    step.wait_for(timeout=30_000)
    assert re.search(r"perceived vs true: gripper \d+\.\d cm, goal \d+\.\d cm", step.inner_text())
    reward = frame.get_by_text("reward r_t =", exact=False).first
    reward.wait_for(timeout=30_000)
    assert re.search(r"reward r_t = (-1|0)\b", reward.inner_text()) and "= -0" not in reward.inner_text()
    values = frame.locator("input").evaluate_all("els => els.map(e => e.value)")
    long = [v for v in values if re.fullmatch(r"-?\d+\.\d{4,}", v)]
    assert values and not long, long  # every shown number is rounded (sliders: 1 mm steps)
    assert session.scene.perceived_goal.visible  # drawn larger than the true goal, translucent


def test_asking_the_policy_by_dragging_the_goal_records_a_live_episode(page, dashboard, demo) -> None:
    run = demo.perceived_run
    page.goto(f"{dashboard.url}/#/runs/{run}")
    frame = page.frame_locator("#viewer iframe")
    start = frame.get_by_role("button", name="Start live policy")
    start.wait_for(timeout=60_000)
    session = _session_at(dashboard.state.viewer, run)
    clicked = time.monotonic()
    start.click()
    while session.live.live is None or not session.live.gizmos:
        waited = time.monotonic() - clicked
        # 1 s here, 10-12 s with three busy loops beside it; over 60 s once on a loaded CI machine
        assert waited < 180, f"the live policy did not start in {waited:.0f} s: {session.live.status.content}"
        time.sleep(0.1)
    print(f"live policy started {time.monotonic() - clicked:.1f} s after the click")  # noqa: T201
    live = session.live.live
    # before any drag the panel says what it waits for (issue 36.4: it said "new goal: stepping"
    # while t stayed 0 for 30 s), and it takes no step
    frame.get_by_text("waiting for a drag: move the goal sphere", exact=False).first.wait_for(timeout=30_000)
    assert not frame.get_by_text("new goal: stepping", exact=False).count()
    time.sleep(1.0)
    assert live.steps_taken == 0 and live.t == 0
    target = live.goal + np.array([0.05, 0.04, -0.02])
    # the message a drag of the goal's gizmo sends, handed to the tab's connection as viser's
    # websocket loop does with every message it receives
    client = session.client
    msg = vm.TransformControlsUpdateMessage(
        name=f"{ROOT}/live/goal_control",
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=tuple(float(v) for v in target),
        owner=str(client.client_id),
    )
    loop = dashboard.state.viewer.app.server._websock_server._background_event_loop
    asyncio.run_coroutine_threadsafe(
        client._websock_connection._handle_incoming_message(client.client_id, msg), loop
    ).result(10)
    deadline = time.monotonic() + 30
    while not (live.steps_taken >= 3 and np.allclose(live.goal, target)):
        assert time.monotonic() < deadline, f"the policy took {live.steps_taken} steps"
        time.sleep(0.1)
    np.testing.assert_allclose(live.env.goal, target)
    frame.get_by_text("live t =", exact=False).first.wait_for(timeout=30_000)
    _row(frame, "live decoded φ_dec(φ_enc(o_t))", "//img").wait_for(state="visible", timeout=30_000)
    while not live.done:
        assert time.monotonic() < deadline + 30, "the live episode did not end"
        time.sleep(0.1)
    frame.get_by_role("button", name="Record this episode").click()
    row = page.locator(".episodes tr", has_text="live")
    row.first.wait_for(timeout=30_000)  # the Run page lists it (the episode event)
    eps = httpx.get(f"{dashboard.url}/api/runs/{run}/episodes", params={"phase": "live"}).json()
    assert len(eps) == 1 and eps[0]["id"] == session.live.recorded[-1] and eps[0]["length"] >= 3
    page.screenshot(path=str(SHOTS / "run-page-viewer-live.png"))
