"""Issue 26: a decoder that draws what its latent holds — the goal sphere, where the goal dims say.

One short seeded fit (tests/support/goal_decoder.py: `reach`, n = m = 6, ω = 1, 1,500 frames,
10 epochs of eq. 9's plain L1) with its drawing decoder (``perception.draw_epochs``: the fit's
decoder copied and trained on the frozen latents under the default draw pixel weights), read on
held-out frames of other resets and goals:

- it draws the goal: many of the input's goal-coloured pixels are goal-coloured in the
  reconstruction, and hardly any red is drawn away from the sphere, while the fit's own decoder
  (``drawn=False``) draws none;
- sweeping a goal dim (gx, gy, gz) over its training range moves the decoded sphere forward along
  the image direction that world axis takes, step after step.

Figures (this fit, 2026-12-18): recall 0.49 (the fit's own decoder 0.0), red drawn away from the
sphere 0.9 px a frame (own 0), monotonic sweeps 12 of 18, at least 3 per goal dim (own: 0 of 18, it
draws no sphere to move). With 3 drawing epochs (half the steps of a default run's) recall was 0.16
and 6 of 18 sweeps: both tests fail there.
"""

from __future__ import annotations

import numpy as np
import pytest

from april.decoder_checks import GOAL_DIMS
from tests.support.goal_decoder import drawing_figures, goal_decoder, goal_sweep, monotonic

MIN_RECALL = 0.4  # measured 0.49; the fit's own decoder draws 0
MAX_FAR_PX = 1.5  # red pixels a frame away from the sphere (measured 0.9); the input shows ≈ 8 goal pixels
SWEEP_LATENTS = 6
MIN_MONOTONIC = 0.5  # share of the 18 sweeps (3 goal dims × 6 latents) that move the sphere forward


@pytest.fixture(scope="module")
def decoder():
    return goal_decoder()


def test_the_decoder_draws_the_goal_where_the_input_shows_it(decoder) -> None:
    model, frames = decoder.model, decoder.frames
    figures = drawing_figures(frames, model.decode(model.encode(frames)))
    own = drawing_figures(frames, model.decode(model.encode(frames), drawn=False))
    print(f"goal drawing ({decoder.drawing}, fit {decoder.fit_s:.0f} s): {figures}; own decoder {own}")  # noqa: T201
    assert figures["input_px"] > 4  # the held-out frames show the goal (≈ 8 pixels a frame)
    assert figures["recall"] >= MIN_RECALL, figures
    assert figures["far_px"] <= MAX_FAR_PX, figures
    assert own["recall"] < 0.05  # the fit's own decoder, eq. 9's plain mean, leaves the goal out


def test_sweeping_a_goal_dim_moves_the_drawn_sphere_along_its_image_direction(decoder) -> None:
    model = decoder.model
    pick = np.linspace(0, len(decoder.frames) - 1, SWEEP_LATENTS).astype(int)
    latents = model.encode(decoder.frames[pick])
    forward = {d: [] for d in GOAL_DIMS}
    for d in GOAL_DIMS:
        for z in latents:
            _, positions = goal_sweep(model, z, d, decoder.directions[d])
            forward[d].append(monotonic(positions))
    share = float(np.mean([ok for oks in forward.values() for ok in oks]))
    per_dim = {d: sum(oks) for d, oks in forward.items()}
    print(f"monotonic sweeps: {share:.2f} of {len(GOAL_DIMS) * SWEEP_LATENTS}, per goal dim {per_dim}")  # noqa: T201
    assert share >= MIN_MONOTONIC, per_dim
    assert all(n >= 2 for n in per_dim.values()), per_dim  # every goal axis moves it, not one alone
