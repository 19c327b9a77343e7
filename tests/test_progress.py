"""The run's progress only moves forward, weighted by measured phase cost, and ends "done" (issue 22)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from april import metrics as M
from april.config import load_config
from april.pipeline import run

TINY = {
    "threads": 1,
    "budget": {
        "iterations": 3,
        "imagined_per_iter": 8,
        "updates_per_iter": 2,
        "eval_episodes": 2,
        "eval_every_episodes": 3,
    },
    "explore": {"episodes": 2, "perception_episodes": 1, "goal_resamples": 1},
    "perception": {"epochs": 2},
    "gp": {"train_iters": 10},
}


def test_run_fraction_adds_the_shares_of_the_phases_before() -> None:
    assert M.run_fraction(M.SHARES_PERCEIVED, M.PHASE_EXPLORE, 0.0) == 0.0
    assert M.run_fraction(M.SHARES_PERCEIVED, M.PHASE_EXPLORE, 1.0) == pytest.approx(0.25)
    assert M.run_fraction(M.SHARES_PERCEIVED, M.PHASE_FIT_PERCEPTION, 0.5) == pytest.approx(0.27 + 0.175)
    # imagine, relabel and update share the loop
    for phase in (M.PHASE_IMAGINE, M.PHASE_RELABEL, M.PHASE_UPDATE):
        assert M.run_fraction(M.SHARES_PERCEIVED, phase, 0.5) == pytest.approx(0.62 + 0.15)
    assert M.run_fraction(M.SHARES_GT, M.PHASE_UPDATE, 1.0) == pytest.approx(0.95)
    assert M.run_fraction(M.SHARES_GT, M.PHASE_FIT_PERCEPTION, 1.0) == pytest.approx(0.10)
    assert M.run_fraction(M.SHARES_GT, M.PHASE_DONE, 0.0) == 1.0
    assert M.run_fraction(M.SHARES_GT, M.PHASE_EVALUATE, 7.0) == pytest.approx(1.0)  # clamped to the phase
    assert M.run_fraction(M.SHARES_GT, M.PHASE_EXPLORE, float("nan")) == 0.0
    for shares in (M.SHARES_PERCEIVED, M.SHARES_GT, M.SHARES_LATENT):
        assert sum(s for _, s in shares) == pytest.approx(1.0)


def test_progress_never_goes_back_and_a_new_run_starts_again() -> None:
    sink = M.MemorySink()
    progress = M.Progress(sink, M.SHARES_PERCEIVED)
    progress(M.PHASE_EXPLORE, 0.0, "start")
    progress.of(M.PHASE_FIT_PERCEPTION)(1.0, "fitted")
    progress(M.PHASE_UPDATE, 0.5)
    progress(M.PHASE_FIT_PERCEPTION, 0.5, "fine-tune epoch 1/2")  # a fine-tune in the loop
    progress(M.PHASE_DONE, 1.0)
    fractions = [f for _, f, _ in sink.phases]
    assert fractions == pytest.approx([0.0, 0.62, 0.77, 0.77, 1.0])
    assert sink.phases[3] == (M.PHASE_FIT_PERCEPTION, pytest.approx(0.77), "fine-tune epoch 1/2")
    again = M.Progress(sink, M.SHARES_GT)  # the same sink, the next run: from 0 again
    again(M.PHASE_EXPLORE, 0.0)
    again(M.PHASE_EXPLORE, 1.0)
    assert [f for _, f, _ in sink.phases[-2:]] == pytest.approx([0.0, 0.05])


def test_eta_and_the_console_bar() -> None:
    assert M.eta_seconds(30.0, 0.25) == pytest.approx(90.0)
    assert M.eta_seconds(30.0, 1.0) == 0.0
    assert M.eta_seconds(30.0, 0.001) is None
    assert M.fmt_duration(90) == "1 m 30 s" and M.fmt_duration(42.4) == "42 s" and M.fmt_duration(None) == "–"
    assert M.fmt_duration(7440) == "2 h 04 m"
    bar = M.ConsoleSink("t")
    bar.progress(M.PHASE_EXPLORE, 0.5)
    bar.progress(M.PHASE_IMAGINE, 0.2)  # lower: the bar stays
    assert bar.fraction == 0.5 and bar.left.endswith(" left")
    time.sleep(0.01)
    bar.progress(M.PHASE_DONE, 1.0)
    assert bar.fraction == 1.0 and bar.left == "done"
    bar.close()


@pytest.mark.parametrize("input_", ["gt", "perceived", "latent"])
def test_a_real_small_run_moves_only_forward_and_ends_done(input_: str, tmp_path: Path) -> None:
    from april.variants import uses_latent_policy

    over = {"input": "perceived", "perception": {"epochs": 2, "n": 8, "m": 6}} if input_ == "latent" else {}
    cfg = load_config(None, {**TINY, "input": input_, **over})
    assert uses_latent_policy(cfg) == (input_ == "latent")
    sink = M.MemorySink()
    run(cfg, sink, tmp_path)
    fractions = [f for _, f, _ in sink.phases]
    assert fractions == sorted(fractions), sink.phases
    assert sink.phases[-1][0] == M.PHASE_DONE and fractions[-1] == 1.0
    assert all(p != M.PHASE_EVALUATE or f < 1.0 for p, f, _ in sink.phases)
    shares = {"gt": M.SHARES_GT, "perceived": M.SHARES_PERCEIVED, "latent": M.SHARES_LATENT}[input_]
    # the loop starts where explore, fit_gp and fit_perception's shares end
    first_loop = next(f for p, f, _ in sink.phases if p == M.PHASE_IMAGINE)
    assert first_loop == pytest.approx(sum(s for _, s in shares[:3]))
    if input_ != "gt":  # the auto-encoder's epochs climb through its share, not the whole bar
        start = 0.27  # explore and fit_gp first, for every input (one loop)
        fit = [f for p, f, m in sink.phases if p == M.PHASE_FIT_PERCEPTION and m.startswith("epoch")]
        drawing = [
            f for p, f, m in sink.phases if p == M.PHASE_FIT_PERCEPTION and m.startswith("drawing decoder")
        ]
        assert fit and drawing and min(fit) > start and max(fit) < min(drawing)  # then the drawing decoder's
        assert max(drawing) == pytest.approx(start + 0.35)
