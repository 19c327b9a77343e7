"""The RL input variants: which inputs train on latents, where HER and the GP apply, imagined latents."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from april.config import EnvConfig, GPConfig, load_config
from april.envs import make
from april.envs.dataset import collect_random, explore_options
from april.gp import GPDynamics
from april.model_env import ModelEnv
from april.replay import her_relabel
from april.variants import (
    hold_episodes,
    holds_free,
    imagine_latent,
    input_dim,
    latent_gp,
    latent_her,
    uses_latent_policy,
)


def _cfg(inp: str, n: int, m: int, omega: float, **extra: object):
    # sim_per_iter 1: a latent variant without GP episodes needs simulator episodes to validate at all
    over = {"input": inp, "perception.n": n, "perception.m": m, "perception.omega": omega}
    return load_config(overrides={**over, "budget.sim_per_iter": 1, "budget.max_sim_episodes": 40, **extra})


@pytest.mark.parametrize(
    ("inp", "n", "m", "omega", "latent", "her", "gp", "dim"),
    [
        ("gt", 6, 6, 1.0, False, False, False, 6),
        ("perceived", 6, 6, 1.0, False, True, True, 6),  # trained on s̄ by the pipeline
        ("perceived", 6, 6, 0.0, True, False, False, 6),  # no conditioning: nothing to relabel
        ("perceived", 6, 0, 0.0, True, False, False, 6),
        ("perceived", 16, 0, 0.0, True, False, False, 16),
        ("perceived", 8, 6, 1.0, True, True, True, 8),
        ("perceived", 8, 3, 1.0, True, False, False, 8),  # the goal is not among the semantic dims
        ("gt+perceived", 6, 0, 0.0, True, True, True, 12),
    ],
)
def test_variant_table(
    inp: str, n: int, m: int, omega: float, latent: bool, her: bool, gp: bool, dim: int
) -> None:
    cfg = _cfg(inp, n, m, omega)
    assert uses_latent_policy(cfg) is latent
    if inp != "gt":
        assert latent_her(cfg) is her
        assert latent_gp(cfg) is gp
    assert input_dim(cfg) == dim
    assert latent_her(_cfg(inp, n, m, omega, **{"her.enabled": False})) is False
    assert latent_gp(_cfg(inp, n, m, omega, **{"perception.latent_gp": False})) is False


@pytest.mark.parametrize(
    ("inp", "n", "m", "omega", "extra", "held"),
    [
        ("perceived", 8, 6, 1.0, {}, True),
        ("gt+perceived", 6, 0, 0.0, {}, True),
        ("perceived", 16, 0, 0.0, {}, False),  # no GP episodes: nothing to match, the dims keep moving
        ("perceived", 8, 6, 1.0, {"perception.latent_gp": False}, False),
        ("perceived", 8, 6, 1.0, {"perception.hold_free": False}, False),
    ],
)
def test_free_dims_held_only_where_gp_episodes_hold_them(
    inp: str, n: int, m: int, omega: float, extra: dict, held: bool
) -> None:
    assert holds_free(_cfg(inp, n, m, omega, **extra)) is held


def test_hold_episodes_sets_every_step_to_the_first() -> None:
    from april.episodes import EpisodeBatch

    rng = np.random.default_rng(0)
    states = rng.normal(size=(3, 5, 8))
    batch = EpisodeBatch(
        states.copy(), np.zeros((3, 4, 3)), np.zeros((3, 4)), np.full(3, 4), np.zeros(3, bool), "sim"
    )
    hold_episodes(batch)
    np.testing.assert_array_equal(batch.states[:, :, :6], states[:, :, :6])
    np.testing.assert_array_equal(batch.states[:, :, 6:], np.repeat(states[:, :1, 6:], 5, axis=1))


def test_imagined_latents_keep_aux_dims_and_relabel_goal_dims() -> None:
    torch.set_num_threads(1)
    env_cfg = EnvConfig(render=False)
    ds = collect_random(env_cfg, episodes=3, seed=0)
    gp = GPDynamics.from_dataset(ds, GPConfig(train_iters=30))
    env = make(env_cfg)
    try:
        model_env = ModelEnv(gp, env)
        rng = np.random.default_rng(0)
        goals = np.stack([env.sample_goal(rng) for _ in range(5)])
        aux = rng.normal(size=(5, 2))
        starts = np.concatenate([np.tile(env.initial_gripper_pos, (5, 1)), goals, aux], axis=1)

        def toward_goal(x: np.ndarray) -> np.ndarray:
            assert x.shape[1] == 8
            d = x[:, 3:6] - x[:, 0:3]
            return d / np.maximum(np.abs(d).max(axis=1, keepdims=True), 0.05)

        batch = imagine_latent(model_env, toward_goal, starts, rng)
        assert batch.states.shape == (5, env.cfg.max_steps + 1, 8) and batch.source == "gp"
        np.testing.assert_array_equal(
            batch.states[:, :, 6:], np.repeat(aux[:, None], env.cfg.max_steps + 1, 1)
        )
        np.testing.assert_allclose(
            batch.states[:, :, 3:6], np.repeat(goals[:, None], env.cfg.max_steps + 1, 1)
        )
        assert batch.success.mean() >= 0.8  # straight to the goal through the GP
        assert np.all(batch.lengths[batch.success] <= 10)
        her = her_relabel(batch, 2, rng, env.compute_reward, env.is_success)
        np.testing.assert_array_equal(her.states[:, :, 6:], np.repeat(batch.states[:, :, 6:], 2, axis=0))
        assert her.success.all()
    finally:
        env.close()


def test_exploration_data_reused_only_when_collected_the_same_way(tmp_path) -> None:
    """A run folder's explore.npz is reused for the config that would collect it, not for another."""
    from april.envs.dataset import reuse_explore

    ov = [
        "env.name=reach_obstacle",
        "env.max_steps=4",
        "env.image_size=32",
        "explore.episodes=2",
        "explore.perception_episodes=1",
        "input=perceived",
        "perception.n=8",
    ]
    cfg = load_config(overrides=[*ov, "explore.goal_resamples=1"])
    env_cfg = cfg.env.model_copy(update={"render": True})
    ds = collect_random(env_cfg, cfg.explore_total, seed=0, **explore_options(cfg.explore))
    path = ds.save(tmp_path / "explore.npz")
    assert ds.n_episodes == 3 and ds.obstacle_resample and reuse_explore(path, cfg) is not None
    for other in (
        "explore.obstacle_resample=false",
        "explore.near_fraction=0.5",
        "explore.goal_resamples=2",
        "explore.perception_episodes=2",
    ):
        changed = load_config(overrides=[*ov, "explore.goal_resamples=1", other])
        assert reuse_explore(path, changed) is None, other


