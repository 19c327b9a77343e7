"""Issue 26 in the viewer: with a goal-drawing decoder the goal sliders move a red sphere in the
decoded image the panel shows (the browser sees the same: test_goal_browser.py).

The decoder is tests/support/goal_decoder.py's (a short default fit, its drawing decoder); the
sliders start at φ_enc of the first frame of an oracle episode on `reach`, as the viewer's do when
it opens an episode, and each goal slider is set at a quarter, the middle and three quarters of its
range: the shown image's red pixels (the goal's colour rule, :mod:`april.decoder_checks`) are there
each time and their centroid moves forward along the image direction of that world axis.
"""

from __future__ import annotations

import numpy as np
import pytest

from april.config import EnvConfig
from april.decoder_checks import GOAL_DIMS, centroid, goal_mask
from april.envs import make
from benchmarks.viewer_demo import oracle_record
from server.viewer.playback import UPSCALE
from server.viewer.scene import build_scene
from server.viewer.sliders import LatentSliders
from tests.support.goal_decoder import goal_decoder

FRACTIONS = (0.25, 0.5, 0.75)  # of each goal slider's range
MIN_RED_PX = 2  # of the 64² image: a sphere is drawn (the input shows ≈ 8)
MIN_STEP_PX = 1.0  # forward along the axis's image direction between two settings (64² pixels)


def shown_sphere(sliders: LatentSliders, direction: np.ndarray) -> tuple[int, float | None]:
    """(red pixels, centroid along ``direction``) of the image the panel shows, in 64² pixels."""
    mask = goal_mask(sliders.decoded()[::UPSCALE, ::UPSCALE])
    c = centroid(mask)
    return int(mask.sum()), None if c is None else float(c @ direction)


@pytest.fixture(scope="module")
def decoder():
    return goal_decoder()


@pytest.fixture
def sliders(viser_server, decoder):
    env = make("reach", render=False)
    env.reset(seed=0)
    scene = build_scene(viser_server.scene, env.model, env.data, env.cfg.camera)
    frame = oracle_record(EnvConfig(max_steps=12), seed=100).frames[0]  # the demo's first episode
    sl = LatentSliders(
        viser_server.gui,
        scene,
        decoder.model,
        blank=np.zeros((64, 64, 3), np.uint8),
        current_frame=lambda: frame,
    )
    sl.encode_current()
    return sl


@pytest.mark.parametrize("dim", GOAL_DIMS)
def test_a_goal_slider_moves_the_red_sphere_the_viewer_shows(sliders, decoder, dim: int) -> None:
    slider = sliders.sliders[dim]
    start = sliders.latent()
    seen = []
    for f in FRACTIONS:
        slider.value = float(slider.min + f * (slider.max - slider.min))  # what a drag does
        seen.append(shown_sphere(sliders, decoder.directions[dim]))
    print(f"goal dim {dim}: (red px, position) at {FRACTIONS} of the range: {seen}")  # noqa: T201
    assert all(n >= MIN_RED_PX for n, _ in seen), seen
    pos = [p for _, p in seen]
    assert all(b - a >= MIN_STEP_PX for a, b in zip(pos, pos[1:], strict=False)), seen
    np.testing.assert_array_equal(
        np.delete(sliders.latent(), dim), np.delete(start, dim)
    )  # only that dim moved
