"""The 3-D viewer (viser): the Fetch scene, rollout playback and latent sliders; see ``app``."""
