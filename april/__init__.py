"""APRiL: Auto-Perceptive Reinforcement Learning (Allday et al.), the method's core.

Importing the package selects MuJoCo's headless EGL backend unless the caller chose another.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"
