"""The viewer over the wire: a real SQLite database written by the server's sink, a real viser
server, and clients speaking viser's websocket protocol (the browser test is test_browser.py)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from benchmarks.viewer_demo import wait_ready
from benchmarks.viser_client import ViserWsClient
from server.settings import Settings
from server.viewer.app import parse_query, start_viewer
from server.viewer.source import DatabaseSource


@pytest.fixture
def viewer(demo):
    settings = Settings(database_url=demo.database_url, artifacts_dir=demo.artifacts_dir, viser_port=0)
    handle = start_viewer(settings)
    yield handle
    handle.stop()


def test_parse_query() -> None:
    assert parse_query("?run=3&episode=17") == (3, 17)
    assert parse_query("?run=3") == (3, None)
    assert parse_query("") == (None, None)
    assert parse_query("?run=x&episode=") == (None, None)


def test_database_source_reads_what_the_server_wrote(demo) -> None:
    src = DatabaseSource(demo.database_url, demo.artifacts_dir)
    runs = {r.id: r for r in src.runs()}
    assert set(runs) == {demo.gt_run, demo.perceived_run}
    eps = src.episodes(demo.perceived_run)
    assert [e.id for e in eps if e.phase != "live"] == demo.episodes[
        demo.perceived_run
    ]  # live: recorded by tests
    first = src.episode(eps[0].id)
    assert first.frames is not None and first.frames.shape == (len(first.qpos), 64, 64, 3)
    assert src.episode(eps[1].id).frames is None  # stored without frames
    assert len(first.perceived[0]) == 8
    assert src.artifact(demo.perceived_run, "perception.pt") is not None
    assert src.artifact(demo.gt_run, "perception.pt") is None


def test_start_viewer_reads_back_the_port_it_got(demo) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        settings = Settings(database_url=demo.database_url, artifacts_dir=demo.artifacts_dir, viser_port=port)
        handle = start_viewer(settings)
        try:
            assert handle.port != port and handle.port > 0
            assert handle.url == f"http://127.0.0.1:{handle.port}"
        finally:
            handle.stop()


def test_each_client_has_its_own_run_episode_and_sliders(viewer, demo) -> None:
    gt_ep = demo.episodes[demo.gt_run][1]
    with (
        ViserWsClient(viewer.url, headers=viewer.headers, search=f"?run={demo.gt_run}&episode={gt_ep}") as a,
        ViserWsClient(viewer.url, headers=viewer.headers, search=f"?run={demo.perceived_run}") as b,
    ):
        sessions = wait_ready(viewer.app, 2)
        by_run = {s.run.id: s for s in sessions}
        sa, sb = by_run[demo.gt_run], by_run[demo.perceived_run]
        assert sa.playback.view is not None and sb.playback.view is not None
        assert next(k for k, v in sa._eps.items() if v == gt_ep) == sa.episode_pick.value
        assert sb.episode_pick.value.endswith(f"(id {demo.episodes[demo.perceived_run][0]})")
        # the gt run has no decoder, and says so; the perceived one has n sliders
        assert sa.sliders.sliders == [] and "ground-truth" in sa.sliders.note.content
        assert len(sb.sliders.sliders) == 8
        # frames missing from the gt run's second episode were rendered from its recorded state
        assert sa.playback.view.frames is not None
        # b's reconstruction comes from the run's decoder
        assert sb.playback.view.recon is not None and sb.playback.view.imagined is not None

        a.wait_for(lambda: any(g.label == "x (m)" for g in b.gui.values()), what="b's sliders")
        assert not any(g.label == "x (m)" for g in a.gui.values())
        image = b.find("decoded φ_dec(z)")
        before = image.updates
        decoded_before = sb.sliders.decoded().copy()
        x = b.find("x (m)")
        assert sb.sliders._anchor is not None  # the sliders started at φ_enc of the first frame
        np.testing.assert_allclose(
            sb.sliders.latent(),
            np.clip(
                sb.decoder.encode(sb.playback.view.frames[:1])[0],
                *np.array([(s.min, s.max) for s in sb.sliders.sliders]).T,
            ),
            rtol=0,
            atol=max(float(s.step) for s in sb.sliders.sliders) / 2 + 1e-9,  # snapped to the slider's step
        )
        lo, hi, now = float(x.props["min"]), float(x.props["max"]), float(sb.sliders.sliders[0].value)
        far = hi if hi - now > now - lo else lo
        b.set_value("x (m)", far)
        # the slider's value lands before its callback decodes, and the image may be re-sent for another
        # reason first: wait for the decoded image itself to change (10 s at most)
        b.wait_for(lambda: image.updates > before, what="the decoded image")
        b.wait_for(
            lambda: np.abs(sb.sliders.decoded().astype(int) - decoded_before.astype(int)).sum() > 0,
            what="a new decoded image",
        )
        assert float(sb.sliders.sliders[0].value) == pytest.approx(far)
        # dragging b's timestep slider moves b's arm to that step
        b.set_value("timestep", 2)
        b.wait_for(lambda: sb.playback.t == 2, what="b at step 2")
        np.testing.assert_allclose(sb.scene.gripper.position, sb.playback.view.gripper[2])
        # a's playback runs to its end; b's stays where it was
        a.set_value("fps", 60)
        a.click("controls", "play / pause")
        a.wait_for(
            lambda: sa.playback.t == sa.playback.view.steps and not sa.playback.playing, what="a at its end"
        )
        assert sb.playback.t == 2
        assert sb.run.id == demo.perceived_run and sa.run.id == demo.gt_run

        # picking b's second episode in the page loads it (from step 0)
        second = demo.episodes[demo.perceived_run][1]
        label = next(k for k, v in sb._eps.items() if v == second)
        b.set_value("episode", label)
        b.wait_for(lambda: sb.playback.view.record.index == 101 and sb.playback.t == 0, what="episode 2")
        assert sb.playback.view.frames is not None  # stored without frames: rendered for the viewer
        # switching b to the other run rebuilds its panel: no sliders there
        b.set_value("run", sa.run.label)
        b.wait_for(
            lambda: sb.run.id == demo.gt_run and sb.sliders is not None and sb.sliders.sliders == [],
            what="switch",
        )


def test_a_viewer_over_records_held_in_memory() -> None:
    from april.config import RunConfig
    from server.viewer.app import ViewerApp
    from tests.support.viewer import MemorySource
    from tests.viewer.conftest import drive_oracle

    src = MemorySource()
    old = src.add_run(RunConfig(name="older"))
    new = src.add_run(RunConfig(name="newer"))
    rec, _, _ = drive_oracle("reach", seed=7)
    ep = src.add_episode(new, rec)
    assert src.episodes(old) == [] and [e.id for e in src.episodes(new)] == [ep]
    app = ViewerApp(src, port=0)
    try:
        with ViserWsClient(app.url, headers=app.headers) as c:  # no query: the newest run, its first episode
            (s,) = wait_ready(app, 1)
            assert s.run.id == new and s.playback.view.record is rec
            c.wait_for(lambda: any(g.label == "timestep" for g in c.gui.values()), what="the panel")
            assert "ground-truth" in s.sliders.note.content
    finally:
        app.stop()


def test_a_damaged_network_file_is_named_not_raised(demo, tmp_path) -> None:
    """A run whose perception.pt / policy.pt is truncated or not a torch file at all: the viewer
    says which file cannot be read and what to do (no traceback in a callback); the file restored,
    the decoder loads."""
    from server.viewer.app import PERCEPTION_ARTIFACT, POLICY_ARTIFACT, _Models
    from tests.support.viewer import MemorySource

    real = DatabaseSource(demo.database_url, demo.artifacts_dir)
    run = real.run(demo.perceived_run)
    good = real.artifact(demo.perceived_run, PERCEPTION_ARTIFACT)
    assert run is not None and good is not None
    src = MemorySource()
    run_id = src.add_run(run.config, name="damaged")
    damaged = tmp_path / PERCEPTION_ARTIFACT
    policy = tmp_path / POLICY_ARTIFACT
    policy.write_bytes(b"not a torch file")
    src._artifacts[(run_id, POLICY_ARTIFACT)] = policy
    src._artifacts[(run_id, PERCEPTION_ARTIFACT)] = damaged
    data = good.read_bytes()
    models = _Models(src)
    info = src.run(run_id)
    assert info is not None
    for cut in (data[: len(data) // 2], b"\x00" * 64):
        damaged.write_bytes(cut)
        model, why = models.decoder(info)
        assert model is None
        assert (
            f"`{PERCEPTION_ARTIFACT}` ({len(cut)} bytes) cannot be read" in why and "Restore the file" in why
        )
    agent, why = models.policy(info)
    assert agent is None and f"`{POLICY_ARTIFACT}` (16 bytes) cannot be read" in why
    damaged.write_bytes(data)  # restored: no failure was cached
    model, why = models.decoder(info)
    assert model is not None and why == ""
