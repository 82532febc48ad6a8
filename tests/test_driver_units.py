"""Driver pieces without a bus: registry, params, stop ramp, simulated arm physics, log checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agrt import timing
from agrt.config import load_robot
from agrt.config.rig import BusConfig
from agrt.errors import DriverError
from drivers.base import DriverParams, RateLoop, StopRamp
from drivers.registry import get_driver_class, register
from drivers.sim_arm import SimArmDriver
from drivers.sim_log import check_limits, load_sim_log
from agrt.bus.messages import Setpoint

UR5 = load_robot("ur5")
BUS = BusConfig(rig_id="unit", base_port=20000)


def test_registry_finds_sim_and_lists_known_kinds():
    assert get_driver_class("sim") is SimArmDriver
    with pytest.raises(DriverError, match=r"unknown driver kind 'nope'; known kinds: \[.*'sim'"):
        get_driver_class("nope")
    with pytest.raises(DriverError, match="already registered"):
        register("sim")(type("Other", (), {}))


def test_params_are_validated_with_where_and_allowed():
    with pytest.raises(DriverError, match=r"unknown driver param\(s\) \['bogus'\]; allowed: .*setpoint_timeout_s"):
        SimArmDriver(UR5, "manip", BUS, {"bogus": 1})
    with pytest.raises(DriverError, match=r"'setpoint_timeout_s' = 50 outside \[0.005, 10.0\]"):
        SimArmDriver(UR5, "manip", BUS, {"setpoint_timeout_s": 50})
    with pytest.raises(DriverError, match="'tracking' = 'magic'; allowed"):
        SimArmDriver(UR5, "manip", BUS, {"tracking": "magic"})
    p, rest = DriverParams.split({"setpoint_timeout_s": 0.2, "host": "x"}, "here")
    assert p.setpoint_timeout_s == 0.2 and rest == {"host": "x"}


def test_stream_timing_flags_reach_the_driver_params_over_the_robot_file():
    """``--setpoint-timeout-s`` / ``--extrapolate-max-s`` / ``--state-rate-hz`` of every driver
    process: given, they override the robot file (ur5: extrapolate_max_s 0.06); out of range,
    the build says which."""
    from drivers import sim_arm, yam_arm

    d = sim_arm.build(sim_arm._parser().parse_args(["--rig", "ur5_yam", "--arm", "manip"]))
    assert (d.params.setpoint_timeout_s, d.params.extrapolate_max_s) == (0.1, 0.06)
    argv = ["--rig", "ur5_yam", "--arm", "manip", "--setpoint-timeout-s", "0.3", "--extrapolate-max-s", "0.15"]
    d = sim_arm.build(sim_arm._parser().parse_args(argv))
    assert (d.params.setpoint_timeout_s, d.params.extrapolate_max_s) == (0.3, 0.15)
    neck = ["--rig", "ur5_yam", "--arm", "neck"]
    assert yam_arm.build(yam_arm._parser().parse_args(neck)).params.state_rate_hz == 0.0  # native rate
    assert yam_arm.build(yam_arm._parser().parse_args([*neck, "--state-rate-hz", "100"])).params.state_rate_hz == 100.0
    with pytest.raises(DriverError, match=r"'extrapolate_max_s' = 2.0 outside \[0.0, 1.0\]"):
        yam_arm.build(yam_arm._parser().parse_args(["--rig", "ur5_yam", "--arm", "neck", "--extrapolate-max-s", "2"]))


def test_stop_ramp_is_jerk_limited_and_synchronised():
    P = 0.002
    ramp = StopRamp(2, P, [2, 2], [4, 4], [40, 40])
    ramp.start(np.zeros(2), np.array([0.8, -0.4]), np.zeros(2))
    out = []
    while ramp.active:
        out.append(ramp.step())
    dq = np.array([o[1] for o in out])
    ddq = np.array([o[2] for o in out])
    assert out[-1][3] and np.all(dq[-1] == 0)
    assert np.all(np.abs(ddq) <= 4 + 1e-9) and np.all(np.abs(np.diff(ddq, axis=0)) / P <= 40 * (1 + 1e-6))
    assert np.all(np.diff(np.abs(dq), axis=0) <= 1e-12)
    np.testing.assert_allclose(dq[:, 1] / dq[0, 1], dq[:, 0] / dq[0, 0], atol=1e-6)  # straight-line stop


@pytest.mark.parametrize("tracking", ["exact", "first_order"])
def test_sim_arm_moves_toward_the_command_within_its_limits(tracking):
    d = SimArmDriver(UR5, "manip", BUS, {"tracking": tracking})
    d.hw_connect()
    target = d.hw_read()[0].copy()
    target[0] += 0.3  # far beyond one period's reach: the velocity limit binds
    qs, vs = [], []
    for _ in range(800):
        d.hw_write(target, np.zeros(6), np.zeros(6), 0.02)
        q, dq, _, grip = d.hw_read()
        qs.append(q[0])
        vs.append(dq[0])
    qs, vs = np.array(qs), np.array(vs)
    assert np.abs(vs).max() <= UR5.v_max_rad_s[0] + 1e-9 and grip == pytest.approx(0.02)
    if tracking == "exact":
        assert np.all(qs <= target[0] + 1e-12) and qs[-1] == pytest.approx(target[0])  # never overshoots
    else:
        assert np.abs(np.diff(vs)).max() <= UR5.a_max_rad_s2[0] * 3 * d.period_s + 1e-9
        assert abs(qs[-1] - target[0]) < 0.02


def _write_log(path, q_cmd, period_s=0.002):
    rows = [{"type": "header", "arm": "manip", "robot": "ur5", "driver_kind": "sim",
             "joint_names": UR5.joint_names, "period_s": period_s, "t0_ns": 0}]
    for i, q in enumerate(q_cmd):
        rows.append({"type": "cmd", "t_ns": int(i * period_s * 1e9), "tick": i, "seq": i, "plan_id": -1,
                     "src": "setpoint", "t_sp_ns": 0, "q_cmd": list(q), "dq_cmd": [0.0] * 6, "ddq_cmd": [0.0] * 6,
                     "gripper_cmd": None, "t_meas_ns": 0, "q_meas": list(q), "dq_meas": [0.0] * 6,
                     "gripper_meas": None, "mode": "tracking", "clamped": False})
    path.write_text("\n".join(json.dumps(r) for r in rows) + '\n{"type": "cmd", "t_ns')  # torn last line


def test_check_limits_reports_velocity_and_acceleration(tmp_path):
    t = np.arange(200) * 0.002
    q = np.tile(UR5.q_home_rad, (200, 1))
    q[:, 0] += 0.5 * np.maximum(t - 0.1, 0) ** 2 * 2.0  # a = 2 rad/s^2 from 0.1 s: fine
    _write_log(tmp_path / "ok.jsonl", q)
    log = load_sim_log(tmp_path / "ok.jsonl")
    assert len(log["t_ns"]) == 200 and check_limits(log, UR5) == []
    q[100:, 1] += 0.01  # a step: 5 rad/s for one period, huge acceleration
    _write_log(tmp_path / "bad.jsonl", q)
    v = check_limits(load_sim_log(tmp_path / "bad.jsonl"), UR5)
    assert any(x.startswith("velocity of joint 'shoulder_lift_joint'") for x in v)
    assert any(x.startswith("acceleration of joint 'shoulder_lift_joint'") for x in v)


def _sp(seq: int, t_s: float, q, dq, ddq, plan_id: int = 1):
    from agrt.bus.messages import Setpoint

    t_ns = int(t_s * 1e9)
    return Setpoint("manip", seq, t_ns, t_ns + 50_000_000, np.asarray(q, float), np.asarray(dq, float),
                    np.asarray(ddq, float), None, plan_id)


def test_a_stall_inside_a_tick_skips_the_missed_ticks():
    """The process preempted between the tick's deadline and its setpoint intake (measured in
    the hardware-fakes test under load: 69 ms in a UR driver's read): ``catch_up`` moves the tick
    to the deadline due now, so the setpoints that arrived meanwhile are not 'from the future'."""
    import time

    loop = RateLoop(500.0)
    loop.wait()
    assert loop.wait() == 1 and loop.catch_up() == 1 and loop.overruns == 0  # no stall: unchanged
    time.sleep(0.03)
    t_before_ns = time.time_ns()
    tick = loop.catch_up()
    t_sched_ns = loop.scheduled_ns()
    assert tick >= 15 and loop.overruns == tick - 1, (tick, loop.overruns)
    # the scheduled time is the latest deadline passed: at most one 2 ms period before the call
    assert t_before_ns - 2_100_000 < t_sched_ns <= time.time_ns(), (t_before_ns - t_sched_ns) / 1e6
    assert loop.wait() == tick + 1  # and the grid goes on from there


def test_a_late_setpoint_is_extrapolated_along_its_acceleration_ramp_up_to_a_max():
    """Constant-jerk profile a(t) = j t: the sample 8 ms after the last setpoint follows the
    ramp (constant acceleration would be off by j tau^3 / 6), and stops ramping at a_max."""
    d = SimArmDriver(UR5, "manip", BUS, {})
    z, j = np.zeros(6), np.array([100.0, -100.0, 0, 0, 0, 0])  # rad/s³ (UR5 j_max is higher)

    def state(t):  # q, dq, ddq of a(t) = j t from rest
        return j * t ** 3 / 6, j * t ** 2 / 2, j * t

    prev, cur = _sp(1, 0.010, *state(0.010)), _sp(2, 0.012, *state(0.012))
    jerk = d._jerk_between(prev, cur)
    np.testing.assert_allclose(jerk, j, rtol=1e-9)
    q, dq, ddq = d._sample(cur, int(0.020 * 1e9), jerk)
    q_true, dq_true, ddq_true = state(0.020)
    np.testing.assert_allclose(q, q_true, atol=1e-12)
    np.testing.assert_allclose(ddq, ddq_true, atol=1e-9)
    q_const, _, _ = d._sample(cur, int(0.020 * 1e9), z)
    assert np.abs(q_const - q_true).max() > 50 * np.abs(q - q_true).max() + 1e-9
    # near a_max the ramp ends at the limit; another plan or a stale pair gives no jerk
    a_max = UR5.a_max_rad_s2
    high = _sp(3, 0.1, z, z, a_max - 0.1)
    _, _, ddq = d._sample(high, int(0.2 * 1e9), np.full(6, 100.0))
    np.testing.assert_allclose(ddq, a_max, atol=1e-9)
    # a long extrapolation follows the ramp for JERK_HORIZON_S only, then holds the acceleration
    from drivers.tracking import JERK_HORIZON_S

    _, _, ddq = d._sample(cur, int((0.012 + 0.05) * 1e9), jerk)
    np.testing.assert_allclose(ddq, j * (0.012 + JERK_HORIZON_S), atol=1e-9)
    assert not d._jerk_between(prev, _sp(4, 0.012, *state(0.012), plan_id=2)).any()
    assert not d._jerk_between(prev, _sp(5, 0.2, *state(0.2))).any()


class _ManualClock(timing.Clock):
    """The installed clock the driver's tracking code reads, set by hand (bus and loop time)."""

    t_ns = 0

    def now_ns(self) -> int:
        return self.t_ns

    def monotonic_ns(self) -> int:
        return self.t_ns

    def sleep_until_monotonic_ns(self, t_ns: int, spin_ns: int = 0) -> None:
        self.t_ns = max(self.t_ns, t_ns)

    def wait_for(self, cond, predicate, timeout_s: float) -> bool:
        return predicate()


