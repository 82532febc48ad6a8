"""IK on real placo: round trips near home, unreachable targets, warm vs cold starts."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.config import load_robot
from agrt.errors import KinematicsError
from agrt.geometry import exp_SO3, pose_error
from agrt.robot.kinematics import ArmKinematics

ROBOTS = ("ur5", "flexiv_rizon4", "yam")


@pytest.fixture(scope="module", params=ROBOTS)
def kin(request) -> ArmKinematics:
    return ArmKinematics(load_robot(request.param))


def _near_home(kin: ArmKinematics, rng, spread_rad: float) -> np.ndarray:
    q = kin.config.q_home_rad + rng.uniform(-spread_rad, spread_rad, kin.dof)
    return np.clip(q, kin.q_min_rad, kin.q_max_rad)


def test_round_trip_from_fk_of_random_configurations(kin):
    rng = np.random.default_rng(1)
    for _ in range(30):
        q_true = _near_home(kin, rng, 0.4)
        T = kin.fk(q_true)
        res = kin.ik(T, q_true + rng.uniform(-0.05, 0.05, kin.dof))
        assert res.converged and res.within_limits
        assert res.pos_err_m < 2e-4 and res.rot_err_rad < 2e-3
        dp, dr = pose_error(kin.fk(res.q_rad), T)
        assert dp == pytest.approx(res.pos_err_m, abs=1e-9)
        assert dr == pytest.approx(res.rot_err_rad, abs=1e-6)


def test_warm_start_tracks_small_waypoint_moves(kin):
    rng = np.random.default_rng(2)
    q = kin.config.q_home_rad
    for _ in range(20):  # a chunk: each waypoint 1.5 cm and ~2 deg from the previous one
        T = kin.fk(q)
        T[:3, 3] += rng.normal(size=3) * 0.009
        T[:3, :3] = exp_SO3(rng.normal(size=3) * 0.02) @ T[:3, :3]
        res = kin.ik(T, q)
        assert res.converged, res
        assert np.max(np.abs(res.q_rad - q)) < 0.3  # stays on the seed's branch
        q = res.q_rad


def test_ik_ee_solves_for_the_tcp(kin):
    rng = np.random.default_rng(3)
    q_true = _near_home(kin, rng, 0.3)
    T_ee = kin.fk_ee(q_true)
    res = kin.ik_ee(T_ee, kin.config.q_home_rad)
    assert res.converged
    assert pose_error(kin.fk_ee(res.q_rad), T_ee)[0] < 2e-4


def test_unreachable_target_reports_residual_without_raising(kin):
    T = kin.fk(kin.config.q_home_rad)
    T[:3, 3] += [2.0, 0.0, 0.0]  # 2 m beyond the home pose: outside every arm's reach
    res = kin.ik(T, kin.config.q_home_rad, max_iters=30)
    assert not res.converged
    assert res.iterations == 30
    assert res.pos_err_m > 1.0
    assert res.within_limits
    assert np.all(np.isfinite(res.q_rad))


def test_warm_start_needs_fewer_iterations_than_cold(kin):
    rng = np.random.default_rng(4)
    warm, cold = [], []
    for _ in range(15):
        q_true = _near_home(kin, rng, 0.8)
        T = kin.fk(q_true)
        warm.append(kin.ik(T, q_true + rng.uniform(-0.02, 0.02, kin.dof)).iterations)
        cold.append(kin.ik(T, kin.config.q_home_rad, max_iters=200).iterations)
    assert np.mean(warm) < np.mean(cold)


def test_seed_outside_limits_is_clipped_and_result_within_limits(kin):
    T = kin.fk(kin.config.q_home_rad)
    res = kin.ik(T, kin.q_max_rad + 0.5)
    assert res.within_limits and kin.within_limits(res.q_rad)


def test_bad_inputs_raise_kinematics_error(kin):
    q = kin.config.q_home_rad
    with pytest.raises(KinematicsError, match="4x4"):
        kin.ik(np.eye(3), q)
    with pytest.raises(KinematicsError, match="finite"):
        kin.ik(np.full((4, 4), np.nan), q)
    with pytest.raises(KinematicsError, match="finite values"):
        kin.fk(np.zeros(kin.dof + 1))
    with pytest.raises(KinematicsError, match="unknown frame"):
        kin.fk(q, "no_such_frame")
