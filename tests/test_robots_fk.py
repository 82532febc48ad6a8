"""FK of agrt's URDFs against the reference numbers of facts/robots.md (§1.7, §2.5, §3.5),
and the robot configs: load, home within limits, home collision-free in a rig placement."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.config import load_robot
from agrt.geometry import inv_T, xyz_rpy_to_T
from agrt.robot.collision import CollisionScene
from agrt.robot.kinematics import ArmKinematics

ROBOTS = ("ur5", "flexiv_rizon4", "yam")
TOL = 1e-6  # m and (rotation-matrix entries ~) rad; the tables are printed to 6 decimals

Q6A = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6]
Q_UR_UP = [0.0, -1.570796, 1.570796, -1.570796, -1.570796, 0.0]
# (q_rad, position_m, rotation rows)
UR5_TOOL0_IN_BASE_LINK = [
    ([0.0] * 6, (0.817250, 0.191450, -0.005491), [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]),
    (Q6A, (0.850018, 0.267572, 0.055671),
     [[-0.561967, -0.740734, 0.368112], [0.341289, 0.197742, 0.918923],
      [-0.753469, 0.642037, 0.141680]]),
    (Q_UR_UP, (0.486900, 0.109150, 0.431859), [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]),
]
UR5_TOOL0_IN_BASE = [
    ([0.0] * 6, (-0.817250, -0.191450, -0.005491), [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),
    (Q6A, (-0.850018, -0.267572, 0.055671),
     [[0.561967, 0.740734, -0.368112], [-0.341289, -0.197742, -0.918923],
      [-0.753469, 0.642037, 0.141680]]),
    (Q_UR_UP, (-0.486900, -0.109150, 0.431859), [[0, 1, 0], [1, 0, 0], [0, 0, -1]]),
]
RIZON_FLANGE_V17 = [
    ([0.0] * 7, (0.096000, -0.113000, 1.255000), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
    ([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7], (0.158142, -0.019227, 1.193686),
     [[-0.655092, -0.457405, 0.601362], [0.163138, 0.691520, 0.703694],
      [-0.737727, 0.559089, -0.378389]]),
    ([0.0, -0.69813, 0.0, 1.570796, 0.0, 0.69813, 0.0], (0.687005, -0.113000, 0.326581),
     [[-1, 0, 0], [0, 1, 0], [0, 0, -1]]),
]
YAM_FLANGE = [
    ([0.0] * 6, (0.110597, 0.000001, 0.173502),
     [[0.000004, 0.000004, -1.0], [-0.000005, -1.0, -0.000004], [-1.0, 0.000005, -0.000004]]),
    (Q6A, (0.053661, -0.011768, 0.241673),  # joint2 = -0.2 is outside its limit: FK only
     [[-0.136547, -0.375522, -0.916699], [-0.511714, -0.765613, 0.389853],
      [-0.848236, 0.522321, -0.087618]]),
    ([0.1, 0.2, 0.3, -0.4, 0.5, -0.6], (0.100794, -0.007039, 0.219009),
     [[-0.450532, -0.137786, -0.882064], [-0.543218, -0.741759, 0.393329],
      [-0.708474, 0.656360, 0.259338]]),
]

# Rig-like placement: world = table frame, table top at z = -0.02.
T_WORLD_MBASE = xyz_rpy_to_T([0.30, -0.40, -0.02], [0.0, 0.0, np.pi / 2])
T_WORLD_PBASE = xyz_rpy_to_T([-0.35, 0.05, 0.20], [0.0, 0.0, 0.0])
TABLE = ("table", xyz_rpy_to_T([0.3, 0.05, -0.045], [0, 0, 0]), (1.2, 1.0, 0.05))


@pytest.fixture(scope="module")
def kins() -> dict[str, ArmKinematics]:
    return {name: ArmKinematics(load_robot(name)) for name in ROBOTS}


def _assert_pose(T: np.ndarray, p_ref, R_ref) -> None:
    np.testing.assert_allclose(T[:3, 3], p_ref, atol=TOL, rtol=0)
    np.testing.assert_allclose(T[:3, :3], np.array(R_ref, dtype=float), atol=TOL, rtol=0)


@pytest.mark.parametrize("q, p_ref, R_ref", UR5_TOOL0_IN_BASE_LINK)
def test_ur5_tool0_in_base_link_matches_reference(kins, q, p_ref, R_ref):
    _assert_pose(kins["ur5"].fk(np.array(q), "tool0"), p_ref, R_ref)


@pytest.mark.parametrize("q, p_ref, R_ref", UR5_TOOL0_IN_BASE)
def test_ur5_tool0_in_controller_base_matches_reference(kins, q, p_ref, R_ref):
    k = kins["ur5"]
    T_base_tool0 = inv_T(k.fk(np.array(q), "base")) @ k.fk(np.array(q), "tool0")
    _assert_pose(T_base_tool0, p_ref, R_ref)


@pytest.mark.parametrize("q, p_ref, R_ref", RIZON_FLANGE_V17)
def test_rizon4_flange_matches_rdk_v17_reference(kins, q, p_ref, R_ref):
    _assert_pose(kins["flexiv_rizon4"].fk(np.array(q)), p_ref, R_ref)


@pytest.mark.parametrize("q, p_ref, R_ref", YAM_FLANGE)
def test_yam_flange_matches_v124_reference(kins, q, p_ref, R_ref):
    _assert_pose(kins["yam"].fk(np.array(q)), p_ref, R_ref)


def test_default_frame_is_the_flange_and_fk_ee_adds_the_tcp(kins):
    for k in kins.values():
        q = k.config.q_home_rad
        np.testing.assert_allclose(k.fk(q), k.fk(q, k.config.flange_link))
        np.testing.assert_allclose(k.fk_ee(q), k.fk(q) @ k.config.T_flange_ee)


def test_base_placement_moves_every_frame(kins):
    k0 = kins["ur5"]
    k = ArmKinematics(k0.config, T_WORLD_MBASE)
    q = k.config.q_home_rad
    np.testing.assert_allclose(k.fk(q), T_WORLD_MBASE @ k0.fk(q), atol=1e-12)
    np.testing.assert_allclose(k.link_poses(q), T_WORLD_MBASE @ k0.link_poses(q), atol=1e-12)


def test_link_poses_follow_collision_links(kins):
    k = kins["yam"]
    q = k.config.q_home_rad
    poses = k.link_poses(q)
    assert poses.shape == (len(k.collision_links), 4, 4)
    for i, name in enumerate(k.collision_links):
        np.testing.assert_allclose(poses[i], k.fk(q, name))


def test_yam_camera_looks_along_minus_z_of_the_flange(kins):
    k = kins["yam"]
    q = k.config.q_home_rad
    T_flange_opt = inv_T(k.fk(q)) @ k.fk(q, "zedm_left_optical")
    np.testing.assert_allclose(T_flange_opt[:3, 2], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_config_loads_with_home_well_inside_limits(name):
    cfg = load_robot(name)
    margin = np.minimum(cfg.q_home_rad - cfg.q_min_rad, cfg.q_max_rad - cfg.q_home_rad)
    assert np.all(margin > 0.3), margin
    assert cfg.driver.kind == "sim"
    assert np.all(cfg.v_max_rad_s > 0) and np.all(cfg.a_max_rad_s2 > 0)


@pytest.mark.parametrize("name", ROBOTS)
def test_home_is_not_singular(kins, name):
    k = kins[name]
    q = k.config.q_home_rad
    T0, eps = k.fk(q), 1e-6
    J = np.zeros((6, k.dof))  # flange twist per joint, world-aligned, finite differences
    for i in range(k.dof):
        T1 = k.fk(q + eps * np.eye(k.dof)[i])
        dR = T1[:3, :3] @ T0[:3, :3].T
        J[:3, i] = (T1[:3, 3] - T0[:3, 3]) / eps
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
        J[3:, i] = w / (2 * eps)
    assert np.linalg.svd(J, compute_uv=False)[-1] > 0.1


@pytest.mark.parametrize("manip", ["ur5", "flexiv_rizon4"])
def test_homes_are_collision_free_in_the_rig(manip):
    arms = {"manip": ArmKinematics(load_robot(manip), T_WORLD_MBASE),
            "neck": ArmKinematics(load_robot("yam"), T_WORLD_PBASE)}
    scene = CollisionScene(arms, [TABLE], ignore_static={"manip": ["base_link"]})
    q_home = {r: a.config.q_home_rad for r, a in arms.items()}
    assert scene.check(q_home) == []
    assert scene.min_distance(q_home) > 0.0


def test_homes_put_tool_and_camera_where_the_rig_needs_them():
    for manip in ("ur5", "flexiv_rizon4"):
        k = ArmKinematics(load_robot(manip), T_WORLD_MBASE)
        T_ee = k.fk_ee(k.config.q_home_rad)
        assert np.linalg.norm(T_ee[:3, 3] - [0.3, 0.0, 0.25]) < 0.06
        assert T_ee[2, 2] < -0.999  # tool axis points down
    y = ArmKinematics(load_robot("yam"), T_WORLD_PBASE)
    T_opt = y.fk(y.config.q_home_rad, "zedm_left_optical")
    z = T_opt[:3, 2]
    pitch_down_deg = np.rad2deg(np.arcsin(-z[2]))
    hit = T_opt[:3, 3] - T_opt[2, 3] / z[2] * z  # optical axis meets z = 0
    assert 40.0 <= pitch_down_deg <= 50.0
    assert np.linalg.norm(hit[:2] - [0.25, 0.1]) < 0.03
