"""Latent sliders: slider → decoder → image, the markers, encode-this-frame and reset."""

from __future__ import annotations

import threading

import numpy as np

from april.envs import make
from server.viewer.playback import upscale
from server.viewer.scene import build_scene
from server.viewer.sliders import LatentSliders, slider_ranges


def _scene(server):
    env = make("reach", render=False)
    env.reset(seed=0)
    return build_scene(server.scene, env.model, env.data, env.cfg.camera)


def test_slider_names_and_ranges_follow_the_decoder(small_perception) -> None:
    model, _ = small_perception
    ranges = slider_ranges(model)
    assert [r[0] for r in ranges] == [
        "x (m)",
        "y (m)",
        "z (m)",
        "gx (m)",
        "gy (m)",
        "gz (m)",
        "aux z6",
        "aux z7",
    ]
    for i in range(6):
        np.testing.assert_allclose(ranges[i][1:], model.semantic_range[i])
    for i in (6, 7):
        mu, sd = model.latent_mean[i], model.latent_std[i]
        np.testing.assert_allclose(ranges[i][1:], (mu - 3 * sd, mu + 3 * sd))


def test_a_semantic_slider_changes_the_image_and_the_same_latent_gives_the_same_image(
    viser_server, small_perception
) -> None:
    model, _ = small_perception
    scene = _scene(viser_server)
    frame = make("reach").reset(seed=3)[0]["image"]
    sl = LatentSliders(
        viser_server.gui, scene, model, blank=np.zeros((64, 64, 3), np.uint8), current_frame=lambda: frame
    )
    z = sl.encode_current()
    first = sl.decoded().copy()
    clipped = np.clip(z, [s.min for s in sl.sliders], [s.max for s in sl.sliders])
    steps = np.array([float(s.step) for s in sl.sliders])
    assert np.all(np.abs(sl.latent() - clipped) <= steps / 2 + 1e-9)  # φ_enc, snapped to each slider's step
    np.testing.assert_array_equal(first, upscale(model.decode(sl.latent()[None])[0]))
    np.testing.assert_allclose(scene.perceived_gripper.position, sl.latent()[:3])
    np.testing.assert_allclose(scene.perceived_goal.position, sl.latent()[3:6])

    gx = sl.sliders[3]
    target = gx.min if gx.value - gx.min > gx.max - gx.value else gx.max
    gx.value = target  # a change of one semantic slider (the goal's x) ...
    moved = sl.decoded().copy()
    assert np.abs(moved.astype(int) - first.astype(int)).sum() > 0  # ... changes the image
    assert scene.perceived_goal.position[0] == target  # ... and moves its marker

    sl.reset()  # back to the encoded frame: the same latent gives the same image
    np.testing.assert_array_equal(sl.decoded(), first)
    sl.set_latent(sl.latent())
    np.testing.assert_array_equal(sl.decoded(), first)


def test_concurrent_slider_updates_coalesce_to_the_latest_values(viser_server, small_perception) -> None:
    model, _ = small_perception
    sl = LatentSliders(viser_server.gui, _scene(viser_server), model, blank=np.zeros((64, 64, 3), np.uint8))
    before = sl.decodes
    x = sl.sliders[0]
    values = np.linspace(x.min, x.max, 40)
    threads = []
    for v in values:
        x._impl.value = float(v)  # what a client's drag does before viser calls the callback
        th = threading.Thread(target=sl.refresh)
        th.start()
        threads.append(th)
    for th in threads:
        th.join()
    assert 1 <= sl.decodes - before <= len(values)
    np.testing.assert_array_equal(sl.decoded(), upscale(model.decode(sl.latent())))


def test_without_a_decoder_the_panel_says_why(viser_server) -> None:
    sl = LatentSliders(
        viser_server.gui,
        _scene(viser_server),
        None,
        blank=np.zeros((64, 64, 3), np.uint8),
        reason="no decoder: gt input",
    )
    assert sl.sliders == [] and sl.image is None
    assert sl.note.content == "no decoder: gt input"
    assert sl.encode_current() is None
