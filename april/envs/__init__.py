"""The environments the paper experiments on, behind one registry.

>>> env = make("reach", image_size=64)
>>> obs, info = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

from april.config import EnvConfig, EnvName
from april.envs.obstacle import ReachObstacleEnv
from april.envs.reach import ACTION_SCALE, ReachEnv

REGISTRY: dict[str, type[ReachEnv]] = {
    EnvName.reach.value: ReachEnv,
    EnvName.reach_obstacle.value: ReachObstacleEnv,
}
ALL_ENVS: tuple[str, ...] = tuple(REGISTRY)


def make(name: str | EnvConfig, **config: Any) -> ReachEnv:
    """Build an env by name (or from an EnvConfig); keyword arguments override config fields."""
    if isinstance(name, EnvConfig):
        cfg, key = name, name.name.value
    else:
        key = str(name)
        if key not in REGISTRY:
            raise ValueError(f"env.name: unknown env {key!r}; allowed: {', '.join(ALL_ENVS)}")
        cfg = None
    return REGISTRY[key](cfg, **config)


__all__ = ["ACTION_SCALE", "ALL_ENVS", "REGISTRY", "ReachEnv", "ReachObstacleEnv", "make"]
