"""The APRiL loop end to end: phases, metrics, episodes, artifacts, resume, and that it learns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from april import metrics as M
from april.config import load_config
from april.metrics import MemorySink
from april.pipeline import CHECKPOINT, EXPLORE_DATA, load_policy, resolve_device, run
from tests.support.server import TINY as SERVER_TINY

torch.set_num_threads(1)

TINY = {**SERVER_TINY, "gp": {"train_iters": 20}}


def test_tiny_run_reports_every_phase_metric_episode_and_artifact(tmp_path: Path) -> None:
    cfg = load_config(None, {**TINY, "budget": {**TINY["budget"], "record_frames": 1}})
    sink = MemorySink()
    final = run(cfg, sink, tmp_path)
    assert set(final) == {
        M.FINAL_LEN,
        M.FINAL_LEN_STD,
        M.FINAL_SUCCESS,
        M.FINAL_SIM_EPISODES,
        M.FINAL_WALL_S,
        M.FINAL_ORACLE_LEN,
    }
    assert final[M.FINAL_SIM_EPISODES] == 2.0
    assert 1.0 <= final[M.FINAL_LEN] <= 50.0 and 0.0 <= final[M.FINAL_SUCCESS] <= 1.0
    assert final[M.FINAL_ORACLE_LEN] < 5.0
    phases = [p for p, _, _ in sink.phases]
    for phase in M.PHASES:
        assert phase in phases, f"phase {phase} never reported"
    fractions = [f for _, f, _ in sink.phases]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    for key in (
        M.RL_LOSS_VALUE,
        M.RL_IMAGINED_LEN,
        M.SIM_EPISODES,
        M.IMAGINED_STEPS,
        M.GP_FIT_S,
        M.FINAL_LEN,
    ):
        sink.last(key)
    assert [s for k, _, s in sink.metrics if k == M.RL_LOSS] == [1, 2]
    assert len(sink.episodes) == 3 and all(e.phase == "eval" for e in sink.episodes)
    ep = sink.episodes[0]
    assert len(ep.qpos) == len(ep.states) == len(ep.actions) + 1 and len(ep.goal) == 3
    assert ep.frames is not None and sink.episodes[1].frames is None
    assert set(sink.artifacts) == {"policy.pt", "gp.pt", "final.json"}
    for path in sink.artifacts.values():
        assert path.exists() and path.parent == tmp_path
    saved = json.loads((tmp_path / "final.json").read_text())
    assert saved["final"][M.FINAL_LEN] == final[M.FINAL_LEN]
    agent = load_policy(tmp_path / CHECKPOINT)
    assert agent.policy(True)(np.zeros((2, 6))).shape == (2, 3)


class Interrupt(Exception):
    pass


class DiesAtIteration(MemorySink):
    """A sink that raises when the loop starts iteration ``n`` (a server dying mid-run)."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        super().progress(phase, fraction, message)
        if phase == M.PHASE_IMAGINE and message.startswith(f"iteration {self.n}/"):
            raise Interrupt


def test_an_interrupted_run_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    cfg = load_config(None, {**TINY, "budget": {**TINY["budget"], "iterations": 5, "checkpoint_every": 2}})
    with pytest.raises(Interrupt):
        run(cfg, DiesAtIteration(4), tmp_path)
    ckpt = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    assert ckpt["iteration"] == 2 and ckpt["a2c"]["updates"] == 4
    explore_mtime = (tmp_path / EXPLORE_DATA).stat().st_mtime_ns
    sink = MemorySink()
    final = run(cfg, sink, tmp_path, resume=True)
    iterations = [m for p, _, m in sink.phases if p == M.PHASE_IMAGINE]
    assert iterations == ["iteration 3/5", "iteration 4/5", "iteration 5/5"]
    assert (tmp_path / EXPLORE_DATA).stat().st_mtime_ns == explore_mtime  # not re-collected
    assert final[M.FINAL_SIM_EPISODES] == 2.0  # exploration counted once
    assert torch.load(tmp_path / CHECKPOINT, weights_only=True)["a2c"]["updates"] == 10
    # another config in the same folder starts afresh instead of resuming the wrong run
    other = load_config(None, {**TINY, "seed": 1})
    sink2 = MemorySink()
    run(other, sink2, tmp_path, resume=True)
    assert [m for p, _, m in sink2.phases if p == M.PHASE_IMAGINE][0] == "iteration 1/2"


