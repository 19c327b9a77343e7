"""Real objects for the viewer tests: oracle episodes driven in the simulator, a small trained
decoder, a fitted GP, and viser servers on free ports."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import viser

from april.config import EnvConfig, GPConfig, PerceptionConfig
from april.envs import make
from april.envs.policies import oracle_action
from april.metrics import EpisodeRecord


def drive_oracle(
    name: str, seed: int, *, frames: bool = True, phase: str = "eval", noise: float = 0.0, **env_kw: Any
) -> tuple[EpisodeRecord, list[np.ndarray], list[np.ndarray]]:
    """One episode of the scripted oracle (plus optional action noise) in the real simulator
    (``env_kw``: env config fields, e.g. ``camera``).

    Returns the record and MuJoCo's own body poses (xpos, xquat) after every step, to compare with.
    """
    env = make(name, render=frames, **env_kw)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    states, qpos, imgs = [obs["state"].tolist()], [info["qpos"].tolist()], []
    xpos, xquat = [env.data.xpos.copy()], [env.data.xquat.copy()]
    if frames:
        imgs.append(obs["image"])
    actions, rewards = [], []
    done = False
    while not done:
        a = np.clip(oracle_action(obs["state"]) * 0.5 + noise * rng.standard_normal(3), -1, 1)
        obs, r, term, trunc, info = env.step(a)
        states.append(obs["state"].tolist())
        qpos.append(info["qpos"].tolist())
        xpos.append(env.data.xpos.copy())
        xquat.append(env.data.xquat.copy())
        if frames:
            imgs.append(obs["image"])
        actions.append(a.tolist())
        rewards.append(float(r))
        done = term or trunc
    rec = EpisodeRecord(
        phase=phase,
        index=seed,
        length=len(actions),
        success=bool(info["is_success"]),
        goal=env.goal.tolist(),
        states=states,
        actions=actions,
        rewards=rewards,
        qpos=qpos,
        obstacle=info.get("obstacle"),
        frames=np.stack(imgs) if frames else None,
    )
    env.close()
    return rec, xpos, xquat


@pytest.fixture
def viser_server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


@pytest.fixture(scope="session")
def small_perception(tmp_path_factory):
    """A small real PerceptionModel (n=8, m=6) trained a few epochs on random-policy frames."""
    from april.envs.dataset import collect_random
    from april.perception import PerceptionModel, train_perception

    ds = collect_random(EnvConfig(max_steps=25), episodes=2, seed=0, goal_resamples=1)
    frames, states = ds.perception_frames()
    cfg = PerceptionConfig(n=8, m=6, omega=1.0, channels=(8, 16, 16), epochs=3, batch_size=32)
    out = tmp_path_factory.mktemp("perception")
    model, _ = train_perception(frames, states, cfg, seed=0, out_dir=out)
    path = out / "perception.pt"
    if not path.exists():
        model.save(path)
    return PerceptionModel.load(path), path


@pytest.fixture(scope="session")
def small_gp(tmp_path_factory):
    """A real GPDynamics fitted on two random-policy episodes (unrendered)."""
    from april.envs.dataset import collect_random
    from april.gp import GPDynamics

    ds = collect_random(EnvConfig(render=False), episodes=3, seed=1)
    gp = GPDynamics(GPConfig(train_iters=40)).fit(ds.states[:, :3], ds.actions, ds.next_states[:, :3])
    path = gp.save(tmp_path_factory.mktemp("gp") / "gp.pt")
    return GPDynamics.load(path), path


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    """A real dashboard database written by the server's own sink (see benchmarks.viewer_demo)."""
    from benchmarks.viewer_demo import build_demo_db

    return build_demo_db(tmp_path_factory.mktemp("viewerdb"), episodes=2, max_steps=12)


@pytest.fixture(scope="module")
def browser():
    """Headless Debian Chromium with WebGL (swiftshader) for the viewer's 3-D scene."""
    from playwright.sync_api import sync_playwright

    from benchmarks.web import launch_chromium

    with sync_playwright() as p:
        b = launch_chromium(p, webgl=True)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    """A 1400×1000 page, closed however its test ends: a page left open keeps its WebGL scene
    rendering in software and slows every test after it on a 2-core machine."""
    p = browser.new_page(viewport={"width": 1400, "height": 1000})
    yield p
    p.close()
