"""Chunk planner on the real rig models: execute, clip (head only) and reject outcomes."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.timing import now_ns
from agrt.config import load_rig
from agrt.geometry import inv_T, make_T
from agrt.planning.planner import MotionPlanner
from agrt.runtime.assemble import build_arms, build_scene
from agrt.runtime.pregrasp import pregrasp_targets

DT = 0.1


@pytest.fixture(scope="module")
def setup():
    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    pl = MotionPlanner(kin, build_scene(rig, kin), rig.planner, rig.task.T_obj_ee.T(), rig.perception.T_pflange_head.T())
    home = {r: k.config.q_home_rad for r, k in kin.items()}
    seg = pregrasp_targets(rig, pl, {r: (now_ns(), q) for r, q in home.items()})
    pl.attach_grasped(rig.task)
    q0 = {"manip": seg.end_state[1], "neck": home["neck"]}
    T_obj0 = kin["manip"].fk_ee(q0["manip"]) @ inv_T(rig.task.T_obj_ee.T())
    T_head = kin["neck"].fk(home["neck"]) @ rig.perception.T_pflange_head.T()
    return rig, kin, pl, q0, T_obj0, T_head


def _line(T0, step_m, n=20, direction=(-0.6, -0.8, 0.0)):
    d = np.asarray(direction) / np.linalg.norm(direction)
    return np.stack([make_T(T0[:3, :3], T0[:3, 3] + k * step_m * d) for k in range(n)])


def _plan(setup, Ts_obj, Ts_head=None, t_obs=None):
    rig, kin, pl, q0, T_obj0, T_head = setup
    Ts_head = np.repeat(np.eye(4)[None], len(Ts_obj), 0) if Ts_head is None else Ts_head
    now = now_ns()
    t_obs = now if t_obs is None else t_obs
    return pl.plan_chunk(Ts_obj, Ts_head, t_obs, DT, now, T_head, {r: (now - 1, q) for r, q in q0.items()})


def test_feasible_chunk_executes_and_drops_past_steps(setup):
    rig, kin, *_ = setup
    T_obj0 = setup[4]
    res = _plan(setup, _line(T_obj0, 0.008))
    assert res.outcome == "execute", res.reason
    n_drop = int(np.floor(rig.planner.step_margin_s / DT)) + 1
    assert res.dropped_steps == n_drop and len(res.t_ns) == 20 - n_drop
    # Every planned waypoint puts the TCP where the grasp transform says.
    T_obj_ee = rig.task.T_obj_ee.T()
    for q, T in zip(res.q_rad["manip"], res.targets["Ts_world_obj"]):
        err = np.linalg.norm(kin["manip"].fk_ee(q)[:3, 3] - (T @ T_obj_ee)[:3, 3])
        assert err <= rig.planner.ik_tol_pos_m
    assert res.timings_ms["total"] > 0


def test_chunk_entirely_in_the_past_is_rejected(setup):
    res = _plan(setup, _line(setup[4], 0.008), t_obs=now_ns() - int(5e9))
    assert res.outcome == "reject" and "in the past" in res.reason


def test_unreachable_target_rejects_with_the_step(setup):
    T_far = make_T(setup[4][:3, :3], [1.5, 1.5, 0.5])
    Ts = _line(setup[4], 0.008)
    Ts[8:] = T_far
    res = _plan(setup, Ts)
    assert res.outcome == "reject"
    assert "manip ik" in res.reason and "unreachable" in res.reason


def test_object_through_the_table_rejects_as_collision(setup):
    res = _plan(setup, _line(setup[4], 0.01, direction=(0.0, 0.0, -1.0)))
    assert res.outcome == "reject" and "collision" in res.reason and "static/table" in res.reason


def test_too_fast_chunk_rejects_on_speed(setup):
    res = _plan(setup, _line(setup[4], 0.06))  # 0.6 m/s
    assert res.outcome == "reject" and "speed" in res.reason and "rad/s" in res.reason


def test_unreachable_head_clips_only_the_neck(setup):
    Ts_head = np.stack([make_T(np.eye(3), [0, 0, -min(k, 5) * 0.15]) for k in range(20)])  # 0.75 m forward
    res = _plan(setup, _line(setup[4], 0.008), Ts_head)
    assert res.outcome == "clip", res.reason
    assert "neck" in res.reason
    k = next(f.step for f in res.failures if f.arm == "neck")
    q_n = res.q_rad["neck"]
    assert np.all(q_n[k:] == q_n[k])  # holds from the failing step on
    ok = _plan(setup, _line(setup[4], 0.008))
    np.testing.assert_allclose(res.q_rad["manip"], ok.q_rad["manip"], atol=1e-6)  # manipulator untouched
