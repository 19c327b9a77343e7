"""The MuJoCo model as a viser scene: one frame per body, one node per visual geom, plus markers.

:func:`build_scene` walks the compiled ``MjModel`` of the env (``april.envs.make(name).model``):
every *visual* geom (alpha > 0, in a geom group MuJoCo draws by default: 0-2) becomes a viser
node with the colour MuJoCo draws it in (the material's colour where the geom keeps the default
grey), under a frame ``/world/bodies/<body>`` whose pose is the body's world pose. Meshes come from
the model's own mesh data (``mesh_vert``/``mesh_face``); boxes, spheres, cylinders and ellipsoids
are viser primitives, capsules a trimesh capsule, planes a 2 mm thick box. Updating the arm is an
assignment to the body frames (:meth:`MujocoScene.set_poses`), never a rebuild.

Markers beside the robot: the true goal (red sphere, the env's ``target0`` site), the gripper
(``robot0:grip``), the obstacle (its own geom, moved with its body), and where the perception
network believes gripper and goal are (translucent spheres at the perceived semantic dims).

The observing camera is a frustum at the pose MuJoCo's free camera has (:func:`camera_pose`,
checked against ``mjv_updateScene`` in the tests), with vertical fov ``model.vis.global_.fovy``,
showing the current observation image.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from april.config import CameraConfig
from april.envs.render import split_views

log = logging.getLogger(__name__)

VISIBLE_GROUPS = (0, 1, 2)  # mjvOption.geomgroup's defaults: groups 0-2 are drawn
DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)  # MuJoCo's default geom rgba
PLANE_THICKNESS = 0.002
# The legend (LEGEND) draws each marker's colour as an inline SVG swatch from these very values (emoji
# drew as empty boxes in Debian's Chromium, which has no colour-emoji font) and names it in words.
GOAL_RGB = (230, 30, 30)  # red
GRIPPER_RGB = (250, 200, 40)  # yellow
PERCEIVED_GRIPPER_RGB = (255, 130, 0)  # orange
PERCEIVED_GOAL_RGB = (40, 110, 255)  # blue
MARKER_RADIUS = 0.02  # the env's goal site radius: the true goal as the camera sees it
GRIPPER_RADIUS = 0.016
PERCEIVED_RADIUS = 0.026  # drawn larger and translucent, so the true marker shows inside it
PERCEIVED_OPACITY = 0.5
ERROR_LINE_RGB = (90, 90, 90)


def swatch(rgb: tuple[int, int, int], name: str) -> str:
    """A legend entry's colour: a filled circle as inline SVG (viser's markdown passes HTML through)
    and the colour's name, so it reads without the picture too."""
    hexa = "#{:02x}{:02x}{:02x}".format(*rgb)
    return (
        f'<svg class="legend-swatch" width="11" height="11" viewBox="0 0 10 10" aria-hidden="true">'
        f'<circle cx="5" cy="5" r="4.5" fill="{hexa}"/></svg> ({name})'
    )


LEGEND = (
    f"true goal {swatch(GOAL_RGB, 'red')} · true gripper {swatch(GRIPPER_RGB, 'yellow')} · perceived gripper "
    f"{swatch(PERCEIVED_GRIPPER_RGB, 'orange')} · perceived goal {swatch(PERCEIVED_GOAL_RGB, 'blue')} (translucent, "
    "where φ_enc(o_t) puts them; a grey line joins each to its true one)"
)
ROOT = "/world"


@dataclass(frozen=True)
class GeomSpec:
    """One visual geom: its body, type, size, pose in the body frame and colour."""

    geom_id: int
    body: str
    name: str
    type: int  # mujoco.mjtGeom
    size: np.ndarray
    pos: np.ndarray  # in the body frame
    quat: np.ndarray  # wxyz, in the body frame
    rgba: np.ndarray


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, fallback: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or fallback


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """The colour MuJoCo draws geom ``g`` in: its material's where the geom keeps the default."""
    rgba = np.asarray(model.geom_rgba[g], dtype=np.float32)
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, DEFAULT_RGBA):
        return np.asarray(model.mat_rgba[mat], dtype=np.float32)
    return rgba


def visual_geoms(model: mujoco.MjModel) -> list[GeomSpec]:
    """Every geom MuJoCo draws with the default options (alpha > 0, group 0-2)."""
    out = []
    for g in range(model.ngeom):
        rgba = geom_rgba(model, g)
        if rgba[3] <= 0.0 or int(model.geom_group[g]) not in VISIBLE_GROUPS:
            continue
        b = int(model.geom_bodyid[g])
        out.append(
            GeomSpec(
                geom_id=g,
                body=_name(model, mujoco.mjtObj.mjOBJ_BODY, b, f"body{b}"),
                name=_name(model, mujoco.mjtObj.mjOBJ_GEOM, g, f"geom{g}"),
                type=int(model.geom_type[g]),
                size=np.array(model.geom_size[g]),
                pos=np.array(model.geom_pos[g]),
                quat=np.array(model.geom_quat[g]),
                rgba=rgba,
            )
        )
    return out