def _jerk_profile(t_s: float, j: float = 120.0) -> tuple[float, float, float]:
    """(q, dq, ddq) of a streamer-like profile: rest, +j for 24 ms, hold, -j for 48 ms, hold, +j."""
    q = v = a = 0.0
    for dur, jj in ((0.5, 0), (0.024, j), (0.05, 0), (0.048, -j), (0.05, 0), (0.024, j), (9.0, 0)):
        h = min(dur, t_s)
        q, v, a = q + v * h + a * h * h / 2 + jj * h ** 3 / 6, v + a * h + jj * h * h / 2, a + jj * h
        t_s -= h
        if t_s <= 0:
            break
    return q, v, a


def _replay_with_gap(monkeypatch, robot, gap_start_s: float, gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Driver ticks (UR5 2 ms, Rizon 4 10 ms) over 2 s of 500 Hz setpoints of _jerk_profile on
    two joints, none arriving during the gap; returns (applied q (N, n), true q (N, n))."""
    from drivers.servo import Command

    clock = _ManualClock()
    monkeypatch.setattr(timing.clock, "_current", clock)
    d = SimArmDriver(robot, "manip", BUS, {})
    n = robot.dof
    q0, axis = robot.q_home_rad.copy(), np.r_[1.0, -0.7, np.zeros(n - 2)]
    d._enabled, d.cmd = True, Command(q0.copy(), np.zeros(n), np.zeros(n), None)
    period_ns, t0_ns, t_sp, seq = int(d.period_s * 1e9), 10**10, 0, 0
    q_out, q_true = [], []
    for tick in range(1, int(2e9 // period_ns)):
        t_tick = tick * period_ns
        while t_sp + 2_000_000 <= t_tick + 1_000_000:  # each setpoint one tick ahead of its arrival
            t_sp += 2_000_000
            if not gap_start_s * 1e9 <= t_sp < (gap_start_s + gap_s) * 1e9:
                p = _jerk_profile(t_sp / 1e9)
                seq += 1
                d._intake(Setpoint("manip", seq, t0_ns + t_sp, t0_ns + t_sp + 10**10,
                                   q0 + axis * p[0], axis * p[1], axis * p[2], None, 1))
        clock.t_ns = t0_ns + t_tick + 300_000
        q_out.append(d._step(tick, t0_ns + t_tick).q_rad.copy())
        q_true.append(q0 + axis * _jerk_profile(t_tick / 1e9)[0])
    return np.array(q_out), np.array(q_true)


def _acc_10ms(q: np.ndarray, period_s: float) -> float:
    w = int(round(0.01 / period_s))
    v = (q[w:] - q[:-w]) / (w * period_s)
    return float(np.abs((v[w:] - v[:-w]) / (w * period_s)).max())


@pytest.mark.parametrize("robot", ["ur5", "flexiv_rizon4"])
@pytest.mark.parametrize("gap_start_s, gap_s", [(0.500, 0.03), (0.570, 0.03), (0.600, 0.03)])
def test_a_stream_resuming_after_a_gap_is_blended_in_within_the_limits(monkeypatch, robot, gap_start_s, gap_s):
    """Setpoints missing for 30 ms in a jerk phase: extrapolated at constant acceleration past
    JERK_HORIZON_S, the command is off by up to 0.5 mrad / 0.03 rad/s when the stream resumes.
    Stepping onto it read as up to 10.4 rad/s² over 10 ms on a UR5, 5.4 on a Rizon 4 (the
    profile peaks at 2.88). Blended in with the acceleration the stream leaves: within the limit
    (UR5 4.0, Rizon 4 3.0 rad/s²); the price is a transient offset from the stream, up to 5.5 mrad
    here where the profile leaves the Rizon 4 only 4 % of a_max; gone afterwards."""
    import drivers.tracking as tracking

    cfg = load_robot(robot)
    period_s = 1.0 / cfg.native_rate_hz
    q, q_true = _replay_with_gap(monkeypatch, cfg, gap_start_s, gap_s)
    peak, a_max = _acc_10ms(q_true, period_s), float(cfg.a_max_rad_s2[0])
    assert peak == pytest.approx(2.88, abs=0.01)
    monkeypatch.setattr(tracking, "RESYNC_MAX_RAD", -1.0)  # every re-sync stepped, as before
    q_step, _ = _replay_with_gap(monkeypatch, cfg, gap_start_s, gap_s)
    print(f"{robot} gap at {gap_start_s} s: 10 ms acceleration profile {peak:.2f}, blended {_acc_10ms(q, period_s):.3f}, "
          f"stepped {_acc_10ms(q_step, period_s):.2f} rad/s²; offset up to {np.abs(q - q_true).max() * 1e3:.2f} mrad")
    assert _acc_10ms(q, period_s) <= a_max * 1.01
    assert np.abs(q - q_true).max() < 6e-3  # rad, during the gap and the blend
    np.testing.assert_allclose(q[-20:], q_true[-20:], atol=1e-8)  # nothing left after it
