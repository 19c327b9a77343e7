"""APRiL: Auto-Perceptive Reinforcement Learning (Allday et al.), the method's core.

Importing the package selects MuJoCo's headless EGL backend and a passive OpenMP wait policy,
unless the caller chose otherwise (both must be set before mujoco / torch are imported).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# OpenMP threads that spin while waiting starve the renderer and the other run on a 2-core machine:
# a batch GP step took 205 ms with the default policy and 41 ms with PASSIVE (results/gp.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
