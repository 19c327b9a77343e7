"""§3.2's fine-tuning on RL simulator frames, and resuming a latent-input run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from april import metrics as M
from april.config import ConfigError, load_config
from april.envs.dataset import Dataset
from april.metrics import MemorySink
from april.perception import ARTIFACT_MODEL
from april.pipeline import CHECKPOINT, EXPLORE_DATA, FINAL, run

torch.set_num_threads(1)

SMALL_AE = {"channels": [8, 8, 8, 8], "hidden": 32, "epochs": 1, "finetune_epochs": 1}


def _cfg(**over: object):
    tree = {
        "threads": 1,
        "input": "perceived",
        "explore": {"episodes": 2, "perception_episodes": 1, "goal_resamples": 0},
        "gp": {"train_iters": 10},
        "perception": {"n": 8, "m": 6, "omega": 1.0, "finetune": True, "finetune_every": 1, **SMALL_AE},
        "budget": {
            "iterations": 3,
            "imagined_per_iter": 8,
            "sim_per_iter": 1,
            "max_sim_episodes": 6,
            "updates_per_iter": 2,
            "eval_episodes": 2,
            "checkpoint_every": 1,
        },
    }
    for dotted, value in over.items():
        node = tree
        *head, last = dotted.split("__")
        for k in head:
            node = node[k]
        node[last] = value
    return load_config(None, tree)


def _perc_steps(sink: MemorySink) -> list[int]:
    return [s for k, _, s in sink.metrics if k == M.PERC_LOSS]


def test_finetune_without_rl_frames_is_refused_at_the_field() -> None:
    with pytest.raises(ConfigError, match=r"^perception\.finetune: .*budget\.sim_per_iter"):
        _cfg(budget__sim_per_iter=0)
    with pytest.raises(ConfigError, match=r"^perception\.finetune: .*max_sim_episodes"):
        _cfg(budget__max_sim_episodes=2)


def test_latent_run_fine_tunes_on_rl_frames_and_re_encodes(tmp_path: Path) -> None:
    sink = MemorySink()
    final = run(_cfg(), sink, tmp_path)
    summary = json.loads((tmp_path / FINAL).read_text())
    assert summary["finetunes"] == 2  # after iterations 1 and 2 (never after the last)
    # the fit logs epoch 0 and its error at 1; fine-tune k continues at 2 + 2(k-1)
    assert _perc_steps(sink) == [0, 2, 4]
    assert any(k == M.PERC_ERR_PREFIX + "gx" and s == 5 for k, _, s in sink.metrics)
    assert summary["counts"]["sim_episodes"] == 6 and final[M.FINAL_SIM_EPISODES] == 6.0
    phases = [m for p, _, m in sink.phases if p == M.PHASE_FIT_PERCEPTION]
    assert "fine-tune 2 on 2 RL episodes" in phases
    assert (tmp_path / ARTIFACT_MODEL).exists()


class Interrupt(Exception):
    pass


class DiesAtIteration(MemorySink):
    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        super().progress(phase, fraction, message)
        if phase == M.PHASE_IMAGINE and message.startswith(f"iteration {self.n}/"):
            raise Interrupt


def test_an_interrupted_latent_run_resumes_with_its_encoder(tmp_path: Path) -> None:
    cfg = _cfg(perception__finetune=False)
    with pytest.raises(Interrupt):
        run(cfg, DiesAtIteration(3), tmp_path)
    ckpt = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    assert ckpt["iteration"] == 2 and ckpt["counts"]["sim_episodes"] == 5
    encoder = (tmp_path / ARTIFACT_MODEL).read_bytes()
    sink = MemorySink()
    final = run(cfg, sink, tmp_path, resume=True)
    assert [m for p, _, m in sink.phases if p == M.PHASE_IMAGINE] == ["iteration 3/3"]
    assert _perc_steps(sink) == []  # the auto-encoder was read back, not fitted again
    assert (tmp_path / ARTIFACT_MODEL).read_bytes() == encoder
    assert final[M.FINAL_SIM_EPISODES] == 6.0  # 2 + 1 explore (the 1 for the AE only) + 2 before + 1 after
    assert torch.load(tmp_path / CHECKPOINT, weights_only=True)["a2c"]["updates"] == 6
    # without resume the same folder starts afresh
    fresh = MemorySink()
    run(cfg, fresh, tmp_path, resume=False)
    assert [m for p, _, m in fresh.phases if p == M.PHASE_IMAGINE][0] == "iteration 1/3"
    assert _perc_steps(fresh) == [0]


def test_s_bar_run_fine_tunes_once_before_the_test(tmp_path: Path) -> None:
    cfg = _cfg(perception__n=6, perception__m=6)
    sink = MemorySink()
    run(cfg, sink, tmp_path)
    assert _perc_steps(sink) == [0, 2]
    assert "fine-tune 1 on 3 RL episodes" in [m for p, _, m in sink.phases if p == M.PHASE_FIT_PERCEPTION]
    counts = json.loads((tmp_path / FINAL).read_text())["counts"]
    # RL simulator episodes render every step (reset included): their frames count as simulator time
    explore = Dataset.load(tmp_path / EXPLORE_DATA)
    rl_steps = counts["sim_steps"] - len(explore)
    assert rl_steps >= 3 and counts["renders"] == explore.renders + rl_steps + 3


def test_reencode_replaces_inputs_and_keeps_the_rest() -> None:
    import numpy as np

    from april.episodes import EpisodeBatch
    from april.variants import SimFrames, reencode

    rng = np.random.default_rng(0)
    lengths = np.array([2, 4])
    kept = SimFrames([], [])
    for j in lengths:  # an unrelated episode first: `start` picks the right ones
        kept.frames.append(rng.integers(0, 255, (j + 1, 4, 4, 3), dtype=np.uint8))
        kept.states.append(rng.normal(size=(j + 1, 6)))
    kept.frames.insert(0, np.zeros((2, 4, 4, 3), np.uint8))
    kept.states.insert(0, np.zeros((2, 6)))
    old = EpisodeBatch(
        np.zeros((2, 6, 3)),
        rng.normal(size=(2, 5, 3)),
        -np.ones((2, 5)),
        lengths,
        np.array([True, False]),
        "sim",
    )

    def observe_batch(frames: np.ndarray, states: np.ndarray) -> np.ndarray:
        return np.concatenate([states[:, :1], frames.reshape(len(frames), -1)[:, :2] / 255.0], axis=1)

    new = reencode(old, 1, kept, observe_batch)
    for i, j in enumerate(lengths):
        np.testing.assert_allclose(
            new.states[i, : j + 1], observe_batch(kept.frames[i + 1], kept.states[i + 1])
        )
        np.testing.assert_allclose(new.states[i, j + 1 :], np.repeat(new.states[i, j : j + 1], 5 - j, axis=0))
    np.testing.assert_array_equal(new.actions, old.actions)
    np.testing.assert_array_equal(new.lengths, lengths)
    np.testing.assert_array_equal(new.success, old.success)
