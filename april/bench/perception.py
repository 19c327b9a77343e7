"""`april bench perception`: how well the default auto-encoder perceives s̄ (issue 5's figures to beat).

Trains the default :class:`~april.config.PerceptionConfig` (n = m = 6, ω = 1) on the default
exploration data (15 random `reach` episodes, goal re-placed ``explore.goal_resamples`` times per
step) and reports the mean absolute error per axis, in metres, on

- ``oracle``: the frames of the scripted oracle on the first 50 **validation** resets
  (:data:`april.splits.VALIDATION_SEED`; a bench tunes nothing on the test split), i.e. the states a
  policy visits at test time (until 2026-12-17 these were test resets, key ``test_err_m``);
- ``random``: 10 fresh random-policy episodes (other reset seeds) with their own goals; a random
  walk can leave the region the 15 training episodes covered, so this includes extrapolation;
- ``val``: the episodes ``train_perception`` held out (goal re-renders included).

The issue's reference (a CNN regressor, 3 minutes of CPU, goal re-placed per frame): gripper
0.5–1.7 cm, goal 1.6–2.3 cm per axis. Keys: ``oracle_err_m`` / ``random_err_m`` / ``val_err_m``
(x, y, z, gx, gy, gz),
``loss_recon``, ``loss_cond``, ``fit_s``, ``frames``, ``renders``, ``load_avg_1m``.

``box_probe`` (Table 3's mechanism: do the free dims hold the box?): an (n = 8, m = 6, ω = 1)
auto-encoder trained the same way on `reach_obstacle` exploration data, then a leave-one-out linear
probe (:func:`april.perception.probe_r2`) from the encoding of the first frame of 300 fresh resets
(seeds 20,000+) to the box centre: ``r2_latent`` (all 8 dims), ``r2_semantic`` (dims 0:6) and
``r2_state`` (the exact s̄, the baseline: what knowing gripper and goal tells), each {x, y, z};
``free_std_train`` / ``free_std_resets``: the spread of the free dims over the training frames and
over those resets (where only goal and box move). ``box_probe.goal_first_frame`` (Table 3's
largest failure class, a goal perceived off at the start): over the same resets, the fraction whose
goal the arm or the box hides entirely (0 visible pixels, :func:`april.envs.visibility.goal_pixels`) and the
first frame's goal error (Euclidean, metres) with the share farther off than the success radius,
for visible and for hidden goals (:func:`hidden_goal_split`).
``decoder`` (issue 26: does the decoder draw the goal?): on the same validation oracle frames, the
default fit's own decoder (``default``: eq. 9's plain L1, what decoding was before) and its drawing
decoder (``candidate``: ``perception.draw_epochs`` on the same encoder, what decoding is now), each
with ``goal_pixel_recall``, ``false_goal_px`` (goal-coloured pixels a frame where the input has none),
``far_goal_px`` (those farther than 3 pixels from the input's sphere), ``goal_sweep_corr`` (20 latents)
and ``arm_l1``; the perceived gripper / goal error is the encoder's,
the same for both. Top-level ``goal_pixel_recall``, ``goal_sweep_corr`` (the drawing decoder's) and
``arm_l1_ratio`` (drawing / own) are issue 26's keys (:mod:`april.decoder_checks`).
Writes results/perception.json and results/perception.md.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import typer

from april.bench.box import BOX_TARGETS, box_frames, measure_box
from april.config import EnvConfig, ExploreConfig, PerceptionConfig, load_config
from april.decoder_checks import (
    arm_l1,
    far_goal_px,
    goal_image_directions,
    goal_mask,
    goal_pixel_recall,
    goal_sweep_corr,
)
from april.envs import make
from april.envs.dataset import collect_random, explore_options
from april.envs.policies import oracle_action
from april.envs.visibility import goal_pixels
from april.metrics import SEMANTIC_NAMES, NullSink
from april.perception import evaluate_perception, probe_r2, train_perception
from april.replay import GOAL
from april.results import markdown_table, write_results
from april.splits import VALIDATION_EPISODES, VALIDATION_SEED
from april.variants import fit_perception, perception_groups

log = logging.getLogger(__name__)
# Issue 33's candidates: what makes the (8,6) free dims hold the box, each a config override of the default
# (8,6) `reach_obstacle` fit; BOX_BEFORE is the recipe before issue 33 (eq. 9's plain mean, dense free dims).
# (a)-(c) and (e) keep the dense free dims of eq. 9; (d), the free dims as soft-argmax keypoints with the box
# weight of (a), is the default since issue 33 (docs/design.md).
BOX_BEFORE = "eq. 9, plain L1 (before)"
DENSE = {"perception.free_keypoints": False}
BOX_CANDIDATES: dict[str, dict[str, Any]] = {
    BOX_BEFORE: {**DENSE, "perception.box_weight": 0.0},
    "(a) box pixels weigh 1 + 100": {**DENSE, "perception.box_weight": 100.0},
    "(b) box pixels weigh 1 + 300": {**DENSE, "perception.box_weight": 300.0},
    "(c) moving pixels weigh 1 + 10 (whole fit)": {
        **DENSE,
        "perception.box_weight": 0.0,
        "perception.recon_weight": 10.0,
        "perception.weights_decoder_only": False,
    },
    "(d) free dims as keypoints + box pixels 1 + 100": {},
    "(e) 3 box-only re-renders + box pixels 1 + 100": {
        **DENSE,
        "explore.box_resamples": 3,
        "perception.box_weight": 100.0,
    },
}
DECODER_TARGETS = {"goal_pixel_recall": 0.6, "goal_sweep_corr": 0.9, "arm_l1_ratio": 1.1}
REFERENCE_CM = {"x": 1.7, "y": 1.7, "z": 1.7, "gx": 2.3, "gy": 2.3, "gz": 2.3}  # the upper ends


def oracle_frames(env_cfg: EnvConfig, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames and s̄ along the scripted oracle's episodes (reset seeds seed, seed+1, ...)."""
    env = make(env_cfg)
    frames, states = [], []
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            done = False
            while True:
                frames.append(obs["image"])
                states.append(obs["state"])
                if done:
                    break
                obs, _, term, trunc, _ = env.step(oracle_action(obs["state"]))
                done = term or trunc
    finally:
        env.close()
    return np.stack(frames), np.stack(states)