SMALL_AE = {"channels": [8, 8, 8, 8], "hidden": 32, "epochs": 1}


@pytest.mark.parametrize(
    ("inp", "n", "replay_all"),
    [("gt", 6, True), ("perceived", 6, True), ("perceived", 8, False), ("perceived", 8, True)],
)
def test_perception_episodes_train_the_auto_encoder_only(
    tmp_path, inp: str, n: int, replay_all: bool
) -> None:
    """explore.perception_episodes: rendered and counted, seen by the auto-encoder; not by the GP or Ω
    of an s̄-trained policy, and by a latent one's only with perception.latent_replay_all; ``gt``
    runs skip them."""
    from april import metrics as M
    from april.envs.dataset import Dataset
    from april.metrics import MemorySink
    from april.pipeline import EXPLORE_DATA, GP_FILE, run

    cfg = load_config(
        None,
        {
            "threads": 1,
            "input": inp,
            "env": {"max_steps": 6, "image_size": 32},
            "explore": {"episodes": 2, "perception_episodes": 2, "goal_resamples": 1},
            "gp": {"train_iters": 5},
            "perception": {"n": n, "m": 6, "omega": 1.0, "latent_replay_all": replay_all, **SMALL_AE},
            "budget": {"iterations": 1, "imagined_per_iter": 4, "updates_per_iter": 1, "eval_episodes": 2},
        },
    )
    sink = MemorySink()
    final = run(cfg, sink, tmp_path)
    ds = Dataset.load(tmp_path / EXPLORE_DATA)
    images = inp != "gt"
    assert ds.n_episodes == (4 if images else 2) and final[M.FINAL_SIM_EPISODES] == ds.n_episodes
    rl = ds if n == 8 and replay_all else ds.first_episodes(2)  # n = 8: a latent policy
    assert rl.n_episodes == (4 if n == 8 and replay_all else 2)
    assert len(rl) < len(ds) if images and rl is not ds else rl.n_episodes == ds.n_episodes
    gp = [m for p, _, m in sink.phases if p == M.PHASE_FIT_GP and m.startswith("GP on")]
    assert gp == [f"GP on {len(rl)} transitions"]
    assert GPDynamics.load(tmp_path / GP_FILE).n_train == len(rl)
    frames = [v for k, v, _ in sink.metrics if k == M.PERC_FRAMES]
    assert frames == ([float(2 * len(ds))] if images else [])  # every step and its goal re-render
