"""Every registered env, on the real MuJoCo model: reset, step, render, rewards, seeding, obstacle."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from april.config import ConfigError, EnvConfig, load_config
from april.envs import ALL_ENVS, make
from april.envs.dataset import Dataset, collect_random
from april.envs.policies import oracle_action, random_action


@pytest.fixture(scope="module", params=ALL_ENVS)
def env(request):
    e = make(request.param)
    yield e
    e.close()


def test_reset_step_render_finite(env):
    obs, info = env.reset(seed=3)
    assert obs["state"].shape == (6,) and np.all(np.isfinite(obs["state"]))
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["image"].std() > 10, "the image should show a scene, not a flat colour"
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs, r, term, trunc, info = env.step(random_action(rng))
        assert np.all(np.isfinite(obs["state"])) and np.isfinite(r)
        assert np.all(np.isfinite(info["qpos"])) and info["qpos"].shape == (env.model.nq,)
    assert env.observation_space["image"].contains(obs["image"])


def test_actions_outside_box_are_clipped(env):
    env.reset(seed=1)
    env.step(np.array([5.0, -7.0, 3.0]))
    clipped_pos = env.gripper_pos
    env.reset(seed=1)
    env.step(np.array([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(clipped_pos, env.gripper_pos, atol=1e-9)


@pytest.mark.parametrize("bad", [np.zeros(4), np.zeros((1, 3)), np.array([np.nan, 0, 0])])
def test_bad_actions_are_refused(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must"):
        env.step(bad)


def test_oracle_stops_on_success_with_the_right_length():
    env = make("reach", render=False)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        steps, term, trunc, dists = 0, False, False, []
        while not (term or trunc):
            obs, r, term, trunc, info = env.step(oracle_action(obs["state"]))
            steps += 1
            dists.append(info["distance"])
        assert term and not trunc, f"oracle failed on seed {seed}"
        assert env.t == steps and info["distance"] < 0.05 and r == 0.0
        # the episode ended at the first success: every earlier step was outside the radius
        assert all(d >= 0.05 for d in dists[:-1])


def test_truncates_at_T_without_success():
    env = make("reach", render=False, max_steps=7)
    env.reset(seed=0)
    for _ in range(7):
        _, r, term, trunc, info = env.step(np.zeros(3))
    assert not term and trunc and env.t == 7 and r == -1.0


def test_rewards_agree_with_gymnasium_robotics():
    stock = gym.make("FetchReach-v4").unwrapped
    env = make("reach", render=False)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=4)
    for _ in range(30):
        obs, r, term, _, _ = env.step(random_action(rng))
        expected = stock.compute_reward(obs["state"][:3], obs["state"][3:], None)
        assert r == float(expected)
        if term:
            break
    a = rng.uniform(1.2, 1.5, size=(50, 3))
    b = a + rng.normal(0, 0.04, size=(50, 3))
    np.testing.assert_array_equal(env.compute_reward(a, b), stock.compute_reward(a, b, None))
    stock.close()


@pytest.mark.parametrize("name", ALL_ENVS)
def test_same_seed_same_episode_and_pixels(name):
    runs = []
    for _ in range(2):
        e = make(name)
        obs, info = e.reset(seed=11)
        frames, states = [obs["image"]], [obs["state"]]
        rng = np.random.default_rng(5)
        for _ in range(5):
            obs, *_ = e.step(random_action(rng))
            frames.append(obs["image"])
            states.append(obs["state"])
        runs.append((np.array(frames), np.array(states), info.get("obstacle")))
        e.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]
    other = make(name, render=False)
    other.reset(seed=12)
    assert not np.allclose(other.goal, runs[0][1][0][3:]), "a different seed should draw a different goal"


def _oracle_len(env, seed: int) -> int:
    obs, _ = env.reset(seed=seed)
    for _ in range(env.cfg.max_steps):
        obs, _, term, trunc, _ = env.step(oracle_action(obs["state"]))
        if term or trunc:
            break
    return env.t if term else env.cfg.max_steps


def test_obstacle_blocks_the_straight_path():
    free, box = make("reach", render=False), make("reach_obstacle", render=False)
    # seed 0 puts the box on the gripper→goal line: the same straight-line actions stop short of the goal
    (fo, _), (bo, binfo) = free.reset(seed=0), box.reset(seed=0)
    np.testing.assert_allclose(fo["state"], bo["state"])  # same start, same goal: the box is drawn after
    assert not binfo["obstacle"]["parked"]
    for _ in range(15):
        a = oracle_action(fo["state"])
        fo, *_ = free.step(a)
        bo, *_ = box.step(a)
    d_free = np.linalg.norm(fo["state"][:3] - fo["state"][3:])
    d_box = np.linalg.norm(bo["state"][:3] - bo["state"][3:])
    assert d_free < 0.05 and d_box > d_free + 0.05, (d_free, d_box)
    # over 20 episodes the box costs the straight-line controller steps, and some episodes fail
    lens_free = np.array([_oracle_len(free, s) for s in range(20)])
    lens_box = np.array([_oracle_len(box, s) for s in range(20)])
    assert (lens_box > lens_free).sum() >= 3 and (lens_box == 50).sum() >= 1
    assert lens_box.mean() > lens_free.mean() + 1.0


def test_obstacle_pose_in_info_not_in_state_and_visible():
    env = make("reach_obstacle")
    obs, info = env.reset(seed=0)
    ob = info["obstacle"]
    assert set(ob) >= {"pos", "half_size"} and obs["state"].shape == (6,)
    img = obs["image"].astype(int)
    blue = (img[..., 2] > 150) & (img[..., 0] < 80) & (img[..., 1] < 120)
    assert blue.sum() >= 10, "the blue box should be visible in the image"
    env.close()


@pytest.mark.parametrize("prob", [0.0, 0.7, 1.0])
def test_obstacle_info_says_whether_the_box_was_placed_between(prob):
    """``between`` is the accepted draw's kind: a between box sits on the gripper→goal segment (within
    the jitter); at 0 none is, at 1 every box placed is (the others are parked: no clear spot on a
    short segment); at 0.7 the redraws make it far fewer than 70%."""
    cfg = EnvConfig(name="reach_obstacle", obstacle={"between_prob": prob})
    env = make(cfg, render=False)
    flags = []
    for i in range(60):
        _, info = env.reset(seed=500 + i)
        ob = info["obstacle"]
        start, goal, box = env.initial_gripper_pos, env.goal, np.asarray(ob["pos"])
        if ob["between"]:
            lo, hi = cfg.obstacle.between_range
            u = np.clip(np.dot(box - start, goal - start) / np.dot(goal - start, goal - start), lo, hi)
            off = box - (start + u * (goal - start))
            assert np.linalg.norm(off) <= cfg.obstacle.jitter * np.sqrt(3) + 1e-9
        flags.append((ob["between"], ob["parked"]))
    env.close()
    between, parked = np.array(flags).T
    assert not (between & parked).any()
    if prob == 0.0:
        assert not between.any() and not parked.any()
    elif prob == 1.0:
        assert (between | parked).all() and between.mean() > 0.3
    else:
        assert 0.05 < between.mean() < 0.5


def test_bad_env_input_messages():
    with pytest.raises(ValueError, match="env.name: unknown env 'push'; allowed: reach, reach_obstacle"):
        make("push")
    with pytest.raises(ConfigError, match=r"env.image_size: .*greater than or equal to 16"):
        load_config(overrides=["env.image_size=8"])
    with pytest.raises(ConfigError, match=r"env.image_size: .*less than or equal to 512"):
        load_config(overrides=["env.image_size=1024"])
    with pytest.raises(ConfigError, match=r"explore.episodes: .*greater than or equal to 0"):
        load_config(overrides=["explore.episodes=-1"])
    with pytest.raises(ValueError, match="explore.episodes: must be ≥ 0"):
        collect_random(EnvConfig(), episodes=-2)


def test_random_dataset_roundtrip(tmp_path):
    ds = collect_random(EnvConfig(image_size=32), episodes=2, seed=0, goal_resamples=1)
    assert len(ds) == 100 and ds.n_episodes == 2
    assert ds.images.shape == (100, 32, 32, 3) and ds.extra_images.shape == (100, 32, 32, 3)
    assert ds.renders >= 200 + 2  # every observation and every goal-resampled frame counted
    np.testing.assert_allclose(
        ds.next_states[:-1][ds.episode[:-1] == ds.episode[1:]],
        ds.states[1:][ds.episode[:-1] == ds.episode[1:]],
    )
    np.testing.assert_array_equal(ds.extra_states[:, :3], ds.states[:, :3])
    assert not np.allclose(ds.extra_states[:, 3:], ds.states[:, 3:])
    p = ds.save(tmp_path / "explore.npz")
    back = Dataset.load(p)
    np.testing.assert_array_equal(back.images, ds.images)
    np.testing.assert_array_equal(back.qpos, ds.qpos)
    assert back.env_config == ds.env_config and back.renders == ds.renders


def test_first_episodes_is_the_shorter_collection():
    """Random episodes are drawn in order, so the first k of a longer collection are a k-episode one."""
    kw = {"seed": 3, "goal_resamples": 2, "near_fraction": 0.5}
    env_cfg = EnvConfig(image_size=32, max_steps=8)
    long, short = collect_random(env_cfg, 3, **kw), collect_random(env_cfg, 2, **kw)
    head = long.first_episodes(2)
    assert head.n_episodes == 2 and len(head) == len(short) < len(long)
    for name in ("states", "actions", "qpos", "images", "extra_images", "extra_states", "episode"):
        np.testing.assert_array_equal(getattr(head, name), getattr(short, name), err_msg=name)
    assert head.renders == long.renders > short.renders  # the simulator time spent stays counted
    assert long.first_episodes(3) is long and long.first_episodes(9) is long


def test_near_gripper_goal_re_renders(tmp_path):
    """near_fraction=1: every re-rendered goal lies within near_radius of the gripper, inside the box."""
    ds = collect_random(
        EnvConfig(image_size=32, max_steps=10),
        episodes=2,
        seed=0,
        goal_resamples=2,
        near_fraction=1.0,
        near_radius=0.06,
    )
    gap = np.linalg.norm(ds.extra_states[:, 3:] - ds.extra_states[:, :3], axis=1)
    assert gap.max() <= 0.06 + 1e-9 and gap.mean() > 0.02  # spread over the ball, not on the gripper
    env = make("reach", render=False)
    lo, hi = env.initial_gripper_pos - 0.15, env.initial_gripper_pos + 0.15
    env.close()
    assert np.all(ds.extra_states[:, 3:] >= lo - 1e-9) and np.all(ds.extra_states[:, 3:] <= hi + 1e-9)
    far = collect_random(EnvConfig(image_size=32, max_steps=10), episodes=2, seed=0, goal_resamples=2)
    assert np.median(np.linalg.norm(far.extra_states[:, 3:] - far.extra_states[:, :3], axis=1)) > 0.1
    back = Dataset.load(ds.save(tmp_path / "near.npz"))
    assert (back.near_fraction, back.near_radius) == (1.0, 0.06) and far.near_fraction == 0.0


def test_obstacle_re_placed_for_goal_re_renders_only(tmp_path):
    """explore.obstacle_resample: the re-renders show the box elsewhere; the episode itself is untouched."""
    env = make("reach_obstacle")
    env.reset(seed=4)
    box, geom_xpos = env.obstacle_pos, env.data.geom_xpos.copy()
    goal = env.sample_goal(np.random.default_rng(0))
    plain = env.render_with_goal(goal)
    rng = np.random.default_rng(1)
    moved = [env.render_with_goal(goal, rng) for _ in range(4)]
    assert all(np.abs(m.astype(int) - plain).max() > 100 for m in moved)  # the box is drawn elsewhere
    np.testing.assert_array_equal(env.obstacle_pos, box)  # and put back, in the model and the data
    np.testing.assert_array_equal(env.data.geom_xpos, geom_xpos)
    np.testing.assert_array_equal(env.render_with_goal(goal), plain)
    for _ in range(20):  # every placement keeps clear of the gripper and the goal it was drawn for
        centre, _ = env._place(rng, env.gripper_pos, goal)
        margin = np.asarray(env.cfg.obstacle.half_size) + 0.03
        assert centre is not None
        assert not np.all(np.abs(centre - goal) < margin)
        assert not np.all(np.abs(centre - env.gripper_pos) < margin)
    env.close()

    cfg = EnvConfig(name="reach_obstacle", image_size=32, max_steps=8)
    on = collect_random(cfg, episodes=2, seed=0, goal_resamples=2, obstacle_resample=True)
    off = collect_random(cfg, episodes=2, seed=0, goal_resamples=2)
    np.testing.assert_array_equal(on.images, off.images)  # same episodes, same frames
    np.testing.assert_array_equal(on.states, off.states)
    np.testing.assert_array_equal(on.extra_states, off.extra_states)  # s̄ holds no box
    assert (
        np.abs(on.extra_images.astype(int) - off.extra_images).reshape(len(on.extra_images), -1).max(1) > 60
    ).mean() > 0.5
    assert on.obstacle_resample and not off.obstacle_resample and on.renders == off.renders
    assert Dataset.load(on.save(tmp_path / "on.npz")).obstacle_resample
    free = collect_random(
        EnvConfig(image_size=32, max_steps=8), episodes=1, seed=0, goal_resamples=1, obstacle_resample=True
    )
    assert not free.obstacle_resample  # no box in `reach`: nothing re-placed, nothing recorded