def hidden_goal_split(err_m: np.ndarray, visible_px: np.ndarray, radius: float) -> dict[str, float]:
    """First-frame goal errors (metres) split by whether any goal pixel is visible (``goal_first_frame``)."""
    err_m, hidden = np.asarray(err_m, dtype=np.float64), np.asarray(visible_px) == 0
    if err_m.shape != hidden.shape or err_m.ndim != 1:
        raise ValueError(f"hidden_goal_split: {err_m.shape} errors against {hidden.shape} pixel counts")
    out: dict[str, float] = {"hidden_fraction": float(hidden.mean()), "radius_m": float(radius)}
    for name, mask in (("visible", ~hidden), ("hidden", hidden)):
        side = err_m[mask] if mask.any() else np.full(1, np.nan)
        out[f"err_{name}_m"], out[f"off_{name}"] = float(side.mean()), float((side > radius).mean())
    off = err_m > radius
    out["off_that_are_hidden"] = float(hidden[off].mean()) if off.any() else float("nan")
    return out


def box_candidates(quick: bool) -> tuple[dict[str, Any], Any, Any, dict[str, Any]]:
    """Issue 33's candidates (:data:`BOX_CANDIDATES`), each fitted as a Table 3 (8,6) run fits it on the same
    `reach_obstacle` exploration data and measured by :func:`april.bench.box.measure_box` on the validation
    resets; returns the section, the data, and the default's model and fit report."""
    base = {"env.name": "reach_obstacle", "input": "perceived", "perception.n": 8, "perception.m": 6}
    quick_fit = {"perception.epochs": 2} if quick else {}
    cfg = load_config(overrides={**base, **quick_fit})
    episodes = 3 if quick else cfg.explore_total
    data: dict[tuple, Any] = {}  # one collection (same seed) per candidate's explore options

    def explore_data(c: Any) -> Any:
        key = tuple(sorted(explore_options(c.explore).items()))
        if key not in data:
            data[key] = collect_random(c.env, episodes, seed=3_000_000, **explore_options(c.explore))
        return data[key]

    ds = explore_data(cfg)
    frames = box_frames(cfg.env, 30 if quick else VALIDATION_EPISODES, 5 if quick else 30)
    rows: dict[str, Any] = {}
    default = None
    for name, overrides in BOX_CANDIDATES.items():
        c = load_config(overrides={**base, **quick_fit, **overrides})
        model, report = fit_perception(c, explore_data(c), NullSink(), None)
        rows[name] = {
            **measure_box(model, frames),
            "fit_s": report["fit_s"],
            "overrides": overrides,
            "is_default": c.perception == cfg.perception and c.explore == cfg.explore,
        }
        log.info("box candidate %s: %s", name, {k: v for k, v in rows[name].items() if isinstance(v, float)})
        if rows[name]["is_default"]:
            default = (model, report)
    if default is None:
        raise ValueError("box_candidates: no candidate is the default recipe; list it in BOX_CANDIDATES")
    before = rows[BOX_BEFORE]
    chosen = next(name for name, r in rows.items() if r["is_default"])
    section = {
        "candidates": rows,
        "default": chosen,
        "before": BOX_BEFORE,
        "episodes": episodes,
        "fit_s_ratio": rows[chosen]["fit_s"] / before["fit_s"],
        **{k: rows[chosen][k] for k in (*BOX_TARGETS, "box_sweep_corr", "goal_err_cm", "gripper_err_cm")},
    }
    return section, ds, default[0], default[1]


