"""Ask the policy a question: drag the goal (and the box) in the scene; the run's policy acts, live.

One :class:`LivePolicy` per viewer session, built when the user presses **Start**. It owns a real
MuJoCo env of the run's config (rendering, on its own thread: MuJoCo's EGL context belongs to the
thread that made it), the run's trained policy (``policy.pt``) and, for a perceived run, its
perception network. Each step is the run's own test-time loop on that env:

    o_t (rendered) → φ_enc(o_t) → policy → a_t → env.step(a_t) → o_{t+1} rendered → draw

and *draw* poses the arm, moves the true and perceived gripper/goal markers (with the error in cm)
and shows the camera's image beside the decoder's φ_dec(φ_enc(o_t)). A ground-truth-input run's
policy acts on s̄, not on the image (the panel says so); the camera image is still shown.

The goal sphere (and on ``reach_obstacle`` the box) carries viser transform controls. A drag moves
the env's goal (the box's body) to where it was dropped and starts a new live episode from the arm's
current pose: the policy then steps until it reaches the goal or runs out of its T steps.
**Record this episode** stores the live episode so far into the run's episodes (phase ``live``,
stored like every other episode: the Run page lists it and the viewer plays it back).

``step_ms`` keeps each step's time from encoding o_t to the drawn update being sent (the
``live_policy_step_ms`` of ``april bench viewer``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import viser

from april.config import RLInput, RunConfig
from april.envs import make
from april.envs.reach import TARGET_RANGE
from april.envs.render import split_views
from april.evaluate import observe_gt
from april.metrics import EpisodeRecord
from server.viewer.fmt import cm, num, signed
from server.viewer.playback import (
    encode_png,
    perceived_error_text,
    show_frustum_image,
    show_gui_image,
    upscale,
)
from server.viewer.scene import ROOT, MujocoScene

log = logging.getLogger(__name__)

POLICY_ARTIFACT = "policy.pt"
LIVE_PHASE = "live"
LIVE_SEED = 20_000  # the live env's first reset (arm start, goal, box); any seed clear of the test set
DEFAULT_LIVE_FPS = 10
MAX_LIVE_FPS = 60
GIZMO_SCALE = 0.12
# what the panel says while the live env waits for its first drag (t stays 0 until then)
WAITING_NOTE = (
    "waiting for a drag: move {what} with its arrows (or press Reset arm) and the policy steps towards it"
)
START_TIMEOUT_S = 300.0  # a start is 1-12 s here (quiet / three busy loops beside it)


class LivePolicy:
    """The live env, policy and observer of one session, driven from its own thread (module doc)."""

    def __init__(
        self,
        cfg: RunConfig,
        agent: Any,
        perception: Any,
        scene: MujocoScene,
        *,
        obs_image: Any,
        decoded_image: Any,
        status: Any,
        atomic: Callable[[], Any],
        flush: Callable[[], None],
        fps: Callable[[], float] = lambda: DEFAULT_LIVE_FPS,
    ) -> None:
        self.cfg, self.agent, self.perception, self.scene = cfg, agent, perception, scene
        self.obs_image, self.decoded_image, self.status = obs_image, decoded_image, status
        self.atomic, self.flush, self.fps = atomic, flush, fps
        self.policy = agent.policy(deterministic=cfg.budget.eval_deterministic)
        self.m = cfg.perception.m if cfg.input != RLInput.gt else 0
        self.step_ms: list[float] = []
        self.steps_taken = 0
        self.episodes_started = 0
        self.error: str | None = None
        self.t = 0
        self.done = True
        self._cmd: list[tuple[str, Any]] = []
        self._cmd_lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._ready = threading.Event()
        self._rec: dict[str, list[Any]] = {}
        self._rec_lock = threading.Lock()
        self.goal: np.ndarray | None = None
        self.box: np.ndarray | None = None
        self._thread = threading.Thread(target=self._run, name="viewer-live", daemon=True)
        self._thread.start()

    # --- commands (any thread) ----------------------------------------------------------------
    def move_goal(self, pos: np.ndarray) -> None:
        """The goal was dragged to ``pos``: a new live episode towards it from the arm's pose."""
        self._command("goal", np.asarray(pos, dtype=np.float64).copy())

    def move_box(self, pos: np.ndarray) -> None:
        self._command("box", np.asarray(pos, dtype=np.float64).copy())

    def reset_arm(self) -> None:
        """Back to the arm's start pose (the live env's first reset), goal and box where they are."""
        self._command("reset", None)

    def _command(self, kind: str, arg: Any) -> None:
        with self._cmd_lock:
            self._cmd = [c for c in self._cmd if c[0] != kind] + [(kind, arg)]  # coalesce drags
        self._wake.set()

    def wait_ready(self, timeout: float = 60.0) -> bool:
        return self._ready.wait(timeout)

    # --- the loop (the live thread) -----------------------------------------------------------
    def _run(self) -> None:
        try:
            self.env = make(self.cfg.env.model_copy(update={"render": True}))
            self._observe = self._make_observer()
            obs, info = self.env.reset(seed=LIVE_SEED)
            d = self.env.data  # the start pose: joints and the mocap target the arm is driven to
            self._start = (d.qpos.copy(), d.qvel.copy(), d.mocap_pos.copy(), d.mocap_quat.copy())
            self.goal = self.env.goal
            body = mujoco.mj_name2id(self.env.model, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
            self._box_body = body if body >= 0 else None
            self.box = None if self._box_body is None else self.env.model.body_pos[body].copy()
            if self._closed.is_set():  # given up on while it started (LivePanel.start): draw nothing
                self.env.close()
                self._ready.set()
                return
            self._begin(obs, waiting=True)  # the first frame: it steps once the goal is dragged (or Reset)
            self._ready.set()
        except Exception as e:  # shown in the panel; the viewer keeps working
            log.exception("viewer live: could not start")
            self.error = f"could not start the live policy: {e}"
            self.status.content = f"**{self.error}**"
            self._ready.set()
            return
        next_at = time.perf_counter()
        try:
            while not self._closed.is_set():
                if self._apply_commands():
                    next_at = time.perf_counter()
                if self.done:
                    self._wake.wait(0.2)
                    self._wake.clear()
                    continue
                self._step()
                next_at += 1.0 / max(float(self.fps()), 1.0)
                delay = next_at - time.perf_counter()
                if delay > 0:
                    self._wake.wait(delay)  # a drag wakes it at once
                    self._wake.clear()
                else:
                    next_at = time.perf_counter()
        except Exception as e:
            log.exception("viewer live: the loop failed")
            self.error = f"the live policy stopped: {e}"
            self.status.content = f"**{self.error}**"
        finally:
            self.env.close()

    def _make_observer(self) -> Any:
        if self.cfg.input == RLInput.gt:
            return observe_gt
        # Lazy on purpose: torch and gpytorch, for a perceived run only.
        from april.variants import PerceivedObserver, holds_free

        return PerceivedObserver(
            self.perception, with_gt=self.cfg.input == RLInput.gt_perceived, hold=holds_free(self.cfg)
        )

    def _apply_commands(self) -> bool:
        with self._cmd_lock:
            cmds, self._cmd = self._cmd, []
        if not cmds:
            return False
        env = self.env
        for kind, arg in cmds:
            if kind == "goal":
                env._fetch.goal = arg.copy()  # the env draws the goal site at _fetch.goal
                self.goal = arg.copy()
            elif kind == "box" and self._box_body is not None:
                env.model.body_pos[self._box_body] = arg
                self.box = arg.copy()
            elif kind == "reset":
                d = env.data
                d.qpos[:], d.qvel[:], d.mocap_pos[:], d.mocap_quat[:] = self._start
        env._fetch._render_callback()  # moves the goal site and runs mj_forward
        self._begin(env._obs())
        return True

    def _begin(self, obs: dict[str, np.ndarray], waiting: bool = False) -> None:
        """A new live episode from the env's current state (``obs``): records restart, t = 0. With
        ``waiting`` (the first frame) it takes no step until a drag or Reset, and says so."""
        env = self.env
        env.t = 0
        begin = getattr(self._observe, "begin_episode", None)
        if begin is not None:
            begin()
        x = self._observe(obs)
        with self._rec_lock:
            self._rec = {
                "states": [obs["state"].tolist()],
                "qpos": [env.qpos().tolist()],
                "frames": [obs["image"]],
                "perceived": [self._latent(x).tolist()] if self.m else [],
                "actions": [],
                "rewards": [],
                "goal": [env.goal.tolist()],
                "box": [None if self.box is None else self.box.tolist()],
                "success": [False],
            }
        self._x, self._obs = x, obs
        self.t, self.done = 0, waiting
        self.episodes_started += 1
        self._draw(obs, x, note=WAITING_NOTE.format(what=self._what()) if waiting else "new goal: stepping")

    def _what(self) -> str:
        return "the goal sphere" + (" or the box" if self._box_body is not None else "")

    def _latent(self, x: np.ndarray) -> np.ndarray:
        latent_of = getattr(self._observe, "latent_of", None)
        return np.asarray(latent_of(x) if latent_of is not None else x, dtype=np.float64)

    def _step(self) -> None:
        t0 = time.perf_counter()
        a = np.asarray(self.policy(self._x[None]), dtype=np.float64).reshape(3)  # act on the input
        obs, r, term, trunc, info = self.env.step(a)  # physics, then o_{t+1} rendered
        x = self._observe(obs)  # encode
        self.t += 1
        with self._rec_lock:
            self._rec["actions"].append(np.clip(a, -1.0, 1.0).tolist())
            self._rec["rewards"].append(float(r))
            self._rec["states"].append(obs["state"].tolist())
            self._rec["qpos"].append(info["qpos"].tolist())
            self._rec["frames"].append(obs["image"])
            if self.m:
                self._rec["perceived"].append(self._latent(x).tolist())
            self._rec["success"][0] = bool(term)
        self._x, self._obs = x, obs
        self.steps_taken += 1
        if term or trunc:
            self.done = True
        note = ""
        if term:
            note = f"reached the goal in {self.t} step{'' if self.t == 1 else 's'}"
        elif trunc:
            note = f"did not reach the goal in {self.t} steps"
        self._draw(obs, x, note=note, action=a, reward=float(r))
        self.step_ms.append((time.perf_counter() - t0) * 1000.0)

    def _draw(
        self,
        obs: dict[str, np.ndarray],
        x: np.ndarray,
        *,
        note: str = "",
        action: np.ndarray | None = None,
        reward: float | None = None,
    ) -> None:
        env, scene = self.env, self.scene
        image = obs["image"]
        grip, goal = env.gripper_pos, env.goal
        semantic = self._latent(x)[: min(6, self.m)] if self.m >= 3 else None
        decoded = None
        if self.perception is not None and self.m:
            decoded = np.asarray(self.perception.decode(self._latent(x)[None]))[0]
        cam = [encode_png(v) for v in _views(image)]
        obs_png = encode_png(upscale(image))
        dec_png = None if decoded is None else encode_png(upscale(decoded))
        with self.atomic():
            scene.set_poses(env.data.xpos, env.data.xquat)
            scene.set_markers(grip, goal, semantic)
            if self._box_body is not None and scene.obstacle_body is not None:
                scene.bodies[scene.obstacle_body].position = env.model.body_pos[self._box_body]
            for handle, enc in zip(scene.cameras, cam, strict=True):
                show_frustum_image(handle, enc)
            show_gui_image(self.obs_image, obs_png)
            if dec_png is not None and self.decoded_image is not None:
                show_gui_image(self.decoded_image, dec_png)
            self.status.content = self._text(grip, goal, semantic, note, action, reward)
        self.flush()

    def _text(
        self,
        grip: np.ndarray,
        goal: np.ndarray,
        semantic: np.ndarray | None,
        note: str,
        action: np.ndarray | None,
        reward: float | None,
    ) -> str:
        dist = float(np.linalg.norm(grip - goal))
        lines = [f"live t = {self.t} / {self.cfg.env.max_steps} · distance to goal {cm(dist)}"]
        if action is not None and reward is not None:
            lines.append(
                f"action a_t = ({', '.join(signed(v, 2) for v in action)}) · reward r_t = {num(reward, 0)}"
            )
        if semantic is not None:
            lines.append(perceived_error_text(semantic, grip, goal))
        lo = self.env.initial_gripper_pos - TARGET_RANGE
        hi = self.env.initial_gripper_pos + TARGET_RANGE
        if np.any(goal < lo - 1e-9) or np.any(goal > hi + 1e-9):
            lines.append("_the goal is outside the box the run's goals were drawn from (± 15 cm)_")
        if note:
            lines.append(f"**{note}**")
        if self.step_ms:
            lines.append(f"step (encode → act → step + render → draw): {num(self.step_ms[-1], 1)} ms")
        return "  \n".join(lines)

    # --- recording ----------------------------------------------------------------------------
    def record(self, index: int) -> EpisodeRecord | None:
        """The live episode so far as an :class:`EpisodeRecord` (phase ``live``), None before a step."""
        with self._rec_lock:
            rec = {k: list(v) for k, v in self._rec.items()}
        if not rec or not rec["actions"]:
            return None
        box = rec["box"][0]
        obstacle = None
        if box is not None:
            obstacle = {"pos": box, "half_size": list(self.cfg.env.obstacle.half_size)}
        n = len(rec["actions"])
        return EpisodeRecord(
            phase=LIVE_PHASE,
            index=index,
            length=n,
            success=rec["success"][0],
            goal=rec["goal"][0],
            states=rec["states"],
            actions=rec["actions"],
            rewards=rec["rewards"],
            qpos=rec["qpos"],
            obstacle=obstacle,
            perceived=rec["perceived"] or None,
            frames=np.stack(rec["frames"]).astype(np.uint8),
        )

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        self._thread.join(timeout=5.0)


def _views(image: np.ndarray) -> list[np.ndarray]:
    return split_views(image)


class LivePanel:
    """The "Ask the policy a question" folder of one session: Start/Stop, Reset, Record, the two
    images and the gizmos on the goal (and box). The policy and env load on Start (module doc)."""

    def __init__(
        self,
        gui: viser.GuiApi,
        api: viser.SceneApi,
        scene: MujocoScene,
        cfg: RunConfig,
        *,
        blank: np.ndarray,
        load: Callable[[], tuple[Any, Any, str]],
        record: Callable[[EpisodeRecord], int],
        next_index: Callable[[], int],
        atomic: Callable[[], Any],
        flush: Callable[[], None],
        on_start: Callable[[], None] = lambda: None,
    ) -> None:
        self.gui, self.api, self.scene, self.cfg = gui, api, scene, cfg
        self._load, self._record, self._next_index = load, record, next_index
        self.atomic, self.flush, self.on_start = atomic, flush, on_start
        self.live: LivePolicy | None = None
        self.gizmos: list[Any] = []
        self.recorded: list[int] = []
        self._lock = threading.Lock()
        acts = (
            "The policy acts on the **ground-truth state s̄** (this run's input is `gt`), not on the "
            "image; the camera's image is shown, nothing is decoded."
            if cfg.input == RLInput.gt
            else "The policy acts on **φ_enc(o_t)** of the rendered image (render → encode → act), as in "
            "the run's test episodes."
        )
        what = "the goal sphere" + (" or the box" if cfg.env.name.value == "reach_obstacle" else "")
        self.intro = gui.add_markdown(
            f"Press **Start**, then drag {what} with its arrows: the run's trained policy steps the real "
            f"MuJoCo env towards it, live. {acts}"
        )
        self.start_button = gui.add_button("Start live policy")
        self.buttons = gui.add_button_group("live controls", ("Reset arm", "Record this episode", "Stop"))
        self.buttons.visible = False
        self.fps = gui.add_slider(
            "live steps/s", min=1, max=MAX_LIVE_FPS, step=1, initial_value=DEFAULT_LIVE_FPS
        )
        self.status = gui.add_markdown("")
        self.obs_image = gui.add_image(upscale(blank), label="live camera o_t", format="png")
        self.decoded_image = (
            None
            if cfg.input == RLInput.gt
            else gui.add_image(upscale(blank), label="live decoded φ_dec(φ_enc(o_t))", format="png")
        )
        self.start_button.on_click(lambda _: self.start())
        self.buttons.on_click(lambda _: self._on_button())

    @property
    def running(self) -> bool:
        return self.live is not None

    def start(self) -> LivePolicy | None:
        """Load the policy (and perception), start the live env and put the gizmos on goal and box."""
        with self._lock:
            if self.live is not None:
                return self.live
            agent, perception, why = self._load()
            if agent is None:
                self.status.content = f"**Cannot ask this run's policy:** {why}"
                return None
            self.on_start()
            self.status.content = "_starting the live env…_"
            live = LivePolicy(
                self.cfg,
                agent,
                perception,
                self.scene,
                obs_image=self.obs_image,
                decoded_image=self.decoded_image,
                status=self.status,
                atomic=self.atomic,
                flush=self.flush,
                fps=lambda: float(self.fps.value),
            )
            if not live.wait_ready(START_TIMEOUT_S):  # never go on without a goal to put a gizmo on
                live.error = f"the live env did not start in {START_TIMEOUT_S:.0f} s (the machine is busy)"
                self.status.content = f"**{live.error}**; press Start again"
            if live.error is not None:
                live.close()
                return None
            self.live = live
            goal = self.api.add_transform_controls(
                f"{ROOT}/live/goal_control",
                scale=GIZMO_SCALE,
                disable_rotations=True,
                position=tuple(float(v) for v in live.goal),
            )
            goal.on_update(lambda _e: live.move_goal(np.asarray(goal.position)))
            self.gizmos = [goal]
            if live.box is not None:
                box = self.api.add_transform_controls(
                    f"{ROOT}/live/box_control",
                    scale=GIZMO_SCALE * 0.8,
                    disable_rotations=True,
                    position=tuple(float(v) for v in live.box),
                )
                box.on_update(lambda _e: live.move_box(np.asarray(box.position)))
                self.gizmos.append(box)
            self.start_button.visible = False
            self.buttons.visible = True
            return live

    def _on_button(self) -> None:
        which = self.buttons.value
        if which == "Stop":
            self.stop()
        elif which == "Reset arm" and self.live is not None:
            self.live.reset_arm()
        elif which == "Record this episode":
            self.record()

    def record(self) -> int | None:
        """Store the live episode so far into the run's episodes; its id (None when nothing to store)."""
        live = self.live
        if live is None:
            return None
        rec = live.record(self._next_index())
        if rec is None:
            self.status.content = "_nothing to record yet: drag the goal first, so the policy takes a step_"
            return None
        ep_id = self._record(rec)
        self.recorded.append(ep_id)
        self.status.content = (
            f"**Recorded** live #{rec.index} ({rec.length} step{'' if rec.length == 1 else 's'}, "
            f"{'success' if rec.success else 'failure'}) as episode {ep_id}: it is in the run's episode list."
        )
        return ep_id

    def stop(self) -> None:
        with self._lock:
            if self.live is not None:
                self.live.close()
                self.live = None
            for g in self.gizmos:
                g.remove()
            self.gizmos = []
            self.start_button.visible = True
            self.buttons.visible = False

    def close(self) -> None:
        if self.live is not None:
            self.live.close()
            self.live = None
