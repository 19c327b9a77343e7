"""What each latent dim holds: one-dim linear probes of a fitted encoder on validation frames (issue 33).

For every latent dim and every quantity of the scene the simulator knows — the gripper's and the
goal's x, y, z and, on `reach_obstacle`, the box centre's — the leave-one-out R² of a linear fit of
the quantity on that dim alone (:func:`april.perception.probe_r2`), over frames of the validation
resets (:data:`april.splits.VALIDATION_SEED`; each reset's first frame and a few random-action steps
after it, so the arm moves as well as goal and box). A dim *holds* the quantity with the highest R²
when that R² is at least :data:`MIN_R2`, else "nothing linear". Written beside ``perception.pt`` as
:data:`ARTIFACT_PROBES` when a run fits its perception with free dims (n > m); the viewer labels its
latent sliders with it ("z7 · box y, R² 0.86") and the artifacts route serves it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from april.config import EnvConfig
from april.files import write_text_whole
from april.metrics import Sink
from april.perception import PerceptionModel, probe_r2
from april.splits import VALIDATION_SEED

ARTIFACT_PROBES = "probes.json"
MIN_R2 = 0.3  # below it a dim holds "nothing linear"
TARGETS = ("gripper x", "gripper y", "gripper z", "goal x", "goal y", "goal z")
BOX_TARGETS = ("box x", "box y", "box z")


def probe_frames(
    env_cfg: EnvConfig, resets: int = 30, steps: int = 4, seed: int = VALIDATION_SEED
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Frames (N, H, W, C) of ``resets`` validation resets (first frame and ``steps`` random steps
    each) and the scene's quantities at each, {name: (N,)} (module doc)."""
    from april.envs import make
    from april.envs.policies import random_action

    env = make(env_cfg)
    rng = np.random.default_rng(seed)
    frames, values = [], []
    try:
        for i in range(resets):
            obs, info = env.reset(seed=seed + i)
            for t in range(steps + 1):
                frames.append(obs["image"])
                box = info["obstacle"]["pos"] if env.has_obstacle else []
                values.append([*obs["state"], *box])
                if t < steps:
                    obs, _, term, trunc, info = env.step(random_action(rng))
                    if term or trunc:
                        break
    finally:
        env.close()
    names = TARGETS + (BOX_TARGETS if env.has_obstacle else ())
    v = np.asarray(values, dtype=np.float64)
    return np.stack(frames), {name: v[:, k] for k, name in enumerate(names)}


def dim_label(dim: int, holds: str | None, r2: float) -> str:
    """A free dim's slider label: "z7 · box y, R² 0.86", or "z6 · nothing linear"."""
    return f"z{dim} · nothing linear" if holds is None else f"z{dim} · {holds}, R² {r2:.2f}"


def latent_probes(
    model: PerceptionModel, frames: np.ndarray, targets: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Per latent dim, what it holds (module doc): {"dims": [{dim, holds, r2, r2_all, label}], ...}."""
    z = model.encode(frames)
    dims = []
    for d in range(model.n):
        r2 = {
            name: float(probe_r2(z[:, [d]], y)[0]) if np.std(y) > 1e-9 else float("nan")
            for name, y in targets.items()
        }
        ranked = [(v, k) for k, v in r2.items() if np.isfinite(v)]
        best_r2, best = max(ranked) if ranked else (float("nan"), None)
        holds = best if best is not None and best_r2 >= MIN_R2 else None
        dims.append(
            {"dim": d, "holds": holds, "r2": best_r2, "r2_all": r2, "label": dim_label(d, holds, best_r2)}
        )
    return {
        "frames": len(frames),
        "min_r2": MIN_R2,
        "seed": VALIDATION_SEED,
        "n": model.n,
        "m": model.m,
        "dims": dims,
    }


def write_probes(model: PerceptionModel, env_cfg: EnvConfig, path: str | Path) -> Path:
    """Probe ``model`` on ``env_cfg``'s validation frames and write the result as JSON to ``path``."""
    frames, targets = probe_frames(env_cfg)
    report = latent_probes(model, frames, targets)
    p = Path(path)
    write_text_whole(p, json.dumps(report, indent=1))
    return p


def probe_fit(model: PerceptionModel, env_cfg: EnvConfig, run_dir: str | Path, sink: Sink) -> None:
    """What the free dims of a just-fitted model hold, written beside its ``perception.pt`` and told
    to the sink (the viewer's slider labels); a model without free dims (n = m) has nothing to label."""
    if model.n > model.m:
        sink.artifact(ARTIFACT_PROBES, write_probes(model, env_cfg, Path(run_dir) / ARTIFACT_PROBES))


def read_probes(path: str | Path | None) -> dict[int, str]:
    """{dim: label} from a probes file; {} when there is none or it cannot be read (labels are a help)."""
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text())
        return {int(d["dim"]): str(d["label"]) for d in data["dims"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}
