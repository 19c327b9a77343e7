"""Rollout playback: a stored episode replayed in the scene, step by step, with the GP's imagination.

:func:`prepare_episode` turns an :class:`~april.metrics.EpisodeRecord` into an :class:`EpisodeView`
once, when the episode is picked: body poses per step from the recorded joint positions (forward
kinematics, ``mj_kinematics``), the observation frames (stored ones, else rendered from the
recorded state by the env's own renderer), the perceived latents (stored, else encoded) and the
decoder's reconstructions, and the GP's imagined trajectory from the same start under the same
actions. :class:`Playback` then only assigns: step t sets every body frame to the poses of step t,
the trail to the path so far, the goal line, the camera frustum's image and the GUI images.

The imagined trajectory is the GP's mean rollout p̂_{t+1} = p̂_t + μ(p̂_t, a_t) (eq. 6, 8) and its
±2σ band uses the accumulated predictive variance Σ_{k≤t} σ²(p̂_k, a_k) per axis. Departure, named:
this treats step errors as independent and ignores how uncertainty in p̂_t propagates through μ
(no moment matching); it is a picture of model error, not a calibrated forecast.
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import numpy as np
import trimesh
import viser
from PIL import Image

from april.envs.render import split_views, tile_views
from april.metrics import EpisodeRecord
from server.viewer.fmt import cm, num, signed
from server.viewer.scene import LEGEND, ROOT, MujocoScene, kinematics, swatch

log = logging.getLogger(__name__)

UPSCALE = 4  # observation images are tiny (64²); shown nearest-neighbour upscaled
TRAIL_RGB = (250, 200, 40)
IMAGINED_RGB = (160, 60, 220)  # purple
GOAL_LINE_RGB = (230, 30, 30)
DEFAULT_FPS = 10
MAX_FPS = 60
_kin_lock = threading.Lock()  # kinematics() writes the shared model's obstacle pose


class Encoder(Protocol):
    """The part of ``april.perception.PerceptionModel`` playback uses."""

    n: int
    m: int

    def encode(self, images: np.ndarray) -> np.ndarray: ...

    def decode(self, latents: np.ndarray) -> np.ndarray: ...


class Dynamics(Protocol):
    """The part of ``april.gp.GPDynamics`` playback uses."""

    def predict(self, pos: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class EpisodeView:
    """One episode, prepared for playback (see module doc). Arrays have T+1 rows unless noted."""

    record: EpisodeRecord
    xpos: np.ndarray  # (T+1, nbody, 3)
    xquat: np.ndarray  # (T+1, nbody, 4)
    gripper: np.ndarray  # (T+1, 3) recorded s̄[:3]
    goal: np.ndarray  # (3,)
    actions: np.ndarray  # (T, 3)
    rewards: np.ndarray  # (T,)
    frames: np.ndarray | None = None  # (T+1, H, W, 3) uint8
    perceived: np.ndarray | None = None  # (T+1, n)
    recon: np.ndarray | None = None  # (T+1, H, W, 3) uint8
    imagined: np.ndarray | None = None  # (T+1, 3)
    imagined_std: np.ndarray | None = None  # (T+1, 3)
    m: int = 0  # how many leading perceived dims are semantic (metres): the run's perception.m

    @property
    def steps(self) -> int:
        """T, the number of actions (the last timestep index)."""
        return len(self.actions)


def imagine(gp: Dynamics, start: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The GP's mean rollout from ``start`` under ``actions`` and its accumulated std (module doc)."""
    T = len(actions)
    path = np.zeros((T + 1, 3))
    var = np.zeros((T + 1, 3))
    path[0] = start
    for t in range(T):
        mean, v = gp.predict(path[t][None], np.asarray(actions[t], dtype=np.float64)[None])
        path[t + 1] = path[t] + mean[0]
        var[t + 1] = var[t] + v[0]
    return path, np.sqrt(var)