def test_device_is_resolved() -> None:
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device"):
            resolve_device("cuda")


def test_short_training_run_beats_the_random_policy(tmp_path: Path) -> None:
    """A seeded run of a few dozen seconds on `reach`: the random policy needs ~45 steps."""
    cfg = load_config(
        None,
        {
            "threads": 1,
            "seed": 0,
            "budget": {
                "iterations": 14,
                "imagined_per_iter": 128,
                "updates_per_iter": 30,
                "eval_episodes": 30,
                "eval_every": 0,
            },
            "a2c": {"warmup_iters": 60},
            "gp": {"train_iters": 60},
        },
    )
    final = run(cfg, MemorySink(), tmp_path)
    assert final[M.FINAL_LEN] < 8.0, final  # seed 0 reaches ~3.4; the oracle ~2.6
    assert final[M.FINAL_SUCCESS] > 0.9, final


def test_simulator_episodes_respect_the_cap_and_no_gp_skips_the_model(tmp_path: Path) -> None:
    budget = {**TINY["budget"], "iterations": 3, "sim_per_iter": 2, "max_sim_episodes": 5}
    cfg = load_config(None, {**TINY, "budget": budget, "use_gp": False})
    sink = MemorySink()
    final = run(cfg, sink, tmp_path)
    assert final[M.FINAL_SIM_EPISODES] == 5.0  # 2 exploration + 2 + 1 (capped), none beyond
    assert [v for k, v, _ in sink.metrics if k == M.SIM_EPISODES] == [4.0, 5.0, 5.0]
    assert "gp.pt" not in sink.artifacts and not (tmp_path / "gp.pt").exists()
    assert not [k for k, _, _ in sink.metrics if k == M.RL_IMAGINED_LEN]
    assert len([k for k, _, _ in sink.metrics if k == M.RL_SIM_LEN]) == 2


