"""Random-policy exploration data: the transitions the GP fits and the frames the auto-encoder sees.

One :class:`Dataset` holds N transitions (s̄_t, a_t, s̄_{t+1}, r_t) with the image o_t and the joint
positions at s̄_t, plus optional goal-diverse frames: the same arm pose rendered with the goal
re-placed at random (``ExploreConfig.goal_resamples`` per step), because each random episode has
only one goal and a perception network trained on 15 goals cannot place a new one; on an env with a
box, ``ExploreConfig.box_resamples`` more per step with only the box re-placed (same s̄). Every extra
render is counted in ``renders`` (simulator time).

Saved as one ``.npz`` with the env config (JSON) beside the arrays. :func:`explore` is a run's
phase of that name: its data collected, or read back from the run folder.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from april.config import EnvConfig, ExploreConfig, RunConfig
from april.envs import REGISTRY, make
from april.envs.policies import random_action
from april.files import written_whole
from april.metrics import PhaseProgress

log = logging.getLogger(__name__)

# how the goal re-renders were drawn (recorded_options), with the type each is read back as
_OPTIONS: dict[str, type] = {
    "near_fraction": float,
    "near_radius": float,
    "obstacle_resample": bool,
    "box_resamples": int,
}
_SCALARS = ("env_config", "renders", *_OPTIONS)


@dataclass
class Dataset:
    states: np.ndarray  # (N, 6) s̄_t
    actions: np.ndarray  # (N, 3) a_t in [-1, 1]
    next_states: np.ndarray  # (N, 6) s̄_{t+1}
    rewards: np.ndarray  # (N,)
    terminals: np.ndarray  # (N,) bool: success at t+1
    episode: np.ndarray  # (N,) episode index
    qpos: np.ndarray  # (N, nq) joint positions at s̄_t
    images: np.ndarray  # (N, H, W, 3) uint8 o_t, or (0,) when not rendered
    extra_images: np.ndarray  # (K, H, W, 3) uint8 goal- (then box-) resampled frames, per step
    extra_states: np.ndarray  # (K, 6) their s̄ (same arm, new goal; a box re-render: the step's s̄)
    renders: int
    env_config: EnvConfig
    near_fraction: float = 0.0  # how the goal re-renders were drawn (see collect_random)
    near_radius: float = 0.0
    obstacle_resample: bool = False  # the goal re-renders also re-placed the obstacle
    box_resamples: int = 0  # box-only re-renders per step, after the goal re-renders

    def __len__(self) -> int:
        return len(self.states)

    @property
    def resamples_per_step(self) -> int:
        """Extra renders per transition, goal and box (``extra_images`` hold them in transition order)."""
        return len(self.extra_images) // max(len(self), 1)

    @property
    def n_episodes(self) -> int:
        return int(len(np.unique(self.episode))) if len(self.episode) else 0

    def first_episodes(self, k: int) -> Dataset:
        """The transitions and frames of episodes 0..k-1 (``self`` when it holds no more);
        ``renders`` stays the whole collection's (the simulator time spent)."""
        if k >= self.n_episodes:
            return self
        keep = self.episode < k
        extra = np.repeat(keep, self.resamples_per_step)
        arrays = {
            f.name: getattr(self, f.name)[keep]
            for f in fields(self)
            if f.name not in _SCALARS and f.name not in ("images", "extra_images", "extra_states")
        }
        return Dataset(
            **arrays,
            images=self.images[keep] if self.images.ndim == 4 else self.images,
            extra_images=self.extra_images[extra],
            extra_states=self.extra_states[extra],
            renders=self.renders,
            env_config=self.env_config,
            **{k_: getattr(self, k_) for k_ in _OPTIONS},
        )

    def perception_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """All frames and their semantic targets: (M, H, W, 3) uint8, (M, 6)."""
        if self.images.ndim != 4:
            raise ValueError("this dataset was collected without images (env.render=False)")
        imgs = np.concatenate([self.images, self.extra_images]) if len(self.extra_images) else self.images
        sts = np.concatenate([self.states, self.extra_states]) if len(self.extra_states) else self.states
        return imgs, sts

    def save(self, path: str | Path) -> Path:
        """Write ``path`` whole or not at all (a temporary file moved into place): a run killed while
        saving leaves no truncated file that a restart would read back."""
        p = Path(path)
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _SCALARS}
        with written_whole(p) as tmp, open(tmp, "wb") as f:  # a file object: savez would add ".npz"
            np.savez_compressed(
                f,
                **arrays,
                renders=np.array(self.renders),
                **{k: np.array(getattr(self, k)) for k in _OPTIONS},
                env_config=np.array(self.env_config.model_dump_json()),
            )
        return p

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        with np.load(Path(path), allow_pickle=False) as z:
            kw: dict = {k: z[k] for k in z.files if k not in _SCALARS}
            kw.update({k: kind(z[k]) for k, kind in _OPTIONS.items() if k in z.files})
            cfg = EnvConfig.model_validate(json.loads(str(z["env_config"])))
            return cls(**kw, renders=int(z["renders"]), env_config=cfg)


