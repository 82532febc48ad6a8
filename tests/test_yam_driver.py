"""YAM driver (drivers.yam_arm) against simulated Damiao motors (drivers.fakes.damiao_bus).

The hardware boundary is the CAN bus: the driver talks python-can ``virtual`` to seven
simulated motors that decode its frames bit-exactly; what they received is read back.
"""

from __future__ import annotations

import itertools
import logging
import os
import time
from contextlib import contextmanager

import can
import numpy as np
import pytest

from agrt.config import load_robot
from agrt.errors import DriverError
from drivers import damiao as dm
from drivers.fakes.damiao_bus import DamiaoBus, yam_motors
from drivers.fakes.damiao_sim import SimMotor
from drivers.sim_log import load_sim_log
from drivers.yam_arm import YamArmDriver
from test_driver_contract import TOLERANT, DriverSpec, Harness, cosine_move

ROBOT = load_robot("yam")
HOME7 = [float(x) for x in ROBOT.q_home_rad] + [0.0]
_n = itertools.count()


def _channel() -> str:
    return f"yamtest-{os.getpid()}-{next(_n)}"


def _driver(bus_cfg, channel: str, **params) -> YamArmDriver:
    return YamArmDriver(ROBOT, "manip", bus_cfg, {"interface": "virtual", "channel": channel, **params})


@contextmanager
def harness(bus_cfg, tmp_path, params=None):
    """The contract harness (zenoh, setpoints, states) around the driver and its simulated motors."""
    box: dict = {}

    def make(robot, bus, log_path, p):
        ch = _channel()
        box["sim"] = DamiaoBus(ch, yam_motors(HOME7))
        return YamArmDriver(robot, "manip", bus, {"interface": "virtual", "channel": ch, "feedback_timeout_s": 0.25,
                                                  **p}, log_path=log_path)  # tolerate test-process stalls

    def commands(driver, log_path):
        driver.flush_log()
        return load_sim_log(log_path)

    spec = DriverSpec("yam", "yam", make, commands, None, teardown=lambda d: box["sim"].close())
    with Harness(spec, bus_cfg, tmp_path, {**TOLERANT, **(params or {})}) as h:
        h.deadline_s = 0.1
        yield h, box["sim"]


# ---------------------------------------------------------------------- connect
def test_wrong_channel_names_it(bus_cfg):
    d = YamArmDriver(ROBOT, "manip", bus_cfg, {"interface": "socketcan", "channel": "cannope9"})
    with pytest.raises(DriverError, match=r"socketcan.*'cannope9'.*ip link set cannope9 up"):
        d.hw_connect()


def test_missing_motor_is_named(bus_cfg):
    ch = _channel()
    with DamiaoBus(ch, yam_motors(HOME7)) as sim:
        sim.set_silent(0x07)
        d = _driver(bus_cfg, ch, connect_timeout_s=0.1)
        with pytest.raises(DriverError, match=r"no feedback from motor 0x07 \(gripper, DM4310\)"):
            d.hw_connect()


def test_all_seven_motors_are_commanded_and_the_gripper_motor_is_held(bus_cfg):
    ch = _channel()
    with DamiaoBus(ch, yam_motors(HOME7[:6] + [1.0])) as sim:
        d = _driver(bus_cfg, ch)
        d.hw_connect()
        try:
            q, _, _, grip = d.hw_read()
            assert grip is None  # yam.yaml has no gripper: the 7th motor is held, not exposed
            np.testing.assert_allclose(q, ROBOT.q_home_rad, atol=dm.position_quantum_rad(dm.MOTOR_TYPES["DM4340"]))
            d.hw_enable()
            target = q + np.array([0.01, 0, 0, 0, 0, -0.01])
            for _ in range(3):
                d.hw_write(target, np.zeros(6), np.zeros(6), None)
                time.sleep(0.005)
            time.sleep(0.02)
            for m, tgt in zip(dm.YAM_CHAIN, list(target) + [1.0]):
                last = sim.records(m.can_id)[-1]
                assert last.applied, m.name
                assert last.cmd.p_rad == pytest.approx(tgt, abs=0.0004), m.name  # one 16-bit quantum
                assert (last.cmd.kp, last.cmd.kd) == (pytest.approx(m.kp, abs=0.13), pytest.approx(m.kd, abs=0.002))
        finally:
            d.hw_disable()
            d.hw_close()
    assert all(not en for _, _, _, en in sim.snapshot().values())


