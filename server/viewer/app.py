"""The 3-D viewer: a viser server in the dashboard process, with one independent session per client.

Each browser tab (a viser client) gets its own :class:`Session`: its own scene (``client.scene``),
panel (``client.gui``), selected run and episode, playback position and latent sliders, so two
people looking at different runs do not fight. Runs, episodes and artifacts are read through a
:class:`~server.viewer.source.ViewerSource` (the dashboard's SQLite database in production).

## Telling the viewer what to show (the web page's side)

Open (or embed in an iframe) ``<GET /api/viewer's url>/?run=<run id>&episode=<episode id>``, i.e.
``http://<dashboard>/viewer/?run=…`` through the dashboard's proxy (``server/viewer_proxy.py``), or
``http://127.0.0.1:<viewer port>/?run=…`` on the server's own machine:
``run`` is the run's id (``RunPublic.id``), ``episode`` optionally the episode's row id
(``EpisodePublic.id``). Without ``episode`` the run's first test episode with more than one step is
shown (:func:`~server.viewer.source.default_episode`); without ``run``, the newest run; a ``run`` that
does not exist shows none (a note says so), never another run in its place. The viewer
port is ``ViewerHandle.port`` (read back, since viser moves to the next port when its port is
taken). The panel's run and episode pickers change the selection afterwards, for that tab only.

## Switching episodes without reloading the tab

``tab`` (optional, 8-64 letters, digits, ``-`` or ``_``) names the tab: the page that embeds the
viewer makes one up and then asks ``POST /api/viewer/show {tab, run, episode}``
(``server/api/routes/viewer.py``), which calls :meth:`ViewerApp.show`: the open tab's session
switches to that episode in place (no reload: the scene, the decoder and the sliders stay). A
``show`` for a tab that has not connected yet is kept and applied when it does.

## viser's own port

viser has no authentication. The viewer binds loopback only, and its HTTP and websocket answer only
requests that carry the per-process secret header :data:`SECRET_HEADER` (403 otherwise), which the
dashboard's authenticated proxy (``server/viewer_proxy.py``) adds; so a browser, a local process or a
DNS-rebound page reaching the loopback port directly gets nothing (:func:`_guarded_viser`).

How the query string reaches the server: viser's page does not send its URL, so on connect the
server runs one line of JavaScript in the tab that copies ``location.search`` into the tab's
localStorage (viser's own namespace, a per-connection key) and reads it back with
``client.local_storage.get_item``. This uses viser's ``RunJavascriptMessage`` (the message
behind ``add_plotly``), which has no public wrapper in viser 1.1.1.
"""

from __future__ import annotations

import hmac
import http
import logging
import queue
import re
import secrets
import threading
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np
import viser
from viser import _messages as vm

from april.config import EnvConfig, RLInput
from april.envs import make
from server.viewer.frames import EpisodeRenderer
from server.viewer.live import LIVE_PHASE, POLICY_ARTIFACT, LivePanel
from server.viewer.playback import Playback, prepare_episode
from server.viewer.scene import MujocoScene, build_scene
from server.viewer.sliders import LatentSliders
from server.viewer.source import (
    GP_ARTIFACT,
    PERCEPTION_ARTIFACT,
    DatabaseSource,
    EpisodeInfo,
    RunInfo,
    ViewerSource,
    default_episode,
)

log = logging.getLogger(__name__)

QUERY_TIMEOUTS_S = (3.0, 6.0, 12.0)  # asking the tab for its URL: each wait longer than the last
FRAME_CACHE = 32  # re-rendered episodes kept (64² × 51 frames ≈ 0.6 MB each)
VIEW_CACHE = 16  # prepared episodes kept (frames, reconstructions, poses: ≈ 1.5 MB each)
PREFETCH = 6  # episodes after the shown one prepared in the background (fewer than VIEW_CACHE)
BLANK_GREY = 40
SECRET_HEADER = "X-April-Viewer-Secret"
TAB_RE = re.compile(r"^[A-Za-z0-9_-]{8,64}$")
PENDING_SHOWS = 256  # shows kept for tabs that have not connected yet (oldest dropped)