def explore_options(explore: ExploreConfig) -> dict[str, Any]:
    """The :func:`collect_random` keyword arguments that an ``explore`` config section sets."""
    return {
        "goal_resamples": explore.goal_resamples,
        "near_fraction": explore.near_fraction,
        "near_radius": explore.near_radius,
        "obstacle_resample": explore.obstacle_resample,
        "box_resamples": explore.box_resamples,
    }


def recorded_options(
    env_cfg: EnvConfig,
    goal_resamples: int,
    near_fraction: float,
    near_radius: float,
    obstacle_resample: bool,
    box_resamples: int = 0,
) -> dict[str, Any]:
    """How the extra renders are drawn, as a :class:`Dataset` records it (and a reuse check compares)."""
    return {
        "near_fraction": near_fraction if goal_resamples else 0.0,
        "near_radius": near_radius if goal_resamples and near_fraction else 0.0,
        "obstacle_resample": bool(
            obstacle_resample and goal_resamples > 0 and REGISTRY[env_cfg.name.value].has_obstacle
        ),
        "box_resamples": box_resamples if REGISTRY[env_cfg.name.value].has_obstacle else 0,
    }


def collect_random(
    env_cfg: EnvConfig,
    episodes: int,
    seed: int = 0,
    goal_resamples: int = 0,
    progress: Callable[[float], None] | None = None,
    near_fraction: float = 0.0,
    near_radius: float = 0.08,
    obstacle_resample: bool = False,
    box_resamples: int = 0,
) -> Dataset:
    """Run ``episodes`` random-policy episodes (reset seeds ``seed``, ``seed+1``, ...).

    Each of the ``goal_resamples`` extra renders per step draws its goal as the env does, or, with
    probability ``near_fraction``, within ``near_radius`` of the gripper (clipped to the env's goal
    box): the arrival views, where the gripper is about to hide the goal, that a policy's test
    episodes end in and random episodes rarely show. On an env with a box, each of the
    ``box_resamples`` renders after them keeps arm and goal and re-places only the box, drawn by the
    env's own rule (:meth:`~april.envs.obstacle.ReachObstacleEnv._rearrange`), its s̄ the step's.
    """
    if episodes < 0:
        raise ValueError(f"explore.episodes: must be ≥ 0, got {episodes}")
    options = recorded_options(
        env_cfg, goal_resamples, near_fraction, near_radius, obstacle_resample, box_resamples
    )
    env = make(env_cfg)
    rng = np.random.default_rng(seed)
    goal_rng = np.random.default_rng(seed + 7919)
    obstacle_rng = np.random.default_rng(seed + 104729) if options["obstacle_resample"] else None
    box_rng = np.random.default_rng(seed + 130363) if options["box_resamples"] else None
    cols: dict[str, list] = {k: [] for k in ("s", "a", "s2", "r", "term", "ep", "q", "img", "ximg", "xs")}
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            done = False
            while not done:
                s, q = obs["state"], info["qpos"]
                if env_cfg.render:
                    cols["img"].append(obs["image"])
                    for _ in range(goal_resamples):
                        g = env.sample_goal(goal_rng)
                        if near_fraction > 0 and goal_rng.random() < near_fraction:
                            g = env.goal_near(s[:3], near_radius, goal_rng)
                        cols["ximg"].append(env.render_with_goal(g, obstacle_rng))
                        cols["xs"].append(np.concatenate([s[:3], g]))
                    for _ in range(options["box_resamples"]):
                        cols["ximg"].append(env.render_with_goal(s[3:], box_rng))
                        cols["xs"].append(s)
                a = random_action(rng)
                obs, r, term, trunc, info = env.step(a)
                for k, v in (
                    ("s", s),
                    ("a", a),
                    ("s2", obs["state"]),
                    ("r", r),
                    ("term", term),
                    ("ep", ep),
                    ("q", q),
                ):
                    cols[k].append(v)
                done = term or trunc
            if progress is not None:
                progress((ep + 1) / max(episodes, 1))
    finally:
        env.close()
    size = env_cfg.image_size
    img_shape = (0, size, size, env_cfg.camera.channels)

    def arr(key: str, shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
        return np.asarray(cols[key], dtype=dtype) if cols[key] else np.zeros(shape, dtype=dtype)

    return Dataset(
        states=arr("s", (0, 6)),
        actions=arr("a", (0, 3)),
        next_states=arr("s2", (0, 6)),
        rewards=arr("r", (0,)),
        terminals=arr("term", (0,), bool),
        episode=arr("ep", (0,), np.int64),
        qpos=arr("q", (0, env.model.nq)),
        images=arr("img", img_shape, np.uint8),
        extra_images=arr("ximg", img_shape, np.uint8),
        extra_states=arr("xs", (0, 6)),
        renders=env.renders,
        env_config=env_cfg,
        **options,
    )


# --- a run's explore phase (april.pipeline.run) ---------------------------------------------------


def explore(
    cfg: RunConfig,
    render: bool,
    seed: int,
    path: Path,
    progress: PhaseProgress,
    *,
    resume: bool,
    resumed: bool,
) -> Dataset:
    """Phase ``explore``: a run's exploration data (``render``: with frames, for an image input) —
    read back from ``path`` when resuming (with frames: whenever it is what this config would
    collect, :func:`reuse_explore`), else ``cfg.explore_total`` random-policy episodes collected
    from reset seeds ``seed``, ``seed + 1`` … (the run seed's training resets, :mod:`april.splits`)
    and saved there."""
    if render:  # rendered data (april reproduce's rows copy the base run's): the same episodes
        ds = reuse_explore(path, cfg) if resume else None
    else:
        ds = Dataset.load(path) if resumed and path.exists() else None
    progress(0.0, f"{cfg.explore_total} random episodes" + (" (rendered)" if render else ""))
    if ds is None:
        options = explore_options(cfg.explore) if render else {}  # gt: no images
        env_cfg = cfg.env.model_copy(update={"render": render})
        ds = collect_random(env_cfg, cfg.explore_total, seed, progress=lambda f: progress(f, ""), **options)
        ds.save(path)
    return ds


def reuse_explore(path: Path, cfg: RunConfig) -> Dataset | None:
    """The run folder's exploration data when it is what this config would collect, else None."""
    if not path.exists():
        return None
    try:
        ds = Dataset.load(path)
    except Exception as e:  # noqa: BLE001 - a file it cannot read is one to collect again, not a failed run
        log.warning("exploration data %s unreadable (%s: %s); collecting it again", path, type(e).__name__, e)
        return None
    options = recorded_options(cfg.env, **explore_options(cfg.explore))
    same = (
        ds.env_config == cfg.env.model_copy(update={"render": True})
        and ds.n_episodes == cfg.explore_total
        and len(ds.extra_images) == len(ds) * (cfg.explore.goal_resamples + options["box_resamples"])
        and all(getattr(ds, k) == v for k, v in options.items())
    )
    return ds if same else None
