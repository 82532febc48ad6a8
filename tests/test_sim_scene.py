"""Simulated scene and camera model: analytic depth, colours, grasp attachment, camera pose
interpolation at the exposure time (no zenoh)."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.bus.messages import ArmState
from agrt.config import load_rig, load_robot
from agrt.geometry import make_T, rot_x, rot_y, rot_z
from drivers.sim_camera import SimCameraModel
from drivers.sim_scene import Box, GraspAttachment, SimScene, Sphere

W, H = 160, 120
K = np.array([[120.0, 0, 80.0], [0, 120.0, 60.0], [0, 0, 1.0]])
ORANGE = np.array([1.0, 0.45, 0.0])


def _scene(spheres=()) -> SimScene:
    table = Box("table", make_T(p=[0, 0, -0.025]), np.array([4.0, 4.0, 0.05]), np.array([0.5, 0.4, 0.3]), "table")
    far_obj = Box("obj", make_T(p=[0, 0, -10.0]), np.array([0.05, 0.05, 0.1]), np.array([0, 0, 1.0]))
    return SimScene([table], list(spheres), far_obj)


def _ray_dirs_world(T_world_cam):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    return d_cam @ T_world_cam[:3, :3].T  # (H, W, 3), z_cam = 1


def test_depth_of_the_table_plane_matches_the_analytic_value():
    T_world_cam = make_T(rot_x(np.pi) @ rot_x(0.4) @ rot_y(-0.2), [0.1, -0.05, 0.7])  # looking down, tilted
    _, depth = _scene().render(T_world_cam, K, W, H)
    d = _ray_dirs_world(T_world_cam)
    expected = -T_world_cam[2, 3] / d[..., 2]  # ray parameter to z = 0 is the depth (z_cam = 1)
    hit = expected > 0
    assert hit.all()
    assert np.abs(depth - expected).max() < 1e-3


def test_depth_range_and_background_are_zero():
    T_up = make_T(np.eye(3), [0, 0, 0.5])  # optical axis along +z: sees nothing
    rgb, depth = _scene().render(T_up, K, W, H)
    assert np.all(depth == 0) and np.all(rgb == rgb[0, 0])  # background only
    T_down = make_T(rot_x(np.pi), [0, 0, 0.7])
    _, depth = _scene().render(T_down, K, W, H, depth_max_m=0.5)
    assert np.all(depth == 0)


def test_sphere_depth_and_colour():
    c, r = np.array([0.02, 0.01, 0.02]), 0.02
    T_world_cam = make_T(rot_x(np.pi) @ rot_z(0.3), [0.0, 0.0, 0.6])
    rgb, depth = _scene([Sphere("b", c, r, ORANGE)]).render(T_world_cam, K, W, H)
    d = _ray_dirs_world(T_world_cam)
    oc = T_world_cam[:3, 3] - c
    a, b = np.sum(d * d, -1), d @ oc
    disc = b * b - a * (oc @ oc - r * r)
    on = disc > 1e-6  # analytic sphere pixels, away from the silhouette
    t = (-b - np.sqrt(np.where(on, disc, 0))) / a
    assert on.sum() > 50
    assert np.abs(depth[on] - t[on]).max() < 1e-3
    px = rgb[on].astype(float)
    assert np.all(px[:, 0] > 150) and np.all(px[:, 2] == 0)
    np.testing.assert_allclose(px[:, 1] / px[:, 0], 0.45, atol=0.02)  # shading keeps the hue


def test_table_is_textured_for_stereo():
    rgb, _ = _scene().render(make_T(rot_x(np.pi), [0, 0, 0.6]), K, W, H)
    gray = rgb.mean(-1)
    assert gray.std() > 8 and np.abs(np.diff(gray, axis=1)).mean() > 3


def test_rig_scene_shows_the_object_and_spheres():
    rig = load_rig("ur5_yam")
    scene = SimScene.from_rig(rig)
    c = np.array(rig.spheres.centres_world_m).mean(0)
    T_world_cam = make_T(rot_x(np.pi), c + [0, 0, 0.8])
    rgb, depth = scene.render(T_world_cam, rig.camera.K(), rig.camera.width_px, rig.camera.height_px)
    orange = (rgb[..., 0] > 150) & (rgb[..., 2] < 30) & (rgb[..., 1] < 0.6 * rgb[..., 0])
    assert orange.sum() > 3 * 200  # three spheres of ~ pi (f r / z)^2 = 270 pixels each
    top = 0.8 - (rig.task.T_world_obj_start.xyz_m[2] + rig.task.object_size_m[2] / 2)  # object top face
    assert np.isclose(depth, top, atol=1e-3).sum() > 100


def _grasp() -> GraspAttachment:
    T_obj_ee = make_T(rot_x(np.pi), [0, 0, 0.03])
    return GraspAttachment(make_T(p=[0.3, 0.1, 0.06]), T_obj_ee, object_width_m=0.05)


def test_object_attaches_only_when_closing_near_the_grasp_pose():
    g = _grasp()
    T_grasp = g.T_world_obj @ g.T_obj_ee
    far = make_T(T_grasp[:3, :3], T_grasp[:3, 3] + [0.1, 0, 0])
    g.update(far, 0.085)
    g.update(far, 0.0)  # closing far away: no grasp, and the closed gripper cannot grasp later
    assert not g.attached
    g.update(T_grasp, 0.0)
    assert not g.attached
    g.update(T_grasp, 0.085)  # open at the grasp pose, then close
    near = make_T(T_grasp[:3, :3], T_grasp[:3, 3] + [0.01, 0.005, 0])
    g.update(near, 0.06)
    assert not g.attached
    T0 = g.T_world_obj.copy()
    g.update(near, 0.05)
    assert g.attached
    np.testing.assert_allclose(g.T_world_obj, T0)  # keeps the offset at the moment of attachment


def test_attached_object_follows_the_tcp_and_stays_where_released():
    g = _grasp()
    T_ee = g.T_world_obj @ g.T_obj_ee
    g.update(T_ee, 0.085)
    g.update(T_ee, 0.04)
    assert g.attached
    T_ee_moved = make_T(rot_z(0.5), [0.05, -0.02, 0.1]) @ T_ee
    np.testing.assert_allclose(g.update(T_ee_moved, 0.04), T_ee_moved @ np.linalg.inv(g.T_obj_ee), atol=1e-12)
    released = g.update(T_ee_moved, 0.07).copy()
    assert not g.attached
    np.testing.assert_allclose(g.update(T_ee, 0.085), released)  # no longer follows


@pytest.fixture(scope="module")
def model() -> SimCameraModel:
    rig = load_rig("ur5_yam")
    return SimCameraModel(rig, load_robot(rig.perception.robot), load_robot(rig.manipulator.robot))


def _state(arm, t_ns, q, gripper=None):
    z = np.zeros(len(q))
    return ArmState(arm, 1, t_ns, np.asarray(q, float), z, z, gripper, "holding")


def test_camera_pose_is_interpolated_at_the_exposure_time(model):
    q0 = model.neck_kin.config.q_home_rad
    q1 = q0 + np.array([0.2, -0.1, 0.1, 0.0, 0.15, -0.2])
    t0 = 1_000_000_000
    assert model.T_world_cam_at(t0) is None  # no state yet
    model.on_neck_state(_state("neck", t0, q0))
    model.on_neck_state(_state("neck", t0 + 4_000_000, q1))
    T, q, stale = model.T_world_cam_at(t0 + 1_000_000)
    q_expected = 0.75 * q0 + 0.25 * q1
    np.testing.assert_allclose(q, q_expected)
    p = model.rig.perception
    T_expected = model.neck_kin.fk(q_expected) @ p.T_pflange_head.T() @ p.T_head_cam.T()
    np.testing.assert_allclose(T, T_expected, atol=1e-12)
    assert not stale
    _, q_late, stale = model.T_world_cam_at(t0 + 500_000_000)  # beyond the history: newest, flagged
    assert stale and np.allclose(q_late, q1)


def test_frame_uses_the_manip_state_for_the_object(model):
    rig = model.rig
    T_grasp = rig.task.T_world_obj_start.T() @ rig.task.T_obj_ee.T()
    manip = model.manip_kin.config
    ik = model.manip_kin.ik_ee(T_grasp, manip.q_home_rad, max_iters=200)
    assert ik.converged
    t = 2_000_000_000
    model.on_neck_state(_state("neck", t, model.neck_kin.config.q_home_rad))
    for k, (q, grip) in enumerate([(ik.q_rad, 0.085), (ik.q_rad, 0.05)]):
        model.on_manip_state(_state("manip", t + k * 2_000_000, q, grip))
    assert not np.allclose(model.T_world_obj_at(t), 0)  # open at the grasp pose (attachment arms)
    frame = model.frame_at(t + 2_000_000)
    assert frame.attached and frame.rgb.shape == (rig.camera.height_px, rig.camera.width_px, 3)
    assert frame.depth_m.dtype == np.float32 and (frame.depth_m > 0).mean() > 0.5