# ---------------------------------------------------------------------- the fake motor
def test_fake_motor_times_out_after_400_ms_and_needs_clear_error():
    m = SimMotor(1, "DM4340", 0.5, t_s=0.0)
    m.on_frame(dm.ENABLE, 0.0)
    hold = dm.pack_mit(dm.MitCommand(0.5, 0.0, 80.0, 5.0, 0.0), m.mt)
    m.on_frame(hold, 0.01)
    m.advance(0.40)
    assert m.enabled and m.status == dm.STATUS_ENABLED
    fb = dm.unpack_feedback(m.feedback(), m.mt)
    assert fb.status == dm.STATUS_ENABLED
    m.advance(0.42)
    assert not m.enabled and m.status == dm.STATUS_TIMEOUT
    reply = dm.unpack_feedback(m.on_frame(hold, 0.43), m.mt)
    assert reply.status == dm.STATUS_TIMEOUT and not m.records[-1].applied
    m.on_frame(dm.ENABLE, 0.44)
    assert not m.enabled  # refused while the error is latched
    m.on_frame(dm.CLEAR_ERROR, 0.45)
    m.on_frame(dm.ENABLE, 0.46)
    assert m.enabled and m.status == dm.STATUS_ENABLED


def test_fake_bus_times_out_without_traffic():
    ch = _channel()
    with DamiaoBus(ch, yam_motors(HOME7)) as sim, can.Bus(interface="virtual", channel=ch) as host:
        host.send(can.Message(arbitration_id=0x02, data=dm.ENABLE, is_extended_id=False))
        fb = host.recv(1.0)
        assert fb.arbitration_id == 0x12 and dm.unpack_feedback(bytes(fb.data), dm.MOTOR_TYPES["DM4340"]).status == 1
        time.sleep(0.3)
        assert sim.snapshot()[2][2] == dm.STATUS_ENABLED
        time.sleep(0.2)
        assert sim.snapshot()[2][2:] == (dm.STATUS_TIMEOUT, False)


def test_fake_pd_joint_settles_on_the_commanded_position():
    m = SimMotor(4, "DM4310", 0.0, t_s=0.0)
    m.on_frame(dm.ENABLE, 0.0)
    cmd = dm.pack_mit(dm.MitCommand(0.2, 0.0, 10.0, 1.5, 0.0), m.mt)
    for k in range(1, 300):  # 1.2 s at 250 Hz
        m.on_frame(cmd, k * 0.004)
    goal = dm.unpack_mit(cmd, m.mt)
    assert m.p == pytest.approx(goal.p_rad + goal.kd * goal.v_rad_s / goal.kp + goal.t_ff_nm / goal.kp, abs=1e-4)
    assert abs(m.v) < 1e-3


# ---------------------------------------------------------------------- faults while running
def test_motor_error_mid_motion_faults_naming_it_and_others_hold(bus_cfg, tmp_path):
    with harness(bus_cfg, tmp_path) as (h, sim):
        q0 = h.enable()
        dq = np.zeros(6)
        dq[0] = 0.1
        h.stream(cosine_move(q0, dq, 0.4), 0.2, deadline_s=0.1)
        sim.inject_error(0x03, 0xA)
        st = h.wait_state(lambda s: s.mode == "fault", 1.0)
        assert "motor 0x03 (joint3, DM4340) reports over-current (0xA)" in st.faults[0]
        time.sleep(0.3)
        rec = sim.records(0x01)[-10:]
        assert all(r.applied for r in rec) and len({r.cmd.p_rad for r in rec}) == 1  # joint1 held, not limp
        assert not sim.records(0x03)[-1].applied
        rep = h.control("clear_fault")
        assert rep.ok, rep
        time.sleep(0.05)
        assert sim.snapshot()[3][2:] == (dm.STATUS_ENABLED, True)  # cleared and re-enabled in place


