"""APRiL: Auto-Perceptive Reinforcement Learning (Allday et al.), the method's core.

Importing the package selects MuJoCo's headless EGL backend, a passive OpenMP wait policy and a
renderer without threads of its own, unless the caller chose otherwise (all must be set before
mujoco / torch are imported).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# OpenMP threads that spin while waiting starve the renderer and the other run on a 2-core machine:
# a batch GP step took 205 ms with the default policy and 41 ms with PASSIVE (results/gp.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# Mesa's software renderer (llvmpipe, what EGL gives on a machine without a GPU) rasterises in the
# calling thread with 0 (default: one thread a core): a 64² supersampled step + render took 6.4 ms
# against 7.7 alone and 6.0-6.4 against 6.1-7.5 with a second process rendering, the same pixels
# (SHA-1 of 500 frames equal; 2-core EPYC, 2026-12-18). Ignored by GPU drivers.
os.environ.setdefault("LP_NUM_THREADS", "0")

__version__ = "0.1.0"
