"""`april bench viewer`: latent-slider latency and playback frame rate, through a real viser client.

Builds a small real dashboard database (:mod:`benchmarks.viewer_demo`: the server's own sink, a
perceived-input run with a decoder of the default size and a fitted GP, 50-step episodes), starts
the viewer, and drives it over its websocket exactly as a browser tab does
(:class:`~benchmarks.viser_client.ViserWsClient`).

- ``slider_p95_ms``: a semantic slider is moved (one ``GuiUpdateMessage``, as a drag step sends)
  and the time until the decoded image's update arrives back at the client is taken; the next move
  is sent after it arrives. This round trip contains the server's "update arrived → image sent"
  plus loopback transfer, so it bounds the target's quantity from above. ``slider_server_p95_ms``
  is the server-side part alone (slider callback → image queued), from the session's own clock.
- ``playback_fps``: with the fps control at its maximum (60), a 50-step episode is played and the
  rate at which step updates (the timestep value) arrive at the client is measured, first to last.

Writes results/viewer.json (keys ``slider_p95_ms``, ``playback_fps``, …) and results/viewer.md.
"""

from __future__ import annotations

import logging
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


def run(quick: bool = False) -> dict[str, Any]:
    """Measure and write results/viewer.{json,md}; return the figures."""
    from benchmarks.viewer_demo import build_demo_db
    from benchmarks.viser_client import ViserWsClient
    from server.settings import Settings
    from server.viewer.app import start_viewer

    with tempfile.TemporaryDirectory(prefix="april-viewer-bench-") as tmp:
        pcfg = PerceptionConfig(n=8, m=6, epochs=1)  # the default network size; timing, not quality
        t = time.perf_counter()
        demo = build_demo_db(
            Path(tmp), episodes=1, max_steps=50, noise=0.7, oracle_scale=0.0, perception_cfg=pcfg
        )
        log.info("viewer bench: demo database in %.1fs", time.perf_counter() - t)
        settings = Settings(database_url=demo.database_url, artifacts_dir=demo.artifacts_dir, viser_port=0)
        handle = start_viewer(settings)
        try:
            ep = demo.episodes[demo.perceived_run][0]
            with ViserWsClient(
                handle.url, headers=handle.headers, search=f"?run={demo.perceived_run}&episode={ep}"
            ) as client:
                (session,) = handle.app.wait_ready(1)
                client.wait_for(lambda: any(g.label == "gx (m)" for g in client.gui.values()), what="sliders")
                out = _slider_latency(client, session, moves=40 if quick else 200)
                out.update(_playback_fps(client, session))
        finally:
            handle.stop()
    out["decoder"] = f"n={pcfg.n}, m={pcfg.m}, channels={list(pcfg.channels)}, 64×64"
    out["targets"] = {"slider_p95_ms": TARGET_SLIDER_P95_MS, "playback_fps": TARGET_PLAYBACK_FPS}
    out["met"] = {
        "slider_p95_ms": out["slider_p95_ms"] <= TARGET_SLIDER_P95_MS,
        "playback_fps": out["playback_fps"] >= TARGET_PLAYBACK_FPS,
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
    ]
    body = (
        markdown_table(rows)
        + f"\nOne client over a real websocket (viser's protocol, `benchmarks/viser_client.py`); decoder "
        f"{out['decoder']}; {out['slider_moves']} slider moves" + (" (quick)" if quick else "") + ".\n"
    )
    write_results("viewer", out, body, title="3-D viewer: slider latency and playback rate")
    print(body)  # noqa: T201 - the benchmark's table, printed as the CLI promises
    return out