def test_over_temperature_faults_and_warning_only_logs(bus_cfg, tmp_path, caplog):
    with harness(bus_cfg, tmp_path) as (h, sim):
        h.enable()
        with caplog.at_level(logging.WARNING, logger="drivers.yam_arm"):
            sim.set_temperature(0x05, 62, 40)
            time.sleep(0.1)
        assert h.last.mode == "idle" and any("motor 0x05" in r.message and "hot" in r.message for r in caplog.records)
        assert h.driver.temperatures_c()["joint5"] == (62, 40)
        sim.set_temperature(0x04, 50, 81)
        st = h.wait_state(lambda s: s.mode == "fault", 1.0)
        assert "motor 0x04 (joint4, DM4310) over temperature" in st.faults[0] and "rotor 81 degC" in st.faults[0]


def test_silent_motor_while_enabled_faults_naming_it(bus_cfg, tmp_path):
    with harness(bus_cfg, tmp_path) as (h, sim):
        h.enable()
        sim.set_silent(0x06)
        st = h.wait_state(lambda s: s.mode == "fault", 1.0)
        assert "motor 0x06 (joint6, DM4310) sent no feedback" in st.faults[0]


def test_holds_with_gains_after_the_stream_stops_and_keeps_motors_alive(bus_cfg, tmp_path):
    with harness(bus_cfg, tmp_path) as (h, sim):
        q0 = h.enable()
        dq = np.zeros(6)
        dq[1] = 0.08
        h.stream(cosine_move(q0, dq, 0.4), 0.25, deadline_s=0.1)  # stops mid-motion
        t_last = time.monotonic()
        st = h.wait_state(lambda s: s.mode == "holding", 2.0)
        time.sleep(0.6)  # longer than the motors' 400 ms timeout
        assert h.last.mode == "holding" and not any("reports" in f for f in h.last.faults)
        rec = [r for r in sim.records(0x02) if r.t_s > t_last + 0.45]
        assert len(rec) > 20 and all(r.applied for r in rec)
        assert len({round(r.cmd.p_rad, 9) for r in rec}) == 1  # one held target ...
        assert rec[-1].cmd.kp == pytest.approx(80.0, abs=0.13)  # ... with the table's stiffness
        np.testing.assert_allclose(h.last.q_rad, st.q_rad, atol=0.002)
        assert all(s[2:] == (dm.STATUS_ENABLED, True) for s in sim.snapshot().values())


def test_disable_ramps_stiffness_down_then_disables(bus_cfg, tmp_path):
    with harness(bus_cfg, tmp_path) as (h, sim):
        h.enable()
        t0 = time.monotonic()
        rep = h.control("disable")
        assert rep.ok and rep.mode == "disabled"
        kp = [r.cmd.kp for r in sim.records(0x01) if r.t_s > t0]
        assert kp[0] > 70 and kp[-1] == 0.0 and np.all(np.diff(kp) <= 1e-9)
        assert sim.specials(0x01)[-1][1] == "disable"
        assert all(not en for _, _, _, en in sim.snapshot().values())


def test_gripper_motor_is_exposed_when_the_config_has_a_gripper(bus_cfg):
    from agrt.config.robot import GripperConfig

    robot = ROBOT.model_copy(update={"gripper": GripperConfig(kind="yam_linear", open_width_m=0.0475,
                                                              max_speed_m_s=0.1)})
    ch = _channel()
    with DamiaoBus(ch, yam_motors(HOME7[:6] + [6.57 / 2])) as sim:
        d = YamArmDriver(robot, "manip", bus_cfg, {"interface": "virtual", "channel": ch})
        d.hw_connect()
        try:
            q, _, _, width_m = d.hw_read()
            assert width_m == pytest.approx(0.0475 / 2, abs=1e-4)  # motor rad mapped linearly onto the width
            d.hw_enable()
            step_rad = 0.1 / 0.0475 * 6.57 * d.period_s  # max speed per period, in motor radians
            for _ in range(4):
                d.hw_write(q, np.zeros(6), np.zeros(6), 0.0475)
            time.sleep(0.02)
            targets = [r.cmd.p_rad for r in sim.records(0x07) if r.applied][-4:]
            np.testing.assert_allclose(np.diff(targets), step_rad, atol=0.0005)  # rate-limited, not a jump
        finally:
            d.hw_disable()
            d.hw_close()
