"""The scene builder: one node per visual geom, MuJoCo's own poses and colours, the camera frustum."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import viser.transforms as vtf

from april.config import CameraConfig
from april.envs import make
from april.envs.render import make_camera
from server.viewer.scene import build_scene, camera_pose, geom_rgba, kinematics, visual_geoms


def _random_qpos(model: mujoco.MjModel, rng: np.random.Generator) -> np.ndarray:
    """A known, non-trivial joint configuration: every limited hinge/slide joint drawn in its range."""
    q = model.qpos0.copy()
    for j in range(model.njnt):
        if model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-1.0, 1.0)
            q[model.jnt_qposadr[j]] = rng.uniform(lo, hi)
    return q


@pytest.mark.parametrize("name", ["reach", "reach_obstacle"])
def test_one_node_per_visual_geom_with_mujoco_poses(viser_server, name: str) -> None:
    env = make(name, render=False)
    env.reset(seed=4)
    model, data = env.model, env.data
    specs = visual_geoms(model)
    # the mocap helpers are alpha 0 and must be left out; everything else is drawn
    drawn = [g for g in range(model.ngeom) if geom_rgba(model, g)[3] > 0]
    assert [s.geom_id for s in specs] == drawn
    assert len(specs) == (20 if name == "reach_obstacle" else 19)

    scene = build_scene(viser_server.scene, model, data, env.cfg.camera)
    assert sorted(scene.geoms) == drawn

    x_reset = data.xpos.copy()
    q = _random_qpos(model, np.random.default_rng(0))
    xpos, xquat = kinematics(model, mujoco.MjData(model), q)
    scene.set_poses(xpos, xquat)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)  # MuJoCo's own poses for this qpos
    assert np.abs(x_reset - xpos).max() > 0.05  # the known qpos moves the arm away from the reset pose
    np.testing.assert_array_equal(data.xpos, xpos)
    for spec in specs:
        frame = scene.bodies[spec.body]
        b = model.geom_bodyid[spec.geom_id]
        np.testing.assert_allclose(frame.position, data.xpos[b], atol=1e-9)
        np.testing.assert_allclose(np.abs(np.dot(frame.wxyz, data.xquat[b])), 1.0, atol=1e-9)
        # body frame ∘ the geom node's local pose = MuJoCo's geom world pose
        node = scene.geoms[spec.geom_id]
        R_body = vtf.SO3(frame.wxyz)
        world_pos = frame.position + R_body.apply(node.position)
        world_rot = (R_body @ vtf.SO3(node.wxyz)).as_matrix()
        if spec.type != mujoco.mjtGeom.mjGEOM_PLANE:
            np.testing.assert_allclose(world_pos, data.geom_xpos[spec.geom_id], atol=1e-9)
        np.testing.assert_allclose(world_rot, data.geom_xmat[spec.geom_id].reshape(3, 3), atol=1e-9)


def test_geoms_keep_their_shape_size_and_colour(viser_server) -> None:
    env = make("reach_obstacle", render=False)
    env.reset(seed=1)
    scene = build_scene(viser_server.scene, env.model, env.data, env.cfg.camera)
    m = env.model
    box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "obstacle0")
    np.testing.assert_allclose(scene.geoms[box].dimensions, 2 * np.asarray(env.cfg.obstacle.half_size))
    assert tuple(scene.geoms[box].color) == (26, 76, 230)  # the obstacle's blue (0.1, 0.3, 0.9)
    np.testing.assert_allclose(scene.bodies["obstacle0"].position, env.obstacle_pos)
    mesh_geoms = [g for g in scene.geoms if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(mesh_geoms) == 15
    for g in mesh_geoms:
        mesh = int(m.geom_dataid[g])
        assert scene.geoms[g].vertices.shape == (m.mesh_vertnum[mesh], 3)
        assert scene.geoms[g].faces.shape == (m.mesh_facenum[mesh], 3)
    # the table keeps the default rgba and is drawn in its material's colour, as MuJoCo draws it
    table = [
        g for g in scene.geoms if m.geom_bodyid[g] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "table0")
    ]
    assert tuple(scene.geoms[table[0]].color) == tuple(
        int(round(v * 255)) for v in m.mat_rgba[m.geom_matid[table[0]]][:3]
    )


def test_camera_frustum_sits_where_mujoco_renders_from(viser_server) -> None:
    env = make("reach", render=False)
    env.reset(seed=0)
    m = env.model
    scn = mujoco.MjvScene(m, maxgeom=2000)
    mujoco.mjv_updateScene(
        m,
        env.data,
        mujoco.MjvOption(),
        mujoco.MjvPerturb(),
        make_camera(env.cfg.camera),
        mujoco.mjtCatBit.mjCAT_ALL,
        scn,
    )
    eye = (np.array(scn.camera[0].pos) + np.array(scn.camera[1].pos)) / 2  # mono: the eyes' midpoint
    forward, up = np.array(scn.camera[0].forward), np.array(scn.camera[0].up)
    wxyz, pos = camera_pose(env.cfg.camera)
    R = vtf.SO3(wxyz).as_matrix()
    np.testing.assert_allclose(pos, eye, atol=1e-6)
    np.testing.assert_allclose(R[:, 2], forward, atol=1e-6)  # OpenCV +z looks forward
    np.testing.assert_allclose(-R[:, 1], up, atol=1e-6)  # +y is image-down
    scene = build_scene(
        viser_server.scene, m, env.data, env.cfg.camera, image=np.zeros((64, 64, 3), np.uint8)
    )
    half = scn.camera[0].frustum_top / scn.camera[0].frustum_near
    np.testing.assert_allclose(np.tan(scene.camera.fov / 2), half, rtol=1e-5)
    np.testing.assert_allclose(scene.camera.position, eye, atol=1e-6)


def test_every_view_has_a_frustum_where_mujoco_renders_it(viser_server) -> None:
    """With extra views (env.camera.extra_azimuths) each view gets a frustum at its own camera's pose,
    showing its own three channels of the observation."""
    env = make("reach", render=False, camera=CameraConfig(extra_azimuths=(330.0, 240.0)))
    env.reset(seed=0)
    m, cam = env.model, env.cfg.camera
    image = np.arange(64 * 64 * 9, dtype=np.uint8).reshape(64, 64, 9)
    scene = build_scene(viser_server.scene, m, env.data, cam, image=image)
    assert len(scene.cameras) == 3 and scene.camera is scene.cameras[0]
    eyes = []
    for i, handle in enumerate(scene.cameras):
        scn = mujoco.MjvScene(m, maxgeom=2000)
        mujoco.mjv_updateScene(
            m, env.data, mujoco.MjvOption(), mujoco.MjvPerturb(), make_camera(cam.view(i)),
            mujoco.mjtCatBit.mjCAT_ALL, scn,
        )  # fmt: skip
        eye = (np.array(scn.camera[0].pos) + np.array(scn.camera[1].pos)) / 2
        np.testing.assert_allclose(handle.position, eye, atol=1e-6)
        np.testing.assert_allclose(vtf.SO3(handle.wxyz).as_matrix()[:, 2], scn.camera[0].forward, atol=1e-6)
        np.testing.assert_array_equal(handle.image, image[..., 3 * i : 3 * i + 3])
        eyes.append(eye)
    assert min(np.linalg.norm(eyes[i] - eyes[j]) for i, j in ((0, 1), (0, 2), (1, 2))) > 0.1
    scene.set_camera_image(image[..., ::-1])
    np.testing.assert_array_equal(scene.cameras[2].image, image[..., 2::-1])


def test_markers_follow_gripper_goal_and_perceived_state(viser_server) -> None:
    env = make("reach", render=False)
    env.reset(seed=2)
    scene = build_scene(viser_server.scene, env.model, env.data, env.cfg.camera)
    s = env.semantic_state()
    scene.set_markers(s[:3], s[3:], None)
    np.testing.assert_allclose(scene.goal.position, env.goal)
    np.testing.assert_allclose(scene.gripper.position, env.gripper_pos)
    assert not scene.perceived_gripper.visible and not scene.perceived_goal.visible
    scene.set_markers(s[:3], s[3:], s + 0.01)
    assert scene.perceived_gripper.visible and scene.perceived_goal.visible
    np.testing.assert_allclose(scene.perceived_goal.position, env.goal + 0.01)
    scene.set_perceived(s[:3])  # m = 3: only the gripper is semantic
    assert scene.perceived_gripper.visible and not scene.perceived_goal.visible
