"""`april bench viewer`: slider latency, playback rate, episode switching and the live policy step,
through a real viser client.

Builds a small real dashboard database (:mod:`benchmarks.viewer_demo`: the server's own sink, a
perceived-input run with a decoder of the default size, a fitted GP and a policy, 50-step episodes),
serves the real dashboard over it (API and viewer, uvicorn on a loopback port), and drives the
viewer over its websocket exactly as a browser tab does (:class:`~benchmarks.viser_client.ViserWsClient`).

- ``slider_p95_ms``: a semantic slider is moved (one ``GuiUpdateMessage``, as a drag step sends)
  and the time until the decoded image's update arrives back at the client is taken; the next move
  is sent after it arrives. This round trip contains the server's "update arrived → image sent"
  plus loopback transfer, so it bounds the target's quantity from above. ``slider_server_p95_ms``
  is the server-side part alone (slider callback → image queued), from the session's own clock.
- ``playback_fps``: with the fps control at its maximum (60), a 50-step episode is played and the
  rate at which step updates (the timestep value) arrive at the client is measured, first to last.

- ``episode_switch_ms`` (issue 22, target ≤ 1,000): the Run page's "view" button, as the page
  sends it: ``POST /api/viewer/show`` over HTTP to the dashboard for the open tab, timed from the
  request until the tab has received both the new episode's label and its first observation image
  (the new episode's frames shown), p95 over switches through the run's episodes in list order (each
  visited several times; ``episode_switch_first_ms``: each episode's first visit).
  ``episode_reload_ms`` is the old way, timed in the same run: a new connection (what reloading the
  iframe makes) opened at ``?run=…&episode=…`` until that tab has the episode's first image; it leaves
  out the browser's own reload of viser's page, so it is a lower bound of what the old button cost.
- ``live_policy_step_ms`` (target ≤ 100): "ask the policy a question": the goal's transform control
  is dragged (viser's ``TransformControlsUpdateMessage``, as a drag in the page sends it) and the
  run's policy steps the real env; each step's time from the policy's input through act, env step
  (physics + the next o_t rendered), encode, decode and draw (the update queued and flushed), p95
  over the steps of several drags. ``live_drag_to_image_ms``: drag sent → the first live camera
  image back at the client.

The load average is recorded beside the figures (``load_avg_1m`` at the start and the end): the
machine is shared, and every figure here is a latency.

Writes results/viewer.json (keys ``slider_p95_ms``, ``playback_fps``, ``episode_switch_ms``,
``live_policy_step_ms``, …) and results/viewer.md (``--quick``: results/viewer_quick.*).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from april.config import PerceptionConfig
from april.results import markdown_table, write_results

log = logging.getLogger(__name__)

TARGET_SLIDER_P95_MS = 50.0
TARGET_PLAYBACK_FPS = 25.0
TARGET_SWITCH_MS = 1000.0
TARGET_LIVE_STEP_MS = 100.0


def _slider_latency(client: Any, session: Any, moves: int) -> dict[str, float]:
    image = client.find("decoded φ_dec(z)")
    label = "gx (m)"
    comp = client.find(label)
    lo, hi = float(comp.props["min"]), float(comp.props["max"])
    values = np.linspace(lo, hi, 25)
    rtt = []
    session.sliders.latencies_ms.clear()
    for i in range(moves + 5):
        before = image.updates
        v = float(values[i % len(values)])  # consecutive values always differ: each move decodes
        sent = client.set_value(label, v)
        client.wait_for(lambda b=before: image.updates > b, timeout=10.0, what="decoded image")
        if i >= 5:  # warm-up: first decodes pay for allocations
            rtt.append((image.updated_at - sent) * 1000.0)
    server = session.sliders.latencies_ms[5:]
    return {
        "slider_p50_ms": float(np.percentile(rtt, 50)),
        "slider_p95_ms": float(np.percentile(rtt, 95)),
        "slider_max_ms": float(np.max(rtt)),
        "slider_server_p95_ms": float(np.percentile(server, 95)) if server else float("nan"),
        "slider_moves": len(rtt),
    }


def _playback_fps(client: Any, session: Any) -> dict[str, float]:
    pb = session.playback
    steps = pb.view.steps
    arrivals: dict[int, float] = {}
    ts_uuid = client.find("timestep").uuid

    def on_msg(msg: dict[str, Any], now: float) -> None:
        if (
            msg.get("type") == "GuiUpdateMessage"
            and msg.get("uuid") == ts_uuid
            and "value" in msg.get("updates", {})
        ):
            arrivals.setdefault(int(msg["updates"]["value"]), now)

    client.set_value("fps", 60)
    client.wait_for(lambda: int(pb.fps.value) == 60, what="fps=60")
    pb.show(0)
    time.sleep(0.2)
    client.listen(on_msg)
    shown0 = pb.frames_shown
    t0 = time.perf_counter()
    client.click("controls", "play / pause")
    client.wait_for(lambda: steps in arrivals, timeout=30.0, what="the last step")
    wall = time.perf_counter() - t0
    got = sorted(arrivals)
    first, last = arrivals[got[0]], arrivals[steps]
    frames = len([t for t in got if t >= got[0]])
    return {
        "playback_fps": (frames - 1) / (last - first) if last > first else float("nan"),
        "playback_steps": steps,
        "playback_frames_received": frames,
        "playback_frames_shown": pb.frames_shown - shown0,
        "playback_wall_s": wall,
        "playback_fps_setting": 60,
    }


class _Arrivals:
    """Listens to one tab for an episode being shown: the info markdown holding ``text`` and an
    observation image update, both after ``since`` (register it before the request is sent)."""

    def __init__(self, client: Any, info_uuid: str, obs_uuid: str) -> None:
        self.client, self.info_uuid, self.obs_uuid = client, info_uuid, obs_uuid
        self.text, self.since, self.got = "", 0.0, {}
        client.listen(self._on_msg)

    def expect(self, text: str) -> float:
        self.text, self.got = text, {}
        self.since = time.perf_counter()
        return self.since

    def _on_msg(self, msg: dict[str, Any], now: float) -> None:
        if msg.get("type") != "GuiUpdateMessage" or now < self.since or not self.text:
            return
        if msg.get("uuid") == self.info_uuid and self.text in str(
            msg.get("updates", {}).get("_markdown", "")
        ):
            self.got.setdefault("label", now)
        elif msg.get("uuid") == self.obs_uuid:
            self.got.setdefault("image", now)

    def wait(self, timeout: float) -> float:
        """When the later of the two arrived (perf_counter)."""
        self.client.wait_for(
            lambda: len(self.got) == 2, timeout=timeout, what=f"the episode {self.text!r} shown"
        )
        return max(self.got.values())

    def close(self) -> None:
        self.client._listeners.remove(self._on_msg)


def _episode_switch(
    app: Any, client: Any, session: Any, run: int, episodes: list[int], rounds: int
) -> dict[str, Any]:
    import httpx

    obs_uuid = session.playback.obs_image._impl.uuid
    info_uuid = session.playback.info._impl.uuid
    labels = {ep: httpx.get(f"{app.url}/api/runs/{run}/episodes/{ep}").json() for ep in episodes}
    times: list[float] = []
    first: list[float] = []
    seen: set[int] = set()
    order = [ep for _ in range(rounds) for ep in episodes[1:] + episodes[:1]]
    arrivals = _Arrivals(client, info_uuid, obs_uuid)
    with httpx.Client(base_url=app.url, timeout=60) as http:
        for ep in order:
            sent = arrivals.expect(f"{labels[ep]['phase']} #{labels[ep]['index']}")
            r = http.post("/api/viewer/show", json={"tab": session.tab, "run": run, "episode": ep})
            r.raise_for_status()
            done = arrivals.wait(timeout=60)
            ms = (done - sent) * 1000.0
            times.append(ms)
            if ep not in seen:
                first.append(ms)
                seen.add(ep)
            time.sleep(0.3)  # a reader looks at the episode before the next click
    arrivals.close()
    return {
        "episode_switch_ms": float(np.percentile(times, 95)),
        "episode_switch_p50_ms": float(np.percentile(times, 50)),
        "episode_switch_max_ms": float(np.max(times)),
        "episode_switch_first_ms": float(np.max(first)),
        "episode_switch_server_p95_ms": float(np.percentile(session.switch_ms[-len(times) :], 95)),
        "episode_switches": len(times),
        "episode_switch_episodes": len(episodes),
    }


def _episode_reload(viewer: Any, run: int, episodes: list[int], count: int) -> dict[str, Any]:
    """The old "view": a new tab connection at ``?run=…&episode=…`` until its first observation image."""
    from benchmarks.viser_client import ViserWsClient

    times = []
    for i in range(count):
        ep = episodes[(i + 1) % len(episodes)]
        t0 = time.perf_counter()
        with ViserWsClient(viewer.url, headers=viewer.headers, search=f"?run={run}&episode={ep}") as c:
            c.wait_for(
                lambda c=c: any(g.label == "observation o_t" and g.updates > 0 for g in c.gui.values()),
                timeout=120,
                what="the reloaded tab's first image",
            )
            times.append((time.perf_counter() - t0) * 1000.0)
    return {"episode_reload_ms": float(np.percentile(times, 50)), "episode_reloads": len(times)}


def _live_step(client: Any, session: Any, drags: int) -> dict[str, Any]:
    from server.viewer.scene import ROOT

    goal = f"{ROOT}/live/goal_control"
    client.click("Start live policy")
    client.wait_for(
        lambda: goal in client.transform_controls, timeout=120, what="the goal's transform controls"
    )
    live = session.live.live
    client.set_value("live steps/s", 60)
    client.wait_for(lambda: int(session.live.fps.value) == 60, what="60 live steps/s")
    image = client.find("live camera o_t")
    rng = np.random.default_rng(0)
    to_image = []
    for _ in range(drags):
        target = live.env.initial_gripper_pos + rng.uniform(-0.15, 0.15, size=3)
        before, started = image.updates, live.episodes_started
        sent = client.drag(goal, tuple(target))
        client.wait_for(lambda b=before: image.updates > b, timeout=30, what="a live image")
        to_image.append((image.updated_at - sent) * 1000.0)
        client.wait_for(
            lambda s=started: live.episodes_started > s and live.done,
            timeout=120,
            what="the live episode's end",
        )
    steps = live.step_ms[:]
    session.live.stop()
    return {
        "live_policy_step_ms": float(np.percentile(steps, 95)),
        "live_policy_step_p50_ms": float(np.percentile(steps, 50)),
        "live_policy_step_max_ms": float(np.max(steps)),
        "live_policy_steps": len(steps),
        "live_drag_to_image_ms": float(np.percentile(to_image, 50)),
        "live_drags": drags,
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Measure and write results/viewer.{json,md}; return the figures."""
    from benchmarks.viewer_demo import build_demo_db, serve_dashboard, wait_ready
    from benchmarks.viser_client import ViserWsClient
    from server.viewer.app import ViewerApp

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="april-viewer-bench-") as tmp:
        pcfg = PerceptionConfig(n=8, m=6, epochs=1)  # the default network size; timing, not quality
        t = time.perf_counter()
        n_eps = 3 if quick else 6
        demo = build_demo_db(
            Path(tmp), episodes=n_eps, max_steps=50, noise=0.7, oracle_scale=0.0, perception_cfg=pcfg
        )
        log.info("viewer bench: demo database in %.1fs", time.perf_counter() - t)
        run_id = demo.perceived_run
        eps = demo.episodes[run_id]
        with serve_dashboard(demo) as app:
            handle = app.state.viewer
            viewer: ViewerApp = handle.app
            tab = "viewerbench01"
            with ViserWsClient(
                handle.url, headers=handle.headers, search=f"?run={run_id}&episode={eps[0]}&tab={tab}"
            ) as client:
                (session,) = wait_ready(viewer, 1)
                client.wait_for(lambda: any(g.label == "gx (m)" for g in client.gui.values()), what="sliders")
                out = _slider_latency(client, session, moves=40 if quick else 200)
                out.update(_playback_fps(client, session))
                out.update(_episode_switch(app, client, session, run_id, eps, rounds=2 if quick else 4))
                out.update(_live_step(client, session, drags=2 if quick else 5))
            out.update(_episode_reload(handle, run_id, eps, count=2 if quick else 4))
    out["load_avg_1m"] = {"start": load0, "end": os.getloadavg()[0]}
    out["decoder"] = f"n={pcfg.n}, m={pcfg.m}, channels={list(pcfg.channels)}, 64×64"
    out["targets"] = {
        "slider_p95_ms": TARGET_SLIDER_P95_MS,
        "playback_fps": TARGET_PLAYBACK_FPS,
        "episode_switch_ms": TARGET_SWITCH_MS,
        "live_policy_step_ms": TARGET_LIVE_STEP_MS,
    }
    out["met"] = {
        "slider_p95_ms": out["slider_p95_ms"] <= TARGET_SLIDER_P95_MS,
        "playback_fps": out["playback_fps"] >= TARGET_PLAYBACK_FPS,
        "episode_switch_ms": out["episode_switch_ms"] <= TARGET_SWITCH_MS,
        "live_policy_step_ms": out["live_policy_step_ms"] <= TARGET_LIVE_STEP_MS,
    }
    rows = [
        {
            "figure": "slider update → decoded image at the client, p95 (ms)",
            "value": out["slider_p95_ms"],
            "target": f"≤ {TARGET_SLIDER_P95_MS:g}",
        },
        {"figure": "  p50 (ms)", "value": out["slider_p50_ms"], "target": ""},
        {"figure": "  server part only, p95 (ms)", "value": out["slider_server_p95_ms"], "target": ""},
        {
            "figure": f"playback of a {out['playback_steps']}-step episode, fps setting 60 (frames/s)",
            "value": out["playback_fps"],
            "target": f"≥ {TARGET_PLAYBACK_FPS:g}",
        },
        {
            "figure": "episode switch in the open tab (POST /api/viewer/show → label + first image), p95 (ms)",
            "value": out["episode_switch_ms"],
            "target": f"≤ {TARGET_SWITCH_MS:g}",
        },
        {"figure": "  p50 (ms)", "value": out["episode_switch_p50_ms"], "target": ""},
        {
            "figure": "  slowest first visit of an episode (ms)",
            "value": out["episode_switch_first_ms"],
            "target": "",
        },
        {
            "figure": "  old way: a new tab connection at the episode, p50 (ms; without the browser reloading the page)",
            "value": out["episode_reload_ms"],
            "target": "",
        },
        {
            "figure": "live policy step (act → env step + render → encode → decode → draw), p95 (ms)",
            "value": out["live_policy_step_ms"],
            "target": f"≤ {TARGET_LIVE_STEP_MS:g}",
        },
        {"figure": "  p50 (ms)", "value": out["live_policy_step_p50_ms"], "target": ""},
        {
            "figure": "  goal drag sent → first live image at the client, p50 (ms)",
            "value": out["live_drag_to_image_ms"],
            "target": "",
        },
    ]
    load = out["load_avg_1m"]
    body = (
        markdown_table(rows)
        + f"\nOne client over a real websocket (viser's protocol, `benchmarks/viser_client.py`) to the real "
        f"dashboard (HTTP for the episode switch); decoder {out['decoder']}; {out['slider_moves']} slider "
        f"moves, {out['episode_switches']} switches over {out['episode_switch_episodes']} episodes, "
        f"{out['live_policy_steps']} live steps over {out['live_drags']} goal drags. The old way's figure "
        "leaves out the browser's own reload of viser's page (script, WebGL, the whole scene sent again), "
        "which is what made it slow on a busy machine; tests/viewer/test_browser.py times the new switch in "
        "Chromium, click to label drawn, and prints it"
        + (" (quick)" if quick else "")
        + f". Load average (1 min) {load['start']:.1f} at the start, {load['end']:.1f} at the end, on "
        f"{os.cpu_count()} cores.\n"
    )
    name = "viewer_quick" if quick else "viewer"  # a smoke run never replaces the real figures
    write_results(name, out, body, title="3-D viewer: slider latency, playback, episode switch, live policy")
    print(body)  # noqa: T201 - the benchmark's table, printed as the CLI promises
    return out