class KeepsStepOnePolicy(MemorySink):
    """Copies the run's step-1 checkpoint aside when the first report of step 2 arrives."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__()
        self.run_dir, self.kept = run_dir, run_dir / "step1.pt"

    def metric(self, key: str, value: float, step: int) -> None:
        if step == 2 and not self.kept.exists():
            self.kept.write_bytes((self.run_dir / CHECKPOINT).read_bytes())
        super().metric(key, value, step)


def test_monitoring_of_a_perceived_run_renders_encodes_and_acts_on_validation(tmp_path: Path) -> None:
    """The eval/* curve of a perceived run is what its test measures: the encoder's output on the
    validation resets. Re-evaluating the step-1 policy with the run's encoder reproduces the
    monitored figure; on s̄ (what the curve used to act on) or on the test resets it reads otherwise."""
    from april.envs import make
    from april.evaluate import evaluate, observe_gt
    from april.perception import ARTIFACT_MODEL, PerceptionModel
    from april.splits import VALIDATION_SEED
    from april.variants import PerceivedObserver

    episodes = 8
    budget = {"updates_per_iter": 30, "eval_every": 1, "eval_every_episodes": episodes, "checkpoint_every": 1}
    cfg = load_config(
        None,
        {
            **TINY,
            "input": "perceived",
            "budget": {**TINY["budget"], **budget},
            "a2c": {"warmup_iters": 0},  # the policy moves from the first update
            "env": {"distance_threshold": 0.1},  # a 10 cm radius: a few successes to tell inputs apart
            "explore": {"episodes": 2, "perception_episodes": 1, "goal_resamples": 1},
            "perception": {"epochs": 1, "channels": [8, 8, 8, 8], "hidden": 32},
        },
    )
    sink = KeepsStepOnePolicy(tmp_path)
    run(cfg, sink, tmp_path)
    monitored = [(v, s) for k, v, s in sink.metrics if k == M.EVAL_LEN]
    assert [s for _, s in monitored] == [1, 2]  # monitoring at 1 and 2 (the last one too); the test: final/*
    policy = load_policy(sink.kept).policy(deterministic=True)
    observer = PerceivedObserver(PerceptionModel.load(tmp_path / ARTIFACT_MODEL), with_gt=False)
    env = make(cfg.env, render=True)
    try:
        perceived = evaluate(env, policy, episodes, VALIDATION_SEED, observer).avg_len
        on_gt = evaluate(env, policy, episodes, VALIDATION_SEED, observe_gt).avg_len
        on_test = evaluate(env, policy, episodes, cfg.budget.eval_seed, observer).avg_len
    finally:
        env.close()
    assert monitored[0][0] == perceived
    assert on_gt != perceived and on_test != perceived  # the test tells the observers and resets apart


# --- every kind of run goes through the one loop: monitoring and closed envs -------------------
KINDS = {  # the RL inputs of Tables 2 and 3: s̄-trained, latent without GP, latent with GP and held dims
    "gt": {"input": "gt"},
    "perceived": {"input": "perceived", "perception": {"n": 6, "m": 6, "omega": 1.0}},
    "latent_w0_m0": {"input": "perceived", "perception": {"n": 6, "m": 0, "omega": 0.0}},
    "latent_n8_m6": {"input": "perceived", "env": {"name": "reach_obstacle"}, "perception": {"n": 8, "m": 6}},
    "gt+perceived": {"input": "gt+perceived", "perception": {"n": 6, "m": 0, "omega": 0.0}},
}


def _kind_config(kind: str, **budget: int):
    over = KINDS[kind]
    return load_config(
        None,
        {
            "threads": 1,
            "input": over["input"],
            "env": {"max_steps": 6, "image_size": 32, **over.get("env", {})},
            "explore": {"episodes": 2, "perception_episodes": 1, "goal_resamples": 1},
            "gp": {"train_iters": 5},
            "perception": {"epochs": 1, "channels": [8, 8, 8, 8], "hidden": 32, **over.get("perception", {})},
            "budget": {
                "iterations": 3,
                "imagined_per_iter": 4,
                "updates_per_iter": 1,
                "sim_per_iter": 1,
                "max_sim_episodes": 10,
                "eval_episodes": 2,
                "eval_every_episodes": 2,
                **budget,
            },
        },
    )


class EnvsMade:
    """Every env the loop makes (real ones, through april.pipeline.make and april.evaluate.make), and which were closed."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        import april.pipeline as pipeline

        self.made: list[object] = []
        self.closed: set[int] = set()
        import april.evaluate as evaluate

        real = pipeline.make

        def make(*args, **kwargs):
            env = real(*args, **kwargs)
            close = env.close

            def close_and_note() -> None:
                self.closed.add(id(env))
                close()

            env.close = close_and_note
            self.made.append(env)
            return env

        monkeypatch.setattr(pipeline, "make", make)  # the training env
        monkeypatch.setattr(evaluate, "make", make)  # the test and oracle envs

    def open(self) -> int:
        return sum(id(e) not in self.closed for e in self.made)


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_kind_of_run_monitors_every_eval_every_and_closes_its_envs(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """gt, s̄-trained perceived, latent ω = 0, latent n = 8, m = 6 (GP, held dims) and gt+perceived
    runs all report a monitoring point every ``budget.eval_every`` iterations and at the last, and close the training, test and oracle envs."""
    from april.variants import uses_latent_policy

    cfg = _kind_config(kind, eval_every=2)
    assert uses_latent_policy(cfg) == kind.startswith(("latent", "gt+"))
    envs = EnvsMade(monkeypatch)
    sink = MemorySink()
    run(cfg, sink, tmp_path, resume=False)
    # monitored at 2 and at the last iteration, 3, on validation (a run shorter than eval_every still
    # draws a curve); the test figure is final/* only, never the curve's last point
    assert [s for k, _, s in sink.metrics if k == M.EVAL_LEN] == [2, 3]
    assert [s for k, _, s in sink.metrics if k == M.EVAL_SUCCESS] == [2, 3]
    assert [s for k, _, s in sink.metrics if k == M.FINAL_LEN] == [3]
    assert len(envs.made) == 3 and envs.open() == 0  # training, test and oracle envs
    fractions = [f for _, f, _ in sink.phases]
    assert fractions == sorted(fractions) and sink.phases[-1][0] == M.PHASE_DONE
    # eval_every = 0: the final test only
    sink = MemorySink()
    final = run(_kind_config(kind, eval_every=0), sink, tmp_path / "no_monitor", resume=False)
    assert [s for k, _, s in sink.metrics if k == M.EVAL_LEN] == []  # no test figure on the validation curve
    assert [(v, s) for k, v, s in sink.metrics if k == M.FINAL_LEN] == [(final[M.FINAL_LEN], 3)]


@pytest.mark.parametrize("kind", ["perceived", "latent_n8_m6"])
def test_an_interrupted_run_closes_its_training_env(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    envs = EnvsMade(monkeypatch)
    with pytest.raises(Interrupt):
        run(_kind_config(kind), DiesAtIteration(2), tmp_path)
    assert len(envs.made) == 1 and envs.open() == 0


def test_a_run_takes_a_fit_made_exactly_as_its_own_would_be_and_refits_otherwise(tmp_path: Path) -> None:
    """``april reproduce`` copies the base run's exploration, ``perception.pt`` and the key of how it
    was fitted into the budget-matched row's folder (same perception config, longer RL budget): that
    run reads the data and the model back instead of collecting and fitting again, and ends with the
    same figures as a run that fits its own; a run whose fit differs (another ω) fits its own."""
    from april.variants import FIT_KEY

    perceived = {**TINY, "input": "perceived", "perception": {"epochs": 1, "draw_epochs": 1}}
    base = tmp_path / "base"
    run(load_config(None, perceived), MemorySink(), base, resume=False)
    assert (base / FIT_KEY).is_file()
    longer = {**perceived, "budget": {**TINY["budget"], "iterations": 3}}

    def with_base_files(name: str, cfg: dict) -> tuple[dict, MemorySink, Path]:
        d = tmp_path / name
        d.mkdir()
        for f in (EXPLORE_DATA, "perception.pt", FIT_KEY):
            (d / f).write_bytes((base / f).read_bytes())
        sink = MemorySink()
        return run(load_config(None, cfg), sink, d, resume=True), sink, d

    own_sink = MemorySink()
    own = run(load_config(None, longer), own_sink, tmp_path / "own", resume=False)
    reused, sink, d = with_base_files("reused", longer)
    assert not any(k == M.PERC_LOSS for k, _, _ in sink.metrics)  # no epoch was trained
    assert any(k == M.PERC_LOSS for k, _, _ in own_sink.metrics)
    assert (d / "perception.pt").read_bytes() == (base / "perception.pt").read_bytes()
    for k in (M.FINAL_LEN, M.FINAL_SUCCESS):
        assert reused[k] == own[k], k
    other, other_sink, d = with_base_files(
        "other", {**longer, "perception": {**longer["perception"], "omega": 0.5}}
    )
    assert any(k == M.PERC_LOSS for k, _, _ in other_sink.metrics)  # refitted
    assert json.loads((d / FIT_KEY).read_text())["perception"]["omega"] == 0.5


def test_an_unreadable_exploration_file_is_collected_again_not_a_failed_run(tmp_path: Path) -> None:
    """A run killed while writing its exploration data (the file is written whole since, but an older
    one may be truncated) restarts by collecting it again; what it saves reads back."""
    from april.envs.dataset import Dataset

    cfg = load_config(None, {**TINY, "input": "perceived", "perception": {"epochs": 1, "draw_epochs": 0}})
    (tmp_path / EXPLORE_DATA).write_bytes(b"PK\x03\x04 truncated")
    final = run(cfg, MemorySink(), tmp_path, resume=True)
    assert np.isfinite(final[M.FINAL_LEN])
    assert Dataset.load(tmp_path / EXPLORE_DATA).n_episodes == cfg.explore_total
    assert not list(tmp_path.glob("*.part"))
