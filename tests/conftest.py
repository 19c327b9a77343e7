"""Shared fixtures. Every test runs on 1 torch thread: the machine has 2 cores and rendering needs one."""

import april  # noqa: F401, I001  (first: sets MUJOCO_GL and OMP_WAIT_POLICY before mujoco/torch load)
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def reach_env():
    from april.envs import make

    env = make("reach")
    yield env
    env.close()
