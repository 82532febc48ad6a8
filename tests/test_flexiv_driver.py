"""Flexiv driver specifics on the fake flexivrdk: versions, serials, faults, e-stop, gripper, stalls.

The contract itself (tracking, deadlines, watchdog, process) runs in tests/test_driver_contract.py.
Hook-level tests call the driver's hardware hooks directly (no bus); the rest run the whole
driver over zenoh loopback through the contract's Harness.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from agrt.config import load_robot
from agrt.errors import DriverError
from test_driver_contract import TOLERANT, DriverSpec, Harness, cosine_move  # first: it loads the specs

from contract_spec_flexiv import SERIAL, _teardown, commands, load_fake, make_driver  # noqa: I001

ROBOT = load_robot("flexiv_rizon4")


@pytest.fixture(autouse=True)
def _reset_fake():
    yield
    if "flexivrdk" in sys.modules and getattr(sys.modules["flexivrdk"], "IS_FAKE", False):
        sys.modules["flexivrdk"].fake.reset()


def _calls(sim) -> list[str]:
    return [name for _, name, _ in sim.calls]


def _harness(bus_cfg, tmp_path, setup=None, params=None) -> Harness:
    def make(robot, bus, _log, p):
        driver, _, sim = make_driver(robot, bus, p)
        if setup is not None:
            setup(sim)
        return driver

    spec = DriverSpec("flexiv", "flexiv_rizon4", make, commands, None, teardown=_teardown)
    return Harness(spec, bus_cfg, tmp_path, {**TOLERANT, **(params or {})})


# ---------------------------------------------------------------------- versions and connect
@pytest.mark.parametrize("version", ["1.9", "2.0"])
def test_supported_versions_connect_enable_and_stream(version, bus_cfg):
    driver, fk, sim = make_driver(ROBOT, bus_cfg, version=version)
    assert fk.__version__.startswith(version)
    driver.hw_connect()
    q, dq, tau, grip = driver.hw_read()
    np.testing.assert_array_equal(q, ROBOT.q_home_rad)
    np.testing.assert_allclose(tau, sim.measure()[2])  # efforts are the robot's joint torques
    assert grip == pytest.approx(ROBOT.gripper.open_width_m)
    driver.hw_enable()
    assert _calls(sim)[-2:] == ["Enable", "SwitchMode"] and sim.mode == int(fk.Mode.NRT_JOINT_POSITION)
    target = q.copy()
    target[0] += 0.01
    z = np.zeros(7)
    for _ in range(30):
        driver.hw_write(target, z, z, None)
        time.sleep(0.01)
    assert len(sim.sent) == 30
    last = sim.sent[-1]
    np.testing.assert_array_equal(last["dq_max"], ROBOT.v_max_rad_s)  # the config's bounds
    np.testing.assert_array_equal(last["ddq_max"], ROBOT.a_max_rad_s2)
    np.testing.assert_allclose(driver.hw_read()[0], target, atol=1e-9)
    driver.hw_disable()
    assert _calls(sim)[-1] == "Stop" and sim.mode == 1  # IDLE
    driver.hw_close()


def test_rdk_21_refuses_a_rizon_before_asking_the_sdk(bus_cfg):
    driver, fk, sim = make_driver(ROBOT, bus_cfg, version="2.1")
    with pytest.raises(DriverError) as e:
        driver.hw_connect()
    msg = str(e.value)
    assert "2.1.0 does not support Rizon" in msg and SERIAL in msg and "flexivrdk==2.0.0" in msg
    assert sim.clients == 0
    with pytest.raises(RuntimeError, match=r"Product model \[Rizon4\] is not supported"):
        fk.Robot(SERIAL)  # what the SDK itself would have said


def test_wrong_or_malformed_serial_is_a_clear_error(bus_cfg):
    driver, _, _ = make_driver(ROBOT, bus_cfg, {"robot_sn": "Rizon4-999999"})
    with pytest.raises(DriverError, match=r"cannot connect to robot 'Rizon4-999999' with flexivrdk 2\.0\.0.*"
                                          r"serial number"):
        driver.hw_connect()
    driver, _, _ = make_driver(ROBOT, bus_cfg, {"robot_sn": "Enlight-L-123456"})
    with pytest.raises(DriverError, match=r"serial number 'Enlight-L-123456' rejected .*e\.g\. Rizon4-123456"):
        driver.hw_connect()
    with pytest.raises(DriverError, match=r"param 'robot_sn'.*required"):
        make_driver(ROBOT, bus_cfg, {"robot_sn": None})


def test_missing_package_says_which_pythons_and_what_to_install(bus_cfg, monkeypatch):
    driver, _, _ = make_driver(ROBOT, bus_cfg)
    monkeypatch.setitem(sys.modules, "flexivrdk", None)  # import fails as when not installed
    with pytest.raises(DriverError) as e:
        driver.hw_connect()
    msg = str(e.value)
    assert f"Python {sys.version_info.major}.{sys.version_info.minor}" in msg
    assert "3.10 and 3.12" in msg and "pip install 'flexivrdk==2.0.0'" in msg and "2.1" in msg


def test_config_limits_wider_than_the_robots_are_refused(bus_cfg):
    driver, _, sim = make_driver(ROBOT, bus_cfg)
    sim.q_max[3] = ROBOT.q_max_rad[3] - 0.1  # the robot's software limit is tighter than the config
    with pytest.raises(DriverError, match=r"joint 'joint4'.*allows only.*tighten the config"):
        driver.hw_connect()


# ---------------------------------------------------------------------- faults and e-stop
def test_fault_at_connect_is_cleared(bus_cfg):
    driver, _, sim = make_driver(ROBOT, bus_cfg)
    sim.inject_fault("joint 3 over temperature")
    driver.hw_connect()
    assert "ClearFault" in _calls(sim) and sim.fault is None and driver.mode == "disabled"
    driver.hw_enable()
    assert sim.operational()
    driver.hw_close()


def test_fault_that_does_not_clear_is_reported_and_blocks_enable(bus_cfg, tmp_path):
    with _harness(bus_cfg, tmp_path, lambda sim: sim.inject_fault("encoder error", critical=True,
                                                                  clearable=False)) as h:
        st = h.wait_state(lambda s: s.mode == "fault")
        assert "ClearFault did not clear it" in st.faults[0] and "CRITICAL_FAULT" in st.faults[0]
        rep = h.control("enable")
        assert not rep.ok and "fault latched" in rep.message
        rep = h.control("clear_fault")
        assert not rep.ok and "not cleared within" in rep.message and rep.mode == "fault"
        assert h.driver.sim.sent == [] and _calls(h.driver.sim).count("Enable") == 0


def test_estop_engaged_at_start_means_no_motion_until_released_and_cleared(bus_cfg, tmp_path):
    with _harness(bus_cfg, tmp_path, lambda sim: sim.press_estop()) as h:
        sim = h.driver.sim
        st = h.wait_state(lambda s: s.mode == "fault")
        assert "e-stop engaged" in st.faults[0] and "ESTOP_NOT_RELEASED" in st.faults[0]
        assert not h.control("enable").ok
        rep = h.control("clear_fault")
        assert not rep.ok and "still engaged" in rep.message
        assert sim.sent == [] and "Enable" not in _calls(sim)
        sim.release_estop()
        assert h.control("clear_fault").ok
        q0 = h.enable()
        np.testing.assert_array_equal(q0, ROBOT.q_home_rad)
        sp = h.send(q0)
        h.wait_state(lambda s: s.last_applied_seq == sp.seq)
        assert len(sim.sent) > 0


def test_fault_mid_motion_stops_commanding_and_clear_fault_resumes_where_it_stopped(bus_cfg, tmp_path):
    with _harness(bus_cfg, tmp_path) as h:
        sim = h.driver.sim
        q0 = h.enable()
        dq_total = np.zeros(7)
        dq_total[0] = 0.3
        plan = cosine_move(q0, dq_total, 1.0)
        h.stream(plan, 0.4, rate_hz=100.0, deadline_s=0.1)
        sim.inject_fault("joint 1 collision detected")
        st = h.wait_state(lambda s: s.mode == "fault", 1.0)
        assert "reports a fault (status MINOR_FAULT)" in st.faults[0]
        n_sent = len(sim.sent)
        time.sleep(0.1)
        assert len(sim.sent) == n_sent  # nothing is sent to a faulted robot
        q_stop = h.last.q_rad.copy()
        assert 0.01 < q_stop[0] - q0[0] < 0.3
        rep = h.control("clear_fault")
        assert rep.ok and rep.mode == "holding", rep
        assert _calls(sim).count("Enable") == 2 and sim.operational()
        time.sleep(0.1)
        np.testing.assert_allclose(h.last.q_rad, q_stop, atol=1e-9)  # holds where it stopped
        sp = h.send(q_stop, seq=1)
        h.wait_state(lambda s: s.last_applied_seq == sp.seq and s.mode == "tracking")


def test_stalled_loop_stops_a_moving_robot(bus_cfg):
    driver, _, sim = make_driver(ROBOT, bus_cfg, {"stall_stop_s": 0.05})
    driver.hw_connect()
    driver.hw_enable()
    q = driver.hw_read()[0]
    dq = np.zeros(7)
    dq[0] = 0.2
    driver.hw_write(q, dq, np.zeros(7), None)  # then nothing more: the loop "stalls"
    t0 = time.monotonic()
    while sim.mode != 1 and time.monotonic() - t0 < 1.0:  # Stop blocks until at rest, then IDLE
        time.sleep(0.005)
    assert "Stop" in _calls(sim) and sim.mode == 1 and not np.any(sim.dq)
    assert driver.mode == "fault"
    driver.hw_write(q, np.zeros(7), np.zeros(7), None)
    assert len(sim.sent) == 1  # nothing more reaches the stopped robot
    driver.hw_close()


# ---------------------------------------------------------------------- gripper
def test_gripper_moves_by_width_speed_force_and_only_on_change(bus_cfg):
    driver, _, sim = make_driver(ROBOT, bus_cfg, {"gripper_force_n": 15.0})
    driver.hw_connect()
    assert sim.gripper.enabled == "Flexiv-GN01"
    driver.hw_enable()
    q, z = driver.hw_read()[0], np.zeros(7)
    for _ in range(3):
        driver.hw_write(q, z, z, 0.05)
    driver.hw_write(q, z, z, 0.2)  # beyond the gripper's max width: clipped
    moves = [args for _, name, args in sim.calls if name == "Gripper.Move"]
    assert moves == [(0.05, ROBOT.gripper.max_speed_m_s, 15.0), (0.085, ROBOT.gripper.max_speed_m_s, 15.0)]
    driver.hw_write(q, z, z, 0.05)
    t0 = time.monotonic()
    while driver.hw_read()[3] > 0.05 + 1e-9 and time.monotonic() - t0 < 2.0:
        time.sleep(0.01)
    assert driver.hw_read()[3] == pytest.approx(0.05)
    assert time.monotonic() - t0 >= 0.035 / ROBOT.gripper.max_speed_m_s - 0.05
    driver.hw_close()


def test_unknown_gripper_name_is_a_clear_error(bus_cfg):
    driver, _, _ = make_driver(ROBOT, bus_cfg, {"gripper_name": "NoSuchGripper"})
    with pytest.raises(DriverError, match=r"gripper 'NoSuchGripper'.*device list"):
        driver.hw_connect()


def test_fake_is_marked_and_never_the_real_sdk():
    fk = load_fake("2.0")
    assert fk.IS_FAKE is True and fk.__version__ == "2.0.0"
    assert not hasattr(load_fake("1.9"), "JointGroup")
    assert hasattr(load_fake("2.1").Robot, "ServoOn")