def box_probe(quick: bool) -> dict[str, Any]:
    """The ``box_probe`` figures (module doc) of the default (8,6) encoder, fitted as a Table 3 run fits it,
    and issue 33's candidates (``box_probe.candidates``)."""
    section, ds, model, report = box_candidates(quick)
    env_cfg = ds.env_config
    episodes = section["episodes"]
    frames, _ = ds.perception_frames()
    env = make(env_cfg)
    images, boxes, sbar, visible = [], [], [], []
    try:
        for i in range(40 if quick else 300):
            obs, info = env.reset(seed=20_000 + i)
            images.append(obs["image"])
            boxes.append(info["obstacle"]["pos"])
            sbar.append(obs["state"])
            visible.append(goal_pixels(env)[0])
    finally:
        env.close()
    z, box = model.encode(np.stack(images)), np.asarray(boxes)
    goal_err = np.linalg.norm(z[:, GOAL] - np.asarray(sbar)[:, GOAL], axis=1)
    axes = ("x", "y", "z")

    def r2(features: np.ndarray) -> dict[str, float]:
        return dict(zip(axes, probe_r2(features, box).tolist(), strict=True))

    z_train = model.encode(frames[:: max(1, len(frames) // 2000)])
    return {
        "resets": len(images),
        "episodes": episodes,
        "r2_latent": r2(z),
        "r2_semantic": r2(z[:, :6]),
        "r2_state": r2(np.asarray(sbar)),
        "free_std_train": z_train[:, 6:].std(axis=0).tolist(),
        "free_std_resets": z[:, 6:].std(axis=0).tolist(),
        "goal_first_frame": hidden_goal_split(goal_err, np.asarray(visible), env_cfg.distance_threshold),
        "fit_s": report["fit_s"],
        "free_dims": section,
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Collect, train, measure; print the table and write results/perception.{json,md}."""
    torch.set_num_threads(2)
    load = os.getloadavg()[0]
    explore = ExploreConfig()
    cfg = PerceptionConfig(epochs=2) if quick else PerceptionConfig()
    episodes = 3 if quick else explore.total(images=True)  # what a perceived run renders
    t = time.perf_counter()
    ds = collect_random(EnvConfig(), episodes, seed=1_000_000, **explore_options(explore))
    rand = collect_random(EnvConfig(), 2 if quick else 10, seed=2_000_000, goal_resamples=0)
    test_frames, test_states = oracle_frames(EnvConfig(), 5 if quick else 50, seed=VALIDATION_SEED)
    collect_s = time.perf_counter() - t
    frames, states = ds.perception_frames()
    with tempfile.TemporaryDirectory() as tmp:
        model, report = train_perception(
            frames, states, cfg, seed=0, groups=perception_groups(ds), out_dir=tmp
        )
        grid = Path(tmp) / "reconstructions.png"
        out_png = Path(__file__).resolve().parents[2] / "results" / "perception_reconstructions.png"
        if not quick:
            out_png.parent.mkdir(parents=True, exist_ok=True)
            out_png.write_bytes(grid.read_bytes())
    test_err = evaluate_perception(model, test_frames, test_states)
    rand_err = evaluate_perception(model, rand.images, rand.states)
    decoder = decoder_section(model, frames, cfg, report["draw_s"], test_frames, test_err, quick)
    data = {
        "oracle_err_m": test_err,
        "random_err_m": rand_err,
        "val_err_m": report.get("err_m", {}),
        "loss_recon": report["loss_recon"],
        "loss_cond": report["loss_cond"],
        "fit_s": report["fit_s"],
        "collect_s": collect_s,
        "frames": int(len(frames)),
        "train_frames": report["train_frames"],
        "renders": int(ds.renders),
        "test_frames": int(len(test_frames)),
        "random_frames": int(len(rand.images)),
        "load_avg_1m": load,
        "config": cfg.model_dump(mode="json"),
        "quick": quick,
        "box_probe": (box := box_probe(quick)),
        "decoder": decoder,
        **{k: decoder[k] for k in DECODER_TARGETS},
        **{k: box["free_dims"][k] for k in (*BOX_TARGETS, "box_sweep_corr")},
        "box_goal_err_cm": box["free_dims"]["goal_err_cm"],
        "box_gripper_err_cm": box["free_dims"]["gripper_err_cm"],
    }
    rows = [
        {
            "axis": k,
            "oracle-path error (cm)": 100 * test_err.get(k, float("nan")),
            "random-walk error (cm)": 100 * rand_err.get(k, float("nan")),
            "held-out error (cm)": 100 * data["val_err_m"].get(k, float("nan")),
            "issue's reference (cm)": REFERENCE_CM[k],
            "beats reference": "yes" if 100 * test_err.get(k, 1e9) <= REFERENCE_CM[k] else "NO",
        }
        for k in SEMANTIC_NAMES
    ]
    body = (
        f"Default PerceptionConfig (n = m = 6, ω = 1), {data['train_frames']} training frames from "
        f"{episodes} random episodes with {explore.goal_resamples} goal re-renders per step "
        f"({data['renders']} renders); oracle paths: {data['test_frames']} frames along the oracle's paths "
        f"on 50 validation resets; random walk: {data['random_frames']} frames of fresh random episodes.\n\n"
        + markdown_table(rows)
        + f"\nFit: {data['fit_s']:.0f} s on 2 threads (1-minute load average at the start: {load:.1f}; "
        f"the machine is shared). Final L_r {data['loss_recon']:.4f}, L_c {data['loss_cond']:.4f}.\n"
        + _candidates_md(data["box_probe"]["free_dims"])
        + _box_section(data["box_probe"])
        + _decoder_section_md(decoder)
        + (
            "\nReconstructions (input | reconstruction): `results/perception_reconstructions.png`.\n"
            if not quick
            else "\nQUICK smoke budget, not a result.\n"
        )
    )
    write_results("perception_quick" if quick else "perception", data, body, title="Perception accuracy")
    typer.echo(markdown_table(rows))
    return data


def decoder_section(
    model: Any,
    frames: np.ndarray,
    cfg: PerceptionConfig,
    draw_s: float,
    val_frames: np.ndarray,
    err: dict[str, float],
    quick: bool,
) -> dict[str, Any]:
    """Issue 26's figures for the default ``model``'s own decoder and its drawing decoder (module doc);
    ``err``: the encoder's errors on ``val_frames`` (:func:`evaluate_perception`), which both share."""
    if model.drawer is None:
        raise ValueError("decoder_section: the model has no drawing decoder (perception.draw_epochs = 0)")
    env = make(EnvConfig())
    try:
        directions = goal_image_directions(env)
    finally:
        env.close()
    mean = frames.mean(axis=0)
    pick = np.linspace(0, len(val_frames) - 1, 4 if quick else 20).astype(int)
    recipe = {k: getattr(cfg, k) for k in ("draw_epochs", "draw_lr", "draw_recon_weight", "draw_goal_weight")}
    out: dict[str, Any] = {"candidate_recipe": recipe, "candidate_fit_s": draw_s}
    z, z_pick = model.encode(val_frames), model.encode(val_frames[pick])
    for name, drawn in (("default", False), ("candidate", True)):
        recon = model.decode(z, drawn=drawn)
        false_px = goal_mask(recon[..., :3]) & ~goal_mask(val_frames[..., :3])
        out[name] = {
            "goal_pixel_recall": goal_pixel_recall(val_frames[..., :3], recon[..., :3]),
            "false_goal_px": float(false_px.sum() / len(val_frames)),
            "far_goal_px": far_goal_px(val_frames[..., :3], recon[..., :3]),
            "input_goal_px": float(goal_mask(val_frames[..., :3]).sum() / len(val_frames)),
            "goal_sweep_corr": goal_sweep_corr(model, z_pick, directions, drawn=drawn),
            "arm_l1": arm_l1(val_frames[..., :3], recon[..., :3], mean[..., :3]),
            "gripper_err_cm": 100 * float(np.mean([err[k] for k in ("x", "y", "z")])),
            "goal_err_cm": 100 * float(np.mean([err[k] for k in ("gx", "gy", "gz")])),
        }
    out["goal_pixel_recall"] = out["candidate"]["goal_pixel_recall"]
    out["goal_sweep_corr"] = out["candidate"]["goal_sweep_corr"]
    out["arm_l1_ratio"] = out["candidate"]["arm_l1"] / out["default"]["arm_l1"]
    return out


def _decoder_section_md(d: dict[str, Any]) -> str:
    keys = (
        "goal_pixel_recall",
        "false_goal_px",
        "far_goal_px",
        "goal_sweep_corr",
        "arm_l1",
        "gripper_err_cm",
        "goal_err_cm",
    )
    names = {"default": "the fit's own decoder", "candidate": "the drawing decoder"}
    rows = [{"decoder": label, **{k: d[name][k] for k in keys}} for name, label in names.items()]
    checks = [
        f"- [{'x' if ok else ' '}] {k} {d[k]:.2f} {'≥' if k != 'arm_l1_ratio' else '≤'} {t}"
        + ("" if ok else f" (gap {d[k] - t:+.2f})")
        for k, t in DECODER_TARGETS.items()
        for ok in [(d[k] <= t) if k == "arm_l1_ratio" else (d[k] >= t)]
    ]
    w = d["candidate_recipe"]
    return (
        "\n## Does the decoder draw the goal? (issue 26)\n\nThe default fit's own decoder (eq. 9's plain L1, "
        "what decoding was before) and its drawing decoder on the same encoder "
        f"({', '.join(f'`perception.{k}={v}`' for k, v in w.items())}; {d['candidate_fit_s']:.0f} s); "
        "measured on the validation oracle frames above (the input shows "
        f"{d['default']['input_goal_px']:.1f} goal pixels a frame). `false_goal_px`: goal-coloured pixels a "
        "frame where the input has none (most of them a sphere drawn a pixel or two larger); `far_goal_px`: those "
        "more than 3 pixels from the input's sphere; `arm_l1`: reconstruction L1 on the moving pixels other than the goal.\n\n"
        + markdown_table(rows)
        + "\nTargets (the drawing decoder; `arm_l1_ratio` = drawing / own; the errors in cm are the "
        "encoder's, shared):\n\n" + "\n".join(checks) + "\n"
    )


def _candidates_md(sec: dict[str, Any]) -> str:
    """Issue 33's candidates table and the targets of the chosen default."""
    keys = ("box_probe_r2", "box_pixel_recall", "box_sweep_corr", "goal_err_cm", "gripper_err_cm", "fit_s")
    rows = [
        {
            "candidate": name + (" **(default)**" if r["is_default"] else ""),
            **{k: r[k] for k in keys},
            "box x / y / z R²": " / ".join(f"{r['box_probe_r2_xyz'][a]:.2f}" for a in ("x", "y", "z")),
            "R² from all n dims": r["box_probe_r2_all"],
            "own decoder recall": r["box_pixel_recall_own"],
            "false box px": r["false_box_px"],
        }
        for name, r in sec["candidates"].items()
    ]
    chosen, before = sec["candidates"][sec["default"]], sec["candidates"][sec["before"]]
    checks = [
        f"- [{'x' if sec[k] >= t else ' '}] {k} {sec[k]:.2f} ≥ {t}"
        + ("" if sec[k] >= t else f" (gap {sec[k] - t:+.2f})")
        for k, t in BOX_TARGETS.items()
    ]
    ratio = sec["fit_s_ratio"]
    checks.append(f"- [{'x' if ratio <= 1.2 else ' '}] fit wall time {ratio:.2f}× the plain fit's ≤ 1.2×")
    return (
        "\n## Do the free dims hold the box? The candidates (issue 33)\n\nEach candidate is an (n = 8, m = 6, "
        f"ω = 1) fit as a Table 3 run fits it, on the same `reach_obstacle` exploration ({sec['episodes']} random "
        f"episodes), measured on the validation resets: `box_probe_r2`, the leave-one-out linear probe from the "
        f"free dims 6, 7 alone of the first frame's encoding to the box centre, mean over x, y, on "
        f"{chosen['resets']} resets (the exact s̄'s: {before['box_probe_r2_state']:.2f}); `box_pixel_recall`, the "
        "share of the input's box-coloured pixels the decode (the drawing decoder, what the viewer shows) draws "
        f"box-coloured, on {chosen['path_frames']} frames along the oracle's paths (the input shows "
        f"{chosen['input_box_px']:.1f} a frame; the fit's own decoder beside it); `box_sweep_corr`, the probe's "
        "named dim for box x and for box y swept ±2 std, the decoded box's centroid against the value; the "
        "encoder's goal and gripper errors (cm, mean over axes) on those frames; the fit's seconds (2 threads, "
        "the same run, a shared machine).\n\n"
        + markdown_table(rows)
        + "\nTargets (the default):\n\n"
        + "\n".join(checks)
        + "\n"
    )


def _box_section(box: dict[str, Any]) -> str:
    rows = [
        {"features": label, **{f"box {a} R²": box[key][a] for a in ("x", "y", "z")}}
        for label, key in (
            ("φ_enc, all 8 dims", "r2_latent"),
            ("φ_enc, semantic dims 0:6", "r2_semantic"),
            ("exact s̄ (baseline)", "r2_state"),
        )
    ]
    std = ", ".join(
        f"{a:.2f} → {b:.2f}" for a, b in zip(box["free_std_train"], box["free_std_resets"], strict=True)
    )
    return (
        f"\n## Does the free latent hold the box? (Table 3's mechanism)\n\nAn n = 8, m = 6, ω = 1 "
        f"auto-encoder trained the same way on `reach_obstacle` ({box['episodes']} random episodes, fit "
        f"{box['fit_s']:.0f} s); leave-one-out linear probe from the first frame's encoding to the box "
        f"centre over {box['resets']} fresh resets (1: holds it linearly; ≤ 0: nothing).\n\n"
        + markdown_table(rows)
        + f"\nSpread of the free dims 6, 7 (std), training frames → resets (arm still, goal and box "
        f"moving): {std}.\n" + _hidden_goal_section(box["goal_first_frame"], box["resets"])
    )


def _hidden_goal_section(g: dict[str, float], resets: int) -> str:
    rows = [
        {
            "first frame": f"goal {key}",
            "share of resets": share,
            "goal error (cm)": 100 * g[f"err_{key}_m"],
            f"perceived > {100 * g['radius_m']:.0f} cm off": g[f"off_{key}"],
        }
        for key, share in (("visible", 1 - g["hidden_fraction"]), ("hidden", g["hidden_fraction"]))
    ]
    return (
        f"\n## Goals hidden at the first frame (Table 3's largest failure class)\n\nThe same encoder "
        f"and {resets} resets: the goal error of the first frame (Euclidean), where at least one goal "
        f"pixel is visible and where the arm or the box hides the sphere entirely.\n\n"
        + markdown_table(rows)
        + f"\nOf the goals perceived farther off than the success radius, "
        f"{g['off_that_are_hidden']:.0%} are hidden ones.\n"
    )
