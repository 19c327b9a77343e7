"""The 3-D viewer (viser): the Fetch scene, rollout playback and latent sliders; see ``app``."""

import april  # noqa: F401  (selects MuJoCo's headless EGL backend before any module imports mujoco)