def mesh_arrays(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 and faces (F, 3) uint32 of one of the model's meshes."""
    v0, nv = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
    f0, nf = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
    verts = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
    faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.uint32)
    return verts, faces


def camera_pose(cfg: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """World pose (wxyz, position) of MuJoCo's free camera, in viser's OpenCV camera convention.

    MuJoCo puts a free camera at ``lookat - distance * forward`` with
    ``forward = (cos el cos az, cos el sin az, sin el)`` and ``up = (-sin el cos az,
    -sin el sin az, cos el)``; viser's frustum looks down +z with +y pointing down the image.
    """
    az, el = np.radians(cfg.azimuth), np.radians(cfg.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.array([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
    right = np.cross(forward, up)
    rot = np.stack([right, -up, forward], axis=1)  # columns: camera x, y, z in world
    position = np.asarray(cfg.lookat, dtype=np.float64) - cfg.distance * forward
    return vtf.SO3.from_matrix(rot).wxyz, position


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (np.clip(rgba[:3], 0.0, 1.0) * 255).round().astype(int).tolist()
    return int(r), int(g), int(b)


def _opacity(rgba: np.ndarray) -> float | None:
    return None if rgba[3] >= 1.0 else float(rgba[3])


def add_geom(api: viser.SceneApi, model: mujoco.MjModel, spec: GeomSpec, name: str) -> Any:
    """Add one geom as a viser node at its pose in its body's frame; return the handle."""
    t, s = spec.type, spec.size
    common: dict[str, Any] = {
        "wxyz": spec.quat,
        "position": spec.pos,
        "opacity": _opacity(spec.rgba),
    }
    color = _rgb(spec.rgba)
    G = mujoco.mjtGeom
    if t == G.mjGEOM_BOX:
        return api.add_box(name, color=color, dimensions=2 * s, **common)
    if t == G.mjGEOM_SPHERE:
        return api.add_icosphere(name, radius=float(s[0]), color=color, **common)
    if t == G.mjGEOM_ELLIPSOID:
        return api.add_icosphere(name, radius=1.0, color=color, scale=tuple(s.tolist()), **common)
    if t == G.mjGEOM_CYLINDER:
        return api.add_cylinder(name, radius=float(s[0]), height=2 * float(s[1]), color=color, **common)
    if t == G.mjGEOM_PLANE:
        # A plane is infinite where its half-size is 0; draw it as a 10 m square then.
        sx, sy = (float(v) if v > 0 else 5.0 for v in s[:2])
        shifted = spec.pos + vtf.SO3(spec.quat).apply(np.array([0.0, 0.0, -PLANE_THICKNESS / 2]))
        return api.add_box(
            name,
            color=color,
            dimensions=(2 * sx, 2 * sy, PLANE_THICKNESS),
            wxyz=spec.quat,
            position=shifted,
            opacity=_opacity(spec.rgba),
        )
    if t == G.mjGEOM_CAPSULE:
        cap = trimesh.creation.capsule(height=2 * float(s[1]), radius=float(s[0]), count=[16, 16])
        return api.add_mesh_simple(
            name,
            np.asarray(cap.vertices, np.float32),
            np.asarray(cap.faces, np.uint32),
            color=color,
            **common,
        )
    if t == G.mjGEOM_MESH:
        verts, faces = mesh_arrays(model, int(model.geom_dataid[spec.geom_id]))
        return api.add_mesh_simple(name, verts, faces, color=color, **common)
    raise ValueError(
        f"scene: geom {spec.name!r} has type {t}, which the viewer cannot draw; "
        "use a box, sphere, ellipsoid, cylinder, capsule, plane or mesh"
    )


@dataclass
class MujocoScene:
    """The viser handles of one built scene. Poses change by assignment, never by rebuilding."""

    api: viser.SceneApi
    model: mujoco.MjModel
    bodies: dict[str, Any] = field(default_factory=dict)  # body name → FrameHandle
    body_ids: dict[str, int] = field(default_factory=dict)
    geoms: dict[int, Any] = field(default_factory=dict)  # geom id → node handle
    goal: Any = None
    gripper: Any = None
    perceived_gripper: Any = None
    perceived_goal: Any = None
    cameras: list[Any] = field(default_factory=list)  # one frustum per view (CameraConfig.views)
    root: Any = None  # the "/world" frame: removing it removes the whole scene
    obstacle_body: str | None = None
    error_lines: Any = None  # grey segments true → perceived (gripper, goal)

    def set_poses(self, xpos: np.ndarray, xquat: np.ndarray, only: set[str] | None = None) -> None:
        """Assign every body frame (or those named in ``only``) its world pose (``data.xpos``/``data.xquat``
        rows)."""
        for name, handle in self.bodies.items():
            if only is not None and name not in only:
                continue
            b = self.body_ids[name]
            handle.position = xpos[b]
            handle.wxyz = xquat[b]

    def set_markers(
        self,
        gripper: np.ndarray,
        goal: np.ndarray,
        perceived: np.ndarray | None = None,
    ) -> None:
        """Place the gripper and goal markers; the perceived ones where ``perceived`` (≥ 3 or 6
        semantic values in metres) says, hidden where it has none."""
        self.gripper.position = np.asarray(gripper, dtype=np.float64)
        self.goal.position = np.asarray(goal, dtype=np.float64)
        self.set_perceived(perceived)

    def set_perceived(self, semantic: np.ndarray | None) -> None:
        """Move the translucent "perceived" markers to the first m (≤ 6) latent dims, in metres, and
        join each to its true marker with a grey line."""
        m = 0 if semantic is None else len(semantic)
        self.perceived_gripper.visible = m >= 3
        self.perceived_goal.visible = m >= 6
        if m >= 3:
            self.perceived_gripper.position = np.asarray(semantic[:3], dtype=np.float64)
        if m >= 6:
            self.perceived_goal.position = np.asarray(semantic[3:6], dtype=np.float64)
        if self.error_lines is not None:
            pairs = []
            if m >= 3:
                pairs.append([self.gripper.position, semantic[:3]])
            if m >= 6:
                pairs.append([self.goal.position, semantic[3:6]])
            self.error_lines.visible = bool(pairs)
            if pairs:
                self.error_lines.points = np.asarray(pairs, dtype=np.float32)

    @property
    def camera(self) -> Any:
        """View 0's frustum (the env's own camera)."""
        return self.cameras[0]

    def set_camera_image(self, image: np.ndarray) -> None:
        """An observation (H × W × 3·views) onto the frustums, view ``i`` from channels 3i to 3i + 3."""
        for handle, view in zip(self.cameras, split_views(image), strict=True):
            handle.image = view


def build_scene(
    api: viser.SceneApi,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    camera: CameraConfig,
    *,
    image: np.ndarray | None = None,
    frustum_scale: float = 0.12,
) -> MujocoScene:
    """Add every visual geom of ``model`` under per-body frames posed from ``data``; see module doc."""
    scene = MujocoScene(api=api, model=model)
    scene.root = api.add_frame(ROOT, show_axes=False)
    specs = visual_geoms(model)
    for spec in specs:
        if spec.body not in scene.bodies:
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.body)
            scene.body_ids[spec.body] = b
            scene.bodies[spec.body] = api.add_frame(
                f"{ROOT}/bodies/{spec.body}",
                show_axes=False,
                position=data.xpos[b],
                wxyz=data.xquat[b],
            )
        node = f"{ROOT}/bodies/{spec.body}/{spec.name}"
        scene.geoms[spec.geom_id] = add_geom(api, model, spec, node)
    if "obstacle0" in scene.bodies:
        scene.obstacle_body = "obstacle0"
    scene.goal = api.add_icosphere(f"{ROOT}/markers/goal", radius=MARKER_RADIUS, color=GOAL_RGB)
    scene.gripper = api.add_icosphere(f"{ROOT}/markers/gripper", radius=GRIPPER_RADIUS, color=GRIPPER_RGB)
    scene.perceived_gripper = api.add_icosphere(
        f"{ROOT}/markers/perceived_gripper",
        radius=PERCEIVED_RADIUS,
        color=PERCEIVED_GRIPPER_RGB,
        opacity=PERCEIVED_OPACITY,
        visible=False,
    )
    scene.perceived_goal = api.add_icosphere(
        f"{ROOT}/markers/perceived_goal",
        radius=PERCEIVED_RADIUS,
        color=PERCEIVED_GOAL_RGB,
        opacity=PERCEIVED_OPACITY,
        visible=False,
    )
    scene.error_lines = api.add_line_segments(
        f"{ROOT}/markers/perceived_error",
        np.zeros((1, 2, 3), np.float32),
        ERROR_LINE_RGB,
        thickness=0.003,
        visible=False,
    )
    views = [None] * camera.views if image is None else split_views(image)
    for i in range(camera.views):  # one frustum per view, at the pose that view renders from
        wxyz, position = camera_pose(camera.view(i))
        scene.cameras.append(
            api.add_camera_frustum(
                f"{ROOT}/camera" + (str(i) if i else ""),
                fov=float(np.radians(model.vis.global_.fovy)),
                aspect=1.0,
                scale=frustum_scale,
                image=views[i],
                wxyz=wxyz,
                position=position,
                color=(40, 40, 40),
                thickness=0.003,
            )
        )
    log.debug("viewer scene: %d geoms under %d bodies", len(scene.geoms), len(scene.bodies))
    return scene


def kinematics(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    qpos: np.ndarray,
    obstacle_pos: np.ndarray | None = None,
    obstacle_body: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Body world poses (xpos, xquat) for joint positions ``qpos`` (forward kinematics only).

    The obstacle is a static body, so its pose lives in ``model.body_pos``; it is set, the
    kinematics run, and the model's value is restored.
    """
    data.qpos[:] = qpos
    saved = None
    if obstacle_pos is not None and obstacle_body is not None:
        saved = model.body_pos[obstacle_body].copy()
        model.body_pos[obstacle_body] = obstacle_pos
    try:
        mujoco.mj_kinematics(model, data)
    finally:
        if saved is not None:
            model.body_pos[obstacle_body] = saved
    return data.xpos.copy(), data.xquat.copy()