def prepare_episode(
    record: EpisodeRecord,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    *,
    perception: Encoder | None = None,
    gp: Dynamics | None = None,
    render: Callable[[EpisodeRecord], np.ndarray] | None = None,
    m: int | None = None,
) -> EpisodeView:
    """Compute everything playback shows for ``record`` (module doc). ``render`` makes the frames of
    an episode stored without them; ``m`` (default: the decoder's) says how many perceived dims are
    semantic."""
    qpos = np.asarray(record.qpos, dtype=np.float64)
    states = np.asarray(record.states, dtype=np.float64)
    if qpos.ndim != 2 or len(qpos) != len(states) or qpos.shape[1] != model.nq:
        raise ValueError(
            f"episode {record.phase} #{record.index}: qpos must be (T+1={len(states)}, nq={model.nq}) joint "
            f"positions, got shape {qpos.shape}; re-run with a version that records info['qpos']"
        )
    obstacle_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
    obstacle = np.asarray(record.obstacle["pos"]) if record.obstacle and obstacle_body >= 0 else None
    xs, qs = [], []
    with _kin_lock:
        for q in qpos:
            x, xq = kinematics(model, data, q, obstacle, obstacle_body if obstacle_body >= 0 else None)
            xs.append(x)
            qs.append(xq)
    view = EpisodeView(
        record=record,
        xpos=np.stack(xs),
        xquat=np.stack(qs),
        gripper=states[:, :3],
        goal=np.asarray(record.goal, dtype=np.float64),
        actions=np.asarray(record.actions, dtype=np.float64).reshape(-1, 3),
        rewards=np.asarray(record.rewards, dtype=np.float64),
        m=int(m if m is not None else (perception.m if perception is not None else 0)),
    )
    frames = record.frames
    if frames is None and render is not None:
        frames = render(record)
    view.frames = None if frames is None else np.asarray(frames, dtype=np.uint8)
    if record.perceived is not None:
        view.perceived = np.asarray(record.perceived, dtype=np.float64)
    elif perception is not None and view.frames is not None:
        view.perceived = perception.encode(view.frames)
    if perception is not None and view.perceived is not None and view.perceived.shape[1] == perception.n:
        view.recon = perception.decode(view.perceived)
    if gp is not None and view.steps > 0:
        view.imagined, view.imagined_std = imagine(gp, view.gripper[0], view.actions)
    return view


def perceived_error_text(semantic: np.ndarray, gripper: np.ndarray, goal: np.ndarray) -> str:
    """ "perceived vs true: gripper 1.2 cm, goal 3.4 cm" for the semantic dims there are (m ≥ 3, ≥ 6)."""
    parts = [f"gripper {cm(float(np.linalg.norm(np.asarray(semantic[:3]) - gripper)))}"]
    if len(semantic) >= 6:
        parts.append(f"goal {cm(float(np.linalg.norm(np.asarray(semantic[3:6]) - goal)))}")
    return "perceived vs true: " + ", ".join(parts)


def upscale(image: np.ndarray, k: int = UPSCALE) -> np.ndarray:
    """Nearest-neighbour upscaling, so a 64² observation stays crisp at 256²; an observation of
    several camera views is shown with its views side by side."""
    image = tile_views(image)
    return np.ascontiguousarray(np.repeat(np.repeat(image, k, axis=0), k, axis=1))


@dataclass(frozen=True)
class Encoded:
    """An image and its PNG bytes, encoded once so that showing it is an assignment."""

    image: np.ndarray
    data: bytes


def encode_png(image: np.ndarray) -> Encoded:
    """PNG at zlib level 1: nearest-upscaled frames compress well and encode fast."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", compress_level=1)
    return Encoded(image, buf.getvalue())


def show_gui_image(handle: Any, enc: Encoded) -> None:
    """Assign pre-encoded bytes to a GUI image (what ``handle.image = ...`` does after encoding)."""
    handle._image = enc.image
    handle._format = "png"
    handle._data = enc.data


def show_frustum_image(handle: Any, enc: Encoded) -> None:
    """Assign pre-encoded bytes to a camera frustum's image."""
    handle._image = enc.image
    handle._format = "png"
    handle._image_data = enc.data


def _segments(points: np.ndarray) -> np.ndarray:
    """(N, 3) polyline → (max(N-1, 1), 2, 3) line segments (one degenerate segment for N = 1)."""
    if len(points) < 2:
        return np.stack([points[:1], points[:1]], axis=1)
    return np.stack([points[:-1], points[1:]], axis=1)


