"""Shared fixtures. Every test runs on 1 torch thread: the machine has 2 cores and rendering needs one."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def reach_env():
    from april.envs import make

    env = make("reach")
    yield env
    env.close()