def parse_query(search: str | None) -> tuple[int | None, int | None]:
    """``?run=3&episode=17`` → (3, 17); missing or malformed values are None."""
    q = urllib.parse.parse_qs((search or "").lstrip("?"))

    def num(key: str) -> int | None:
        try:
            return int(q[key][0])
        except (KeyError, ValueError, IndexError):
            return None

    return num("run"), num("episode")


def parse_tab(search: str | None) -> str | None:
    """``?tab=…`` when it is a well-formed tab name (module doc), else None."""
    q = urllib.parse.parse_qs((search or "").lstrip("?"))
    tab = (q.get("tab") or [""])[0]
    return tab if TAB_RE.match(tab) else None


def unreadable(run_id: int, name: str, path: Path, error: BaseException, lacking: str) -> str:
    """What the viewer says when a run's network file cannot be loaded (truncated or corrupt on
    disk): which file, its size, why, and what to do; instead of a traceback in a callback."""
    size = path.stat().st_size if path.exists() else 0
    return (
        f"Run #{run_id}'s `{name}` ({size} bytes) cannot be read ({type(error).__name__}: "
        f"{str(error)[:200]}): it is truncated or corrupt, so there is no {lacking}. Restore the file "
        "from a copy, or retry the run to train it again."
    )


class _Models:
    """Per-process caches: one MuJoCo model per env config, decoders, GPs and renderers per run."""

    def __init__(self, source: ViewerSource) -> None:
        self.source = source
        self._lock = threading.Lock()
        self._envs: dict[str, tuple[mujoco.MjModel, np.ndarray]] = {}
        self._renderers: dict[str, EpisodeRenderer] = {}
        self._decoders: dict[int, tuple[Any, str]] = {}
        self._gps: dict[int, Any] = {}
        self._frames: dict[int, np.ndarray] = {}  # episode id → re-rendered frames (a few, newest kept)
        self._policies: dict[tuple[int, float], Any] = {}  # (run id, policy.pt mtime) → A2C
        self._views: dict[tuple[Any, ...], Any] = {}  # (episode, decoder, GP) → EpisodeView, newest kept
        self._queue: queue.Queue[tuple[tuple[Any, ...], Callable[[], Any]]] = queue.Queue()
        self._queued: set[tuple[Any, ...]] = set()
        self._worker: threading.Thread | None = None
        self._making: dict[tuple[Any, ...], threading.Event] = {}  # being prepared by the prefetcher

    def prefetch(self, key: tuple[Any, ...], make: Callable[[], Any]) -> None:
        """Prepare ``key`` on the background worker unless it is cached or queued already."""
        with self._lock:
            if key in self._views or key in self._queued:
                return
            self._queued.add(key)
            if self._worker is None or not self._worker.is_alive():
                self._worker = threading.Thread(target=self._prefetcher, name="viewer-prefetch", daemon=True)
                self._worker.start()
        self._queue.put((key, make))

    def _prefetcher(self) -> None:
        while True:
            key, make = self._queue.get()
            done = threading.Event()
            with self._lock:
                self._making[key] = done
            try:
                self.view(key, make)
            except Exception as e:  # shown when the episode is opened; nothing to do here
                log.info("viewer: prefetch of episode %s failed: %s", key[0], e)
            finally:
                with self._lock:
                    self._queued.discard(key)
                    self._making.pop(key, None)
                done.set()

    def view(self, key: tuple[Any, ...], make: Any) -> Any:
        """The prepared episode for ``key`` (made by ``make()`` once; a switch back is a lookup)."""
        with self._lock:
            being_made = self._making.get(key) if threading.current_thread() is not self._worker else None
        if being_made is not None:  # the prefetcher is at it: wait for it rather than do it twice
            being_made.wait(60)
        with self._lock:
            hit = self._views.pop(key, None)
            if hit is not None:
                self._views[key] = hit  # most recent last
                return hit
        view = make()
        with self._lock:
            self._views[key] = view
            while len(self._views) > VIEW_CACHE:
                self._views.pop(next(iter(self._views)))
        return view

    def env(self, cfg: EnvConfig) -> tuple[mujoco.MjModel, np.ndarray]:
        """The compiled model of this env and its reset qpos."""
        key = cfg.model_dump_json()
        with self._lock:
            if key not in self._envs:
                env = make(cfg, render=False)
                env.reset(seed=0)
                self._envs[key] = (env.model, env.qpos())
            return self._envs[key]

    def renderer(self, cfg: EnvConfig) -> EpisodeRenderer:
        key = cfg.model_dump_json()
        with self._lock:
            if key not in self._renderers:
                self._renderers[key] = EpisodeRenderer(cfg)
            return self._renderers[key]

    def frames(self, cfg: EnvConfig, episode_id: int, record: Any) -> np.ndarray:
        """The frames of an episode stored without them, rendered once and kept for the next viewer."""
        with self._lock:
            hit = self._frames.get(episode_id)
        if hit is not None:
            return hit
        frames = self.renderer(cfg).render(record)
        with self._lock:
            self._frames[episode_id] = frames
            while len(self._frames) > FRAME_CACHE:
                self._frames.pop(next(iter(self._frames)))
        return frames

    def decoder(self, run: RunInfo) -> tuple[Any, str]:
        """(PerceptionModel or None, why there is none)."""
        with self._lock:
            if run.id in self._decoders and self._decoders[run.id][0] is not None:
                return self._decoders[run.id]
        path = self.source.artifact(run.id, PERCEPTION_ARTIFACT)
        if path is None:
            if run.config.input == RLInput.gt:
                why = (
                    "This run's policy reads the ground-truth state s̄ (input `gt`): no perception "
                    "network was trained, so there is no decoder to drive."
                )
            else:
                why = (
                    f"No `{PERCEPTION_ARTIFACT}` artifact for run #{run.id} yet (status "
                    f"`{run.status}`): the sliders appear once its decoder is trained (press **Refresh lists** then)."
                )
            return None, why
        # Lazy on purpose (and in gp(), policy()): torch and gpytorch load when a run's network is
        # first needed, not when the dashboard starts its viewer.
        import torch

        from april.perception import PerceptionModel

        # One intra-op thread: a 64² decode takes ~2 ms on one core, while torch's default pool
        # (one thread per core) spins against everything else on a busy machine (×50 slower here).
        # Runs train in their own worker processes, so this process's setting is the viewer's.
        torch.set_num_threads(1)
        try:
            model = PerceptionModel.load(path)
        except Exception as e:  # truncated or corrupt on disk: say so; not cached (it may be restored)
            return None, unreadable(run.id, PERCEPTION_ARTIFACT, path, e, "decoder to drive")
        with self._lock:
            self._decoders[run.id] = (model, "")
        return model, ""

    def probe_labels(self, run: RunInfo) -> dict[int, str]:
        """The free dims' slider labels from the run's probes ({dim: label}; {} without a probes file)."""
        from april.probes import ARTIFACT_PROBES, read_probes

        return read_probes(self.source.artifact(run.id, ARTIFACT_PROBES))

    def gp(self, run: RunInfo) -> Any:
        with self._lock:
            if run.id in self._gps:
                return self._gps[run.id]
        path = self.source.artifact(run.id, GP_ARTIFACT)
        if path is None:
            return None
        from april.gp import GPDynamics

        try:
            gp = GPDynamics.load(path)
        except Exception as e:  # the episode plays without the imagined rollout
            log.warning("viewer: %s", unreadable(run.id, GP_ARTIFACT, path, e, "imagined rollout"))
            return None
        with self._lock:
            self._gps[run.id] = gp
        return gp

    def policy(self, run: RunInfo) -> tuple[Any, str]:
        """(the run's trained A2C learner from ``policy.pt``, or None, why there is none)."""
        path = self.source.artifact(run.id, POLICY_ARTIFACT)
        if path is None:
            return None, (
                f"run #{run.id} has no `{POLICY_ARTIFACT}` yet (status `{run.status}`): its policy is "
                "checkpointed as it trains and at its end; try again then."
            )
        key = (run.id, path.stat().st_mtime)
        with self._lock:
            if key in self._policies:
                return self._policies[key], ""
        import torch

        from april.checkpoint import load_policy

        torch.set_num_threads(1)  # as for the decoder: a 6-d MLP, one thread beside the runs
        try:
            agent = load_policy(path)
        except Exception as e:
            return None, unreadable(run.id, POLICY_ARTIFACT, path, e, "policy to ask")
        with self._lock:
            self._policies[key] = agent
        return agent, ""

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()


