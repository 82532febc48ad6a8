"""Accuracy of the default perception path against simulator ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.config import load_rig
from agrt.geometry import make_T
from agrt.perception.cloud import PixelGrid, backproject
from agrt.perception.depth import make_depth_estimator
from agrt.perception.state_history import JointStateHistory
from agrt.perception.stereo import StereoFrame
from agrt.runtime.assemble import build_arms
from drivers.sim_scene import SimScene


@pytest.fixture(scope="module")
def rig_kin():
    rig = load_rig("ur5_yam")
    return rig, build_arms(rig)


def test_world_points_from_the_default_stereo_depth_are_within_5_mm(rig_kin):
    rig, kin = rig_kin
    c = rig.camera
    K = c.K()
    T_world_cam = kin["neck"].fk(kin["neck"].config.q_home_rad) @ rig.perception.T_pflange_head.T() @ \
        rig.perception.T_head_cam.T()
    scene = SimScene.from_rig(rig)
    left, depth_true = scene.render(T_world_cam, K, c.width_px, c.height_px)
    right, _ = scene.render(T_world_cam @ make_T(None, [c.baseline_m, 0, 0]), K, c.width_px, c.height_px)
    est = make_depth_estimator(rig.depth.kind, **rig.depth.params)
    d = est.estimate(StereoFrame("t", 1, 0, left, right, K, c.baseline_m))
    g = PixelGrid.from_K(K, c.width_px, c.height_px)
    both = d.valid & (depth_true > 0.5) & (depth_true < 0.8)
    assert both.mean() > 0.2
    p_est, _ = backproject(np.where(both, d.depth_m, 0), left, g, 0.1, 3.0)
    p_true, _ = backproject(np.where(both, depth_true, 0), left, g, 0.1, 3.0)
    err = np.linalg.norm(p_est - p_true, axis=1)  # same pixels, camera frame = world up to a rigid map
    assert np.median(err) <= 0.005, f"median {np.median(err) * 1e3:.2f} mm"


def test_camera_pose_interpolated_at_exposure_is_within_1_mm_at_0_3_m_s(rig_kin):
    """The neck moves its camera at 0.3 m/s; states at 250 Hz, the frame exposed between two."""
    rig, kin = rig_kin
    neck = kin["neck"]
    T_pc = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    q0 = neck.config.q_home_rad
    J = np.zeros((3, 6))  # numeric jacobian of the camera position
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = 1e-6
        J[:, j] = ((neck.fk(q0 + dq) @ T_pc)[:3, 3] - (neck.fk(q0) @ T_pc)[:3, 3]) / 1e-6
    qdot = np.linalg.pinv(J) @ np.array([0.0, 0.3, 0.0])  # 0.3 m/s sideways
    hist = JointStateHistory()
    period_ns = 4_000_000
    for k in range(50):
        hist.append(k * period_ns, q0 + qdot * k * period_ns / 1e9)
    t_exp = 20 * period_ns + 3_000_000  # 3 ms after a state sample
    cam = lambda q: (neck.fk(q) @ T_pc)[:3, 3]  # noqa: E731
    truth = cam(q0 + qdot * t_exp / 1e9)
    with_interp = np.linalg.norm(cam(hist.at(t_exp)) - truth)
    latest_before = np.linalg.norm(cam(q0 + qdot * 20 * period_ns / 1e9) - truth)  # without interpolation
    late_30ms = np.linalg.norm(cam(q0 + qdot * (t_exp + 30_000_000) / 1e9) - truth)  # a 30 ms timing error
    assert with_interp <= 0.001
    assert latest_before > 0.0008 and late_30ms > 0.008  # what interpolation and timing buy
