"""The streamer's collision guard: a fast arm is stopped while it can still stop short of a
contact, not when its next setpoint (2 ms ahead) touches the padding. Real zenoh loopback
session, real tracker, real fcl scene; the arms exist only as setpoints (no driver). And the
streamer's answer to a driver that stopped by itself."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.bus.messages import ArmState, JointPlanMsg, StreamerCommand
from agrt.bus.session import Bus
from agrt.config import load_rig
from agrt.runtime.assemble import build_arms, build_scene
from agrt.streamer.plan import JointPlan
from agrt.streamer.process import BRAKE_MARGIN, Streamer, stopping_point


def test_stopping_point_is_the_braking_travel_along_the_motion():
    a, j = np.array([4.0, 8.0]), np.array([160.0, 320.0])
    q = np.array([0.1, -0.2])
    assert np.array_equal(stopping_point(q, np.zeros(2), a, j, -np.ones(2), np.ones(2)), q)
    dq = np.array([1.6, -0.8])  # joint 0 is the slowest to stop: 0.4 s at 4 rad/s^2
    expect = q + dq * (0.5 * 0.4 + 0.025) * BRAKE_MARGIN
    np.testing.assert_allclose(stopping_point(q, dq, a, j, -np.ones(2), np.ones(2)), expect)
    np.testing.assert_allclose(stopping_point(q, 10 * dq, a, j, -np.ones(2), np.ones(2))[0], 1.0)  # clipped
    # still speeding up: the acceleration adds its ramp-out to the speed; braking already does not count
    ddq = np.array([4.0, 8.0])  # joint 0 speeds up, joint 1 (moving -) is braking
    dq_eff = dq + np.array([4.0 * 0.5 * 0.025, 0.0])
    expect = q + dq_eff * (0.5 * dq_eff[0] / 4.0 + 0.025) * BRAKE_MARGIN
    np.testing.assert_allclose(stopping_point(q, dq, a, j, -np.ones(2), np.ones(2), ddq), expect)


def _toward_the_table(rig, kin, scene):
    """A fast shoulder move from home that ends with the gripper in the table."""
    k = kin["manip"]
    home = {r: np.asarray(kk.config.home_rad, float) for r, kk in kin.items()}
    for sign in (1.0, -1.0):
        for d in np.linspace(0.2, 1.5, 14):
            q = home["manip"].copy()
            q[1] += sign * d
            if scene.check({**home, "manip": q}):
                return home, q
    raise AssertionError(f"no shoulder move of {k.config.name} reaches the table")


def _ticks_until_stopped(rig, kin, scene, guard, home, q_goal, bare, n_ticks=1500):
    """Stream the shoulder move into the table (simulated ticks); (streamer, tick of the stop or
    None, ticks with contact)."""
    with Bus(rig.bus, "streamer") as bus:
        s = Streamer(rig, bus, kin, scene, guard_scene=guard)
        for r, q in home.items():
            s.trackers[r].reset(q)
        t0 = t = 10_000_000_000
        dt = int(s.dt_s * 1e9)
        s.trackers["manip"].set_plan(JointPlan(np.array([t0 + 10 * dt, t0 + 200 * dt]),
                                               np.stack([home["manip"], q_goal])), t0)
        stop_tick, touched = None, []
        for _ in range(n_ticks):
            t += dt
            s._setpoints(t)
            s.ticks += 1
            if s.stopped is not None and stop_tick is None:
                stop_tick = s.ticks
            if bare.check({r: tr.state[0] for r, tr in s.trackers.items()}):
                touched.append(s.ticks)
    return s, stop_tick, touched


@pytest.mark.parametrize("brake_padding_m", [None, 0.005])  # the planner's 1 cm, the deployed 5 mm
def test_a_fast_arm_heading_into_the_table_stops_before_touching_it(bus_cfg, brake_padding_m):
    rig = load_rig(None, manipulator="ur5").model_copy(update={"bus": bus_cfg})
    kin = build_arms(rig)
    scene, bare = build_scene(rig, kin), build_scene(rig, kin, padding_m=0.0)
    guard = None if brake_padding_m is None else build_scene(rig, kin, padding_m=brake_padding_m)
    home, q_hit = _toward_the_table(rig, kin, scene)
    q_goal = home["manip"] + 2.0 * (q_hit - home["manip"])  # aimed well into the table
    s, _, touched = _ticks_until_stopped(rig, kin, scene, guard, home, q_goal, bare)  # 3 s of ticks
    assert s.stopped is not None and "before the arms could stop" in s.stopped, s.stopped
    assert not any(tr.is_moving for tr in s.trackers.values())
    assert touched == [], f"the arm touched the table at ticks {touched[:3]}"


def test_the_brake_padding_lets_through_a_stop_that_the_plan_padding_would_refuse(bus_cfg):
    """The same fast shoulder move into the table under both brake paddings. The planner's 1 cm
    (stop path 2 cm clear) stops it first; at that tick the 5 mm guard lets the stream go on,
    because that stop path ends between 1 and 2 cm from the table (a UR5 sliding a book into
    its slot was stopped like this in 5 of 20 episodes). It stops a few ticks later, still
    short of contact, and neither run touches the table."""
    rig = load_rig(None, manipulator="ur5").model_copy(update={"bus": bus_cfg})
    kin = build_arms(rig)
    scene, bare = build_scene(rig, kin), build_scene(rig, kin, padding_m=0.0)
    relaxed = build_scene(rig, kin, padding_m=0.005)
    home, q_hit = _toward_the_table(rig, kin, scene)
    q_goal = home["manip"] + 2.0 * (q_hit - home["manip"])
    strict_s, strict_tick, strict_touch = _ticks_until_stopped(rig, kin, scene, None, home, q_goal, bare)
    relaxed_s, relaxed_tick, relaxed_touch = _ticks_until_stopped(rig, kin, scene, relaxed, home, q_goal, bare)
    assert strict_tick is not None and "before the arms could stop" in strict_s.stopped, strict_s.stopped
    assert relaxed_tick is not None and "before the arms could stop" in relaxed_s.stopped, relaxed_s.stopped
    assert relaxed_tick > strict_tick  # let through at the tick the 1 cm guard stopped
    assert strict_touch == [] and relaxed_touch == []
    # replay to the strict stop tick: its stop path is refused at 1 cm and accepted at 5 mm
    s, _, _ = _ticks_until_stopped(rig, kin, scene, relaxed, home, q_goal, bare, n_ticks=strict_tick)
    at, _ = s._braking_paths({r: tr.state for r, tr in s.trackers.items()})  # the state the 1 cm guard checked
    end = at(1.0)
    assert scene.check(end) and not relaxed.check(end) and not bare.check(end)


def test_a_brake_padding_above_the_plan_padding_is_a_config_error():
    rig = load_rig(None, manipulator="ur5")
    data = rig.model_dump()
    data["streamer"]["brake_padding_m"] = 0.02
    with pytest.raises(ValueError, match=r"streamer.brake_padding_m = 0.02 m must be <= planner.collision_padding_m = 0.01 m"):
        type(rig).model_validate(data)

def _state(arm: str, q, mode: str, t_ns: int, q_cmd=None, faults=()) -> ArmState:
    z = np.zeros(len(q))
    return ArmState(arm, 1, t_ns, np.asarray(q, float), z, z, None, mode, list(faults), 1, 0, 0, 0,
                    None if q_cmd is None else np.asarray(q_cmd, float))


def test_a_driver_that_stops_by_itself_is_restarted_where_it_holds(bus_cfg):
    """A driver whose stream expired brakes on its own: the streamer stops every arm, sends that
    arm nothing (no stream that ran on), ignores plans, and once the driver holds restarts the
    stream at the driver's commanded position."""
    rig = load_rig(None, manipulator="ur5").model_copy(update={"bus": bus_cfg})
    kin = build_arms(rig)
    with Bus(rig.bus, "streamer") as bus:
        s = Streamer(rig, bus, kin, None)
        home = {r: np.asarray(k.config.home_rad, float) for r, k in kin.items()}
        for r, q in home.items():
            s.trackers[r].reset(q)
        t, dt = 10_000_000_000, int(s.dt_s * 1e9)
        q_goal = home["manip"] + 0.3
        s.trackers["manip"].set_plan(JointPlan(np.array([t + 10 * dt, t + 400 * dt]),
                                               np.stack([home["manip"], q_goal])), t)

        def tick(n=1):
            nonlocal t
            for _ in range(n):
                t += dt
                while s.inbox:
                    s._handle(*s.inbox.popleft(), t)
                s._setpoints(t)

        s._on_state(_state("manip", home["manip"], "tracking", t))
        tick(150)  # moving
        assert s.trackers["manip"].is_moving and s.stopped is None
        q_cmd = s.trackers["manip"].state[0] - 0.01  # where the driver's own stop ramp ended
        s._on_state(_state("manip", q_cmd, "stopping", t, q_cmd, ["mode stopping: setpoint stream expired"]))
        seq = dict(s.seq)
        tick(5)
        assert "driver manip stopped tracking the stream (mode stopping: setpoint stream expired)" in s.stopped
        assert s.seq["manip"] == seq["manip"] and s.seq["neck"] == seq["neck"] + 5  # the neck still streams
        assert s._stop_text() == s.stopped  # published as streamer_status.stop_reason
        s._handle("cmd", StreamerCommand("resume", "new chunk", t), t)
        assert s._stop_text() == "waiting for driver(s) ['manip'] to hold before restarting their stream"
        s._handle("plan", JointPlanMsg(7, t, ["manip"], np.array([t + 50 * dt, t + 60 * dt]),
                                       np.stack([home["manip"], q_goal])[None], np.array([6]),
                                       np.full((1, 2), np.nan)), t)
        assert s.ignored_plans == 1 and s.trackers["manip"].plan_id != 7  # not before the restart
        tick(400)  # our tracker comes to rest; the driver still only says "stopping"
        assert s.seq["manip"] == seq["manip"] and "manip" in s.resync
        s._on_state(_state("manip", q_cmd + 1e-4, "holding", t + 1, q_cmd))
        tick(1)
        assert "manip" not in s.resync and s.seq["manip"] == seq["manip"] + 1 and s._stop_text() == ""
        np.testing.assert_array_equal(s.trackers["manip"].state[0], q_cmd)  # the commanded, not the measured
