"""The (8,6) auto-encoder that should hold the box for issue 33's tests (tests/test_box_free_dims.py,
tests/viewer/test_box_browser.py): one short seeded fit on `reach_obstacle`, once per test process.

The data are a short version of a perceived run's exploration: random episodes whose every step is also
rendered with re-placed goals and boxes (``explore.obstacle_resample``), so the box moves across frames.
``box_decoder(w)`` fits with ``perception.box_weight = w`` (None: the default's, today 100, under which
the free dims, keypoints by default, hold the box); each is cached. The figures are read
on the first frames of validation resets (:func:`april.bench.box.box_frames`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from april.config import EnvConfig, PerceptionConfig

FIT = {"n": 8, "m": 6, "omega": 1.0, "epochs": 8, "batch_size": 16, "val_fraction": 0.0}
TRAIN = {"episodes": 12, "max_steps": 25, "goal_resamples": 4, "seed": 11}
RESETS = 40  # validation resets whose first frames the probe reads


@dataclass
class BoxDecoder:
    model: Any  # april.perception.PerceptionModel
    frames: Any  # april.bench.box.BoxFrames
    fit_s: float
    model_env: EnvConfig  # the env the probes of the model read


@functools.lru_cache(maxsize=1)
def _data() -> tuple[Any, Any]:
    from april.bench.box import box_frames
    from april.envs.dataset import collect_random

    env = EnvConfig(name="reach_obstacle", max_steps=TRAIN["max_steps"])
    ds = collect_random(
        env,
        TRAIN["episodes"],
        seed=TRAIN["seed"],
        goal_resamples=TRAIN["goal_resamples"],
        obstacle_resample=True,
    )
    return ds, box_frames(EnvConfig(name="reach_obstacle"), RESETS, 3)


@functools.lru_cache(maxsize=2)
def box_decoder(box_weight: float | None = None) -> BoxDecoder:
    """The fit (module doc); ``box_weight`` None: the config's default."""
    import torch

    from april.perception import train_perception
    from april.variants import perception_groups

    torch.set_num_threads(1)
    ds, frames = _data()
    extra = {} if box_weight is None else {"box_weight": box_weight}
    cfg = PerceptionConfig(**FIT, **extra)
    images, states = ds.perception_frames()
    model, report = train_perception(images, states, cfg, seed=0, groups=perception_groups(ds))
    return BoxDecoder(
        model=model, frames=frames, fit_s=float(report["fit_s"]), model_env=EnvConfig(name="reach_obstacle")
    )