class Session:
    """One client's viewer: run/episode pickers, scene, playback and sliders (module doc)."""

    def __init__(self, app: ViewerApp, client: viser.ClientHandle) -> None:
        self.app, self.client = app, client
        self.gui, self.api = client.gui, client.scene
        self.run: RunInfo | None = None
        self.episodes: list[EpisodeInfo] = []
        self.scene: MujocoScene | None = None
        self.decoder: Any = None
        self.gp: Any = None
        self.playback: Playback | None = None
        self.sliders: LatentSliders | None = None
        self.url_note: Any = None  # shown only when the tab never reported its URL
        self.tab: str | None = None  # the tab's name (``?tab=``), for ViewerApp.show
        self.live: LivePanel | None = None
        self.switch_ms: list[float] = []  # show(): request → the new episode's first frame queued
        self._folders: list[Any] = []
        self._lock = threading.RLock()
        self._runs: dict[str, int] = {}
        self._eps: dict[str, int] = {}
        with self.gui.add_folder("Run"):
            self.empty_note = self.gui.add_markdown(
                "No runs yet: launch one from the dashboard, then press **Refresh lists**.", visible=False
            )
            self.missing_note = self.gui.add_markdown("", visible=False)  # the asked-for run does not exist
            self.run_pick = self.gui.add_dropdown("run", ["(no runs yet)"])
            self.episode_pick = self.gui.add_dropdown("episode", ["(no episodes)"])
            self.refresh_button = self.gui.add_button("Refresh lists")
        # only a pick in the page selects; our own assignments (event.client None) must not recurse
        self.run_pick.on_update(lambda e: e.client is not None and self._picked_run())
        self.episode_pick.on_update(lambda e: e.client is not None and self._picked_episode())
        self.refresh_button.on_click(lambda _: self._refresh_clicked())

    # --- selection ----------------------------------------------------------------------------
    def refresh_runs(self) -> list[RunInfo]:
        runs = self.app.source.runs()
        self._runs = {r.label: r.id for r in runs}
        if runs:
            current = (
                self.run.label if self.run is not None and self.run.label in self._runs else runs[0].label
            )
            self.run_pick.options = list(self._runs)
            self.run_pick.value = current
        return runs

    def _refresh_clicked(self) -> None:
        if self.run is None:
            self.select(None)
        else:
            self.select(self.run.id, self._eps.get(str(self.episode_pick.value)))

    def _picked_run(self) -> None:
        run_id = self._runs.get(str(self.run_pick.value))
        if run_id is not None and (self.run is None or self.run.id != run_id):
            self.select(run_id)

    def _picked_episode(self) -> None:
        ep = self._eps.get(str(self.episode_pick.value))
        if ep is not None and self.playback is not None:
            self.select_episode(ep)

    def select(self, run_id: int | None, episode_id: int | None = None) -> None:
        """Show run ``run_id`` (newest when None) at episode ``episode_id`` (its first when None)."""
        with self._lock:
            runs = self.refresh_runs()
            self.empty_note.visible = not runs
            if not runs:
                return
            run = self.app.source.run(run_id) if run_id is not None else runs[0]
            self.missing_note.visible = run is None
            if run is None:  # never another run in its place: the page asked for this one
                log.info("viewer: no run %s; showing none", run_id)
                self._teardown()
                self.run = None
                self.missing_note.content = (
                    f"**Run {run_id} not found** (deleted, or never made): nothing is shown. "
                    "Pick a run above to see it."
                )
                self.run_pick.options = ["(pick a run)", *self._runs]
                self.run_pick.value = "(pick a run)"
                self.episode_pick.options = ["(no episodes)"]
                return
            stale = self.run is None or self.run.id != run.id or self.scene is None
            if not stale and self.decoder is None:  # a decoder (or GP) may have been trained since
                stale = self.app.models.decoder(run)[0] is not None
            if stale:
                self._build(run)
            self.run_pick.value = run.label
            self.episodes = self.app.source.episodes(run.id)
            self._eps = {f"{e.label} (id {e.id})": e.id for e in self.episodes}
            if self.episodes:
                self.episode_pick.options = list(self._eps)
            else:
                self.episode_pick.options = ["(no episodes)"]
            ids = [e.id for e in self.episodes]
            first = default_episode(self.episodes)
            target = episode_id if episode_id in ids else (first.id if first is not None else None)
            if target is not None:
                self.select_episode(target)

    def refresh_episodes(self) -> None:
        """Re-read the run's episode list into the picker (a new one recorded or reported)."""
        if self.run is None:
            return
        self.episodes = self.app.source.episodes(self.run.id)
        self._eps = {f"{e.label} (id {e.id})": e.id for e in self.episodes}
        if self.episodes:
            self.episode_pick.options = list(self._eps)

    def show(self, run_id: int, episode_id: int | None) -> None:
        """Switch this open tab to ``run_id`` / ``episode_id`` in place (module doc): the scene,
        decoder and sliders are kept when the run is the one shown."""
        t0 = time.perf_counter()
        with self._lock:
            if self.run is not None and self.run.id == run_id and self.scene is not None:
                if episode_id is None:
                    first = default_episode(self.episodes)
                    episode_id = None if first is None else first.id
                if episode_id is not None and episode_id not in self._eps.values():
                    self.refresh_episodes()  # reported since the list was read
                if episode_id is not None:
                    self.select_episode(episode_id)
            else:
                self.select(run_id, episode_id)
        self.client.flush()
        self.switch_ms.append((time.perf_counter() - t0) * 1000.0)

    def _build(self, run: RunInfo) -> None:
        """(Re)build scene, playback and sliders for ``run`` (only when the run changes)."""
        self._teardown()
        self.run = run
        model, qpos0 = self.app.models.env(run.config.env)
        self.data = mujoco.MjData(model)
        self.data.qpos[:] = qpos0
        mujoco.mj_kinematics(model, self.data)
        size = run.config.env.image_size
        blank = np.full((size, size, 3), BLANK_GREY, np.uint8)
        cam = run.config.env.camera
        self.scene = build_scene(  # every view's frustum starts grey
            self.api, model, self.data, cam, image=np.full((size, size, cam.channels), BLANK_GREY, np.uint8)
        )
        decoder, why = self.app.models.decoder(run)
        self.decoder = decoder
        self.gp = self.app.models.gp(run)
        folder = self.gui.add_folder("Playback")
        self._folders.append(folder)
        with folder:
            self.playback = Playback(self.scene, self.gui, self.client.atomic, blank)
        folder = self.gui.add_folder("Latent sliders")
        self._folders.append(folder)
        with folder:
            self.sliders = LatentSliders(
                self.gui,
                self.scene,
                decoder,
                blank=blank,
                current_frame=self._current_frame,
                reason=why,
                flush=self.client.flush,
                labels=self.app.models.probe_labels(run) if decoder is not None else None,
            )
        folder = self.gui.add_folder("Ask the policy a question")
        self._folders.append(folder)
        with folder:
            self.live = LivePanel(
                self.gui,
                self.api,
                self.scene,
                run.config,
                blank=blank,
                load=lambda: self._live_models(run),
                record=lambda rec: self._record_live(run, rec),
                next_index=lambda: self._next_live_index(run),
                atomic=self.client.atomic,
                flush=self.client.flush,
                on_start=lambda: self.playback.pause() if self.playback is not None else None,
            )

    def _live_models(self, run: RunInfo) -> tuple[Any, Any, str]:
        """(policy, perception network or None, why not) for the live panel."""
        agent, why = self.app.models.policy(run)
        if agent is None:
            return None, None, why
        if run.config.input == RLInput.gt:
            return agent, None, ""
        decoder, why = self.app.models.decoder(run)
        if decoder is None:
            return None, None, why
        return agent, decoder, ""

    def _next_live_index(self, run: RunInfo) -> int:
        live = [e.index for e in self.app.source.episodes(run.id) if e.phase == LIVE_PHASE]
        return max(live, default=-1) + 1

    def _record_live(self, run: RunInfo, record: Any) -> int:
        ep_id = self.app.source.record_episode(run.id, record)
        self.refresh_episodes()
        return ep_id

    def _current_frame(self) -> np.ndarray | None:
        pb = self.playback
        if pb is None or pb.view is None or pb.view.frames is None:
            return None
        return pb.view.frames[pb.t]

    def select_episode(self, episode_id: int) -> None:
        with self._lock:
            if self.run is None or self.scene is None or self.playback is None:
                return
            if self.live is not None and self.live.running:
                self.live.stop()  # playback and the live policy drive the same scene
            key, make = self._preparer(episode_id)
            try:  # a stored episode does not change: prepared once per (decoder, GP)
                view = self.app.models.view(key, make)
            except ValueError as e:  # e.g. a GP-imagined episode: no joint positions to pose the arm
                log.info("viewer: episode %d cannot be played: %s", episode_id, e)
                self.playback.info.content = f"**This episode cannot be played:** {e}"
                return
            self.playback.load(view)
            if self.sliders is not None and self.sliders.decoder is not None and view.frames is not None:
                self.sliders.encode_current()  # the sliders start at φ_enc of the episode's first frame
            label = next((k for k, v in self._eps.items() if v == episode_id), None)
            if label is not None and self.episode_pick.value != label:
                self.episode_pick.value = label
            self._prefetch_after(episode_id)

    def _preparer(self, episode_id: int) -> tuple[tuple[Any, ...], Callable[[], Any]]:
        """(cache key, maker) of the prepared episode ``episode_id`` of this session's run."""
        assert self.run is not None and self.scene is not None
        cfg, scene, decoder, gp, data = self.run.config, self.scene, self.decoder, self.gp, self.data
        m = cfg.perception.m if cfg.input != RLInput.gt else 0
        models, source = self.app.models, self.app.source

        def make() -> Any:
            record = source.episode(episode_id)
            render = None
            if record.frames is None:
                render = lambda rec: models.frames(cfg.env, episode_id, rec)  # noqa: E731
            return prepare_episode(record, scene.model, data, perception=decoder, gp=gp, render=render, m=m)

        return (episode_id, id(decoder), id(gp), m), make

    def _prefetch_after(self, episode_id: int) -> None:
        """Prepare the next few episodes of the list in the background, so that a "view" of one of
        them is a cache lookup (a first preparation re-renders frames: 0.4-3 s on a busy machine)."""
        ids = [e.id for e in self.episodes]
        if episode_id not in ids:
            return
        i = ids.index(episode_id)
        for ep in (ids[i + 1 :] + ids[:i])[:PREFETCH]:
            self.app.models.prefetch(*self._preparer(ep))

    def _teardown(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
        if self.playback is not None:
            self.playback.close()
        for f in self._folders:
            f.remove()
        self._folders = []
        if self.scene is not None:
            self.scene.root.remove()
        self.scene = self.playback = self.sliders = None

    def close(self) -> None:
        if self.live is not None:
            self.live.close()
        if self.playback is not None:
            self.playback.close()


class ViewerApp:
    """The viser server and its sessions (module doc)."""

    def __init__(
        self, source: ViewerSource, *, host: str = "127.0.0.1", port: int = 8080, protect: bool = True
    ) -> None:
        """``protect``: viser's port answers only requests with the secret header (module doc); off
        only for a viewer opened directly in a browser from a script on one's own machine."""
        self.source = source
        self.models = _Models(source)
        self.secret = secrets.token_urlsafe(32) if protect else None
        self.server = _guarded_viser(self.secret, host=host, port=port, label="APRiL viewer", verbose=False)
        self.host = host
        self._tabs: dict[str, Session] = {}
        self._pending: dict[str, tuple[int, int | None]] = {}
        self._tabs_lock = threading.Lock()
        self.server.scene.set_up_direction("+z")
        # front-left of the table, above it: arm, goal, obstacle and the camera frustum all in view
        self.server.initial_camera.position = (2.35, 1.75, 1.35)
        self.server.initial_camera.look_at = (1.2, 0.75, 0.5)
        self.sessions: dict[int, Session] = {}
        self._ready = threading.Condition()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def headers(self) -> dict[str, str]:
        """What a client must send to reach viser's own port (the proxy, the benchmark's client)."""
        return {} if self.secret is None else {SECRET_HEADER: self.secret}

    def show(self, tab: str, run_id: int, episode_id: int | None) -> bool:
        """Switch the open tab ``tab`` to the run's episode in place; True when shown now, False
        when the tab has not connected yet (kept: it opens there when it does)."""
        with self._tabs_lock:
            session = self._tabs.get(tab)
            if session is None or session.client.client_id not in self.sessions:
                self._pending[tab] = (run_id, episode_id)
                while len(self._pending) > PENDING_SHOWS:
                    self._pending.pop(next(iter(self._pending)))
                return False
        session.show(run_id, episode_id)
        return True

    def _connect(self, client: viser.ClientHandle) -> None:
        session = Session(self, client)
        self.sessions[client.client_id] = session
        search = read_search(client)
        if search is None:  # say so on screen: what is shown is not necessarily the page's run
            session.url_note = session.gui.add_markdown(
                "**This tab's address did not reach the viewer** (the machine is busy): showing the newest "
                "run, which may not be the page's. Pick the run in the Run panel, or reload the tab."
            )
        run_id, episode_id = parse_query(search or "")
        tab = parse_tab(search)
        if tab is not None:
            with self._tabs_lock:
                session.tab = tab
                self._tabs[tab] = session
                pending = self._pending.pop(tab, None)
            if pending is not None:  # the page asked for an episode before the tab connected
                run_id, episode_id = pending
        try:
            session.select(run_id, episode_id)
        except Exception:
            log.exception(
                "viewer: could not show run %s episode %s to client %d", run_id, episode_id, client.client_id
            )
        with self._ready:
            session.ready = True  # type: ignore[attr-defined]  # the flag benchmarks.viewer_demo.wait_ready reads
            self._ready.notify_all()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        session = self.sessions.pop(client.client_id, None)
        if session is not None:
            with self._tabs_lock:
                if session.tab is not None and self._tabs.get(session.tab) is session:
                    del self._tabs[session.tab]
            session.close()

    def stop(self) -> None:
        for s in list(self.sessions.values()):
            s.close()
        self.sessions.clear()
        self.server.stop()
        self.models.close()


def read_search(client: viser.ClientHandle, timeouts: tuple[float, ...] = QUERY_TIMEOUTS_S) -> str | None:
    """The tab's ``location.search`` (module doc), asked again with a longer wait each time the tab
    does not answer (a busy machine: the first try timed out at 3 s); None when it never does."""
    for attempt, timeout in enumerate(timeouts, 1):
        key = f"april.search.{secrets.token_hex(6)}"
        js = f"try{{localStorage.setItem({('viser-user:' + key)!r}, window.location.search)}}catch(e){{}}"
        client._websock_connection.queue_message(vm.RunJavascriptMessage(source=js))
        try:
            value = client.local_storage.get_item(key, timeout=timeout)
        except (TimeoutError, RuntimeError) as e:
            log.info("viewer: client %d did not report its URL (try %d, %s)", client.client_id, attempt, e)
            continue
        client.local_storage.remove_item(key)
        return value or ""
    return None


_guard_lock = threading.Lock()


class _Forward:
    """A stand-in for a module: ``overrides`` first, every other attribute from ``target``."""

    def __init__(self, target: Any, **overrides: Any) -> None:
        self._target, self._overrides = target, overrides

    def __getattr__(self, name: str) -> Any:
        if name in self._overrides:
            return self._overrides[name]
        return getattr(self._target, name)


def _guarded_viser(secret: str | None, **kwargs: Any) -> viser.ViserServer:
    """A :class:`viser.ViserServer` whose HTTP and websocket refuse (403) every request without
    ``SECRET_HEADER: secret`` (module doc).

    viser 1.1.1 has no hook for this: its server thread calls ``websockets.asyncio.server.serve`` with
    its own ``process_request`` while the constructor waits for the port to be bound. For that
    window (under a lock) the ``websockets`` name of viser's infra module points to a stand-in whose
    ``serve`` wraps that ``process_request`` in the check; the real module is put back before the
    constructor returns, and nothing else in the process sees the stand-in.
    """
    if secret is None:
        return viser.ViserServer(**kwargs)
    import websockets as ws_module
    import websockets.asyncio.server as ws_server
    from viser.infra import _infra

    want = secret.encode()

    def serve(handler: Any, host: Any, port: Any, *, process_request: Any = None, **kw: Any) -> Any:
        def check(connection: Any, request: Any) -> Any:
            got = (request.headers.get(SECRET_HEADER) or "").encode()
            if not hmac.compare_digest(got, want):
                return connection.respond(
                    http.HTTPStatus.FORBIDDEN,
                    "The APRiL viewer is reached through the dashboard: open /viewer/ on its port.\n",
                )
            return None if process_request is None else process_request(connection, request)

        return ws_server.serve(handler, host, port, process_request=check, **kw)

    stand_in = _Forward(
        ws_module, asyncio=_Forward(ws_module.asyncio, server=_Forward(ws_server, serve=serve))
    )
    with _guard_lock:
        _infra.websockets = stand_in  # type: ignore[attr-defined]  # patching viser's module attribute
        try:
            return viser.ViserServer(**kwargs)
        finally:
            _infra.websockets = ws_module  # type: ignore[attr-defined]  # putting viser's module attribute back


class _Settings(Protocol):
    viser_port: int
    database_url: str
    artifacts_dir: Path


@dataclass
class ViewerHandle:
    """What the dashboard keeps of the running viewer: its real port and URL, and how to stop it."""

    app: ViewerApp

    @property
    def port(self) -> int:
        return self.app.port

    @property
    def url(self) -> str:
        return self.app.url

    @property
    def headers(self) -> dict[str, str]:
        """The secret header viser's port asks for (``ViewerApp.headers``)."""
        return self.app.headers

    def stop(self) -> None:
        self.app.stop()


def start_viewer(settings: _Settings, source: ViewerSource | None = None) -> ViewerHandle:
    """Start the viewer on ``settings.viser_port`` (or the next free one) reading the dashboard's
    database. viser has no token check, so it binds loopback whatever ``settings.host`` is and answers
    only the dashboard's proxy (the secret header, module doc)."""
    host = getattr(settings, "host", "127.0.0.1")
    if host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("viewer: binding 127.0.0.1, not %s: viser has no token check", host)
        host = "127.0.0.1"
    src = source or DatabaseSource(settings.database_url, settings.artifacts_dir)
    app = ViewerApp(src, host=host, port=int(settings.viser_port))
    log.info("viewer: %s", app.url)
    return ViewerHandle(app)