class Playback:
    """The playback controls of one client and the scene nodes they drive (see module doc)."""

    def __init__(
        self,
        scene: MujocoScene,
        gui: viser.GuiApi,
        atomic: Callable[[], contextlib.AbstractContextManager[Any]],
        blank: np.ndarray,
        on_step: Callable[[EpisodeView, int], None] | None = None,
    ) -> None:
        self.scene, self.api, self.gui, self.atomic = scene, scene.api, gui, atomic
        self.view: EpisodeView | None = None
        self.t = 0
        self.on_step = on_step
        self._blank = upscale(blank)
        self._play = threading.Event()
        self._closed = threading.Event()
        self._lock = threading.RLock()
        self.frames_shown = 0
        self.info = gui.add_markdown("_no episode selected_")
        self._label: str | None = None  # the loaded episode's label, sent with its first frame
        self.legend = gui.add_markdown(
            f"{LEGEND} · GP-imagined gripper {swatch(IMAGINED_RGB, 'purple')} (±2σ)"
        )
        self.timestep = gui.add_slider("timestep", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.buttons = gui.add_button_group("controls", ("◀ step", "play / pause", "step ▶"))
        self.fps = gui.add_slider("fps", min=1, max=MAX_FPS, step=1, initial_value=DEFAULT_FPS)
        self.loop = gui.add_checkbox("loop", False)
        self.step_info = gui.add_markdown("")
        self.obs_image = gui.add_image(self._blank, label="observation o_t", format="png")
        self.recon_image = gui.add_image(
            self._blank, label="decoder reconstruction φ_dec(φ_enc(o_t))", format="png"
        )
        # PNGs per step, made when a step is first shown (a switch shows step 0 at once instead of
        # encoding every step first: 0.6-1.2 s for 51 steps on a busy machine) and kept; a
        # background thread fills in the rest after a load, so playing stays an assignment
        self._obs: list[Encoded | None] | None = None
        self._recon: list[Encoded | None] | None = None
        self._cam: list[list[Encoded] | None] | None = None  # per step, per view
        self._generation = 0
        self._moving: set[str] | None = None
        self.timestep.on_update(self._on_timestep)
        self.buttons.on_click(self._on_button)
        self.trail = self.api.add_line_segments(
            f"{ROOT}/trail", _segments(np.zeros((1, 3))), TRAIL_RGB, thickness=0.004, visible=False
        )
        self.goal_line = self.api.add_line_segments(
            f"{ROOT}/goal_line", _segments(np.zeros((1, 3))), GOAL_LINE_RGB, thickness=0.002, visible=False
        )
        self.imagined: list[Any] = []
        self.imagined_now = self.api.add_icosphere(
            f"{ROOT}/imagined/now", radius=0.012, color=IMAGINED_RGB, opacity=0.8, visible=False
        )
        self._thread = threading.Thread(target=self._run, name="viewer-playback", daemon=True)
        self._thread.start()

    # --- episode ------------------------------------------------------------------------------
    def load(self, view: EpisodeView) -> None:
        """Show a new episode from its first step; draw its imagined trajectory."""
        with self._lock:
            self.pause()
            self.view = view
            r = view.record
            mark = "success" if r.success else "failure"
            # the episode's label goes out with its first frame (show(0)'s atomic group), never before
            # it: sent at once, it changed 1.8-3.1 s before the image did on a busy machine (issue 36)
            self._label = f"**{r.phase} #{r.index}** · {r.length} step{'' if r.length == 1 else 's'} · {mark}"
            for h in self.imagined:
                h.remove()
            self.imagined = []
            if view.imagined is not None and view.imagined_std is not None:
                self.imagined.append(
                    self.api.add_line_segments(
                        f"{ROOT}/imagined/trail", _segments(view.imagined), IMAGINED_RGB, thickness=0.003
                    )
                )
                sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
                n = len(view.imagined)
                self.imagined.append(
                    self.api.add_batched_meshes_simple(
                        f"{ROOT}/imagined/sigma2",
                        np.asarray(sphere.vertices, np.float32),
                        np.asarray(sphere.faces, np.uint32),
                        batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
                        batched_positions=view.imagined,
                        batched_scales=np.maximum(2.0 * view.imagined_std, 1e-4),
                        batched_colors=IMAGINED_RGB,
                        opacity=0.18,
                        cast_shadow=False,
                        receive_shadow=False,
                    )
                )
            self._obs = self._recon = self._cam = None
            if view.frames is not None:
                self._obs = [None] * len(view.frames)
                self._cam = [None] * len(view.frames)
            if view.recon is not None:
                self._recon = [None] * len(view.recon)
            self._generation += 1
            # static bodies (world, table, obstacle) are posed once here, not every step
            moving = np.any(np.abs(view.xpos - view.xpos[:1]).max(-1) > 0, axis=0) | np.any(
                np.abs(view.xquat - view.xquat[:1]).max(-1) > 0, axis=0
            )
            self.scene.set_poses(view.xpos[0], view.xquat[0])
            self._moving = {n for n, b in self.scene.body_ids.items() if moving[b]}
            T = view.steps
            if T >= int(self.timestep.max):
                self.timestep.max = max(T, 1)
                self.timestep.value = 0
            else:
                self.timestep.value = 0
                self.timestep.max = max(T, 1)
            self.timestep.disabled = False
            self.trail.visible = self.goal_line.visible = True
            self.imagined_now.visible = view.imagined is not None
            self.show(0)
            generation = self._generation
        threading.Thread(
            target=self._encode_all, args=(view, generation), name="viewer-encode", daemon=True
        ).start()

    def _encoded(
        self, view: EpisodeView, t: int
    ) -> tuple[list[Encoded] | None, Encoded | None, Encoded | None]:
        """(camera views, observation, reconstruction) PNGs of step ``t``, encoded on first use."""
        obs, cam, recon = self._obs, self._cam, self._recon
        if obs is not None and cam is not None and view.frames is not None:
            if cam[t] is None:
                cam[t] = [encode_png(v) for v in split_views(view.frames[t])]
            if obs[t] is None:
                obs[t] = encode_png(upscale(view.frames[t]))
        if recon is not None and view.recon is not None and recon[t] is None:
            recon[t] = encode_png(upscale(view.recon[t]))
        return (
            None if cam is None else cam[t],
            None if obs is None else obs[t],
            None if recon is None else recon[t],
        )

    def _encode_all(self, view: EpisodeView, generation: int) -> None:
        """Encode the steps not shown yet, while ``view`` is still the loaded one."""
        for t in range(view.steps + 1):
            if self._closed.is_set() or self._generation != generation:
                return
            with self._lock:
                if self._generation != generation:
                    return
                self._encoded(view, t)

    # --- one step ----------------------------------------------------------------------------
    def show(self, t: int) -> None:
        """Set the scene and the panel to step ``t`` of the loaded episode."""
        with self._lock:
            view = self.view
            if view is None:
                return
            t = int(np.clip(t, 0, view.steps))
            self.t = t
            with self.atomic():
                self.scene.set_poses(view.xpos[t], view.xquat[t], only=self._moving)
                grip = view.gripper[t]
                perceived = None
                if view.perceived is not None:
                    perceived = view.perceived[t][: min(6, view.m)]
                self.scene.set_markers(grip, view.goal, perceived)
                self.trail.points = _segments(view.gripper[: t + 1])
                self.goal_line.points = np.stack([grip, view.goal])[None]
                if view.imagined is not None:
                    self.imagined_now.position = view.imagined[t]
                cam, obs, recon = self._encoded(view, t)
                if cam is not None and obs is not None:
                    for handle, enc in zip(self.scene.cameras, cam, strict=True):
                        show_frustum_image(handle, enc)
                    show_gui_image(self.obs_image, obs)
                if recon is not None:
                    show_gui_image(self.recon_image, recon)
                self.step_info.content = self._step_text(view, t)
                if self._label is not None:
                    self.info.content, self._label = self._label, None
                if int(self.timestep.value) != t:
                    self.timestep.value = t
            self.frames_shown += 1
        if self.on_step is not None:
            self.on_step(view, t)

    @staticmethod
    def _step_text(view: EpisodeView, t: int) -> str:
        dist = float(np.linalg.norm(view.gripper[t] - view.goal))
        lines = [f"t = {t} / {view.steps} · distance to goal {cm(dist)}"]
        if t < view.steps:
            a = ", ".join(signed(v, 2) for v in view.actions[t])
            lines.append(f"action a_t = ({a}) · reward r_t = {num(view.rewards[t], 0)}")
        else:
            lines.append("final state (no action)")
        if view.perceived is not None and view.m >= 3:
            lines.append(
                perceived_error_text(view.perceived[t][: min(6, view.m)], view.gripper[t], view.goal)
            )
        if view.imagined is not None and view.imagined_std is not None:
            err = float(np.linalg.norm(view.imagined[t] - view.gripper[t]))
            lines.append(f"GP imagined vs real: {cm(err)} apart, 2σ ≤ {cm(2 * view.imagined_std[t].max())}")
        return "  \n".join(lines)

    # --- controls ----------------------------------------------------------------------------
    def _on_timestep(self, event: Any) -> None:
        if event.client is not None:  # a drag in the page; our own assignments come back with None
            self.show(int(self.timestep.value))

    def _on_button(self, event: Any) -> None:
        which = self.buttons.value
        if which == "play / pause":
            self.toggle()
        elif which.startswith("◀"):
            self.pause()
            self.show(self.t - 1)
        else:
            self.pause()
            self.show(self.t + 1)

    def play(self) -> None:
        if self.view is None:
            return
        if self.t >= self.view.steps:
            self.show(0)
        self._play.set()

    def pause(self) -> None:
        self._play.clear()

    def toggle(self) -> None:
        self.pause() if self._play.is_set() else self.play()

    @property
    def playing(self) -> bool:
        return self._play.is_set()

    def _run(self) -> None:
        """The play loop: one step per 1/fps seconds while playing (paced on a monotonic clock)."""
        next_at = time.perf_counter()
        while not self._closed.is_set():
            if not self._play.wait(timeout=0.2):
                next_at = time.perf_counter()
                continue
            view = self.view
            if view is None:
                self.pause()
                continue
            if self.t >= view.steps:
                if self.loop.value:
                    self.show(0)
                else:
                    self.pause()
                    continue
            else:
                self.show(self.t + 1)
            next_at += 1.0 / max(float(self.fps.value), 1.0)
            delay = next_at - time.perf_counter()
            if delay > 0:
                self._closed.wait(delay)
            else:
                next_at = time.perf_counter()

    def close(self) -> None:
        self._closed.set()
        self._play.clear()
        self._thread.join(timeout=2.0)
