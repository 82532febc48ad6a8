"""ur_rtde driver on bad input and hardware faults: the real ur_rtde clients against the fake
UR controller process (drivers.fakes.ur_controller), a real zenoh loopback bus."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from agrt.bus.messages import ArmState, ControlReply, ControlRequest, Setpoint
from agrt.bus.session import Bus
from agrt.timing import now_ns
from agrt.config import load_robot
from agrt.errors import DriverError
from drivers.fakes.ur_controller import free_loopback_host
from drivers.fakes.ur_process import FakeURProcess
from drivers.robotiq_socket import pos_to_width, width_to_pos
from drivers.ur_rtde_arm import URRtdeDriver

ARM = "manip"
ROBOT = load_robot("ur5")
PARAMS = {"stale_data_s": 0.3, "setpoint_timeout_s": 0.3, "extrapolate_max_s": 0.1}  # see contract_spec_ur5


def driver(bus_cfg, host: str, **params) -> URRtdeDriver:
    return URRtdeDriver(ROBOT, ARM, bus_cfg, {"host": host, **PARAMS, **params})


class Rig:
    """A started driver on a fake controller, a tool bus session that watches and commands it."""

    def __init__(self, bus_cfg):
        self.fake = FakeURProcess(ROBOT.q_home_rad)
        self.drv = driver(bus_cfg, self.fake.host)
        self.states: list[ArmState] = []
        self.seq = 0
        self.drv.start()
        self.tool = Bus(bus_cfg, "tool")
        self.tool.subscribe(self.tool.keys.state(ARM), ArmState, self.states.append)
        self.pub = self.tool.publisher(self.tool.keys.setpoint(ARM), realtime=True)

    def close(self) -> None:
        try:
            self.tool.close()
            self.drv.close()
        finally:
            self.fake.close()

    def control(self, command: str) -> ControlReply:
        return ControlReply.decode(self.drv.handle_control(ControlRequest(command, "test").encode()))

    def send(self, q, gripper=None) -> None:
        self.seq += 1
        t = now_ns()
        z = np.zeros(6)
        self.pub.put(Setpoint(ARM, self.seq, t, t + 100_000_000, np.asarray(q, float), z, z, gripper, 1).encode())

    def wait(self, pred, timeout_s: float = 2.0) -> ArmState:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.states and pred(self.states[-1]):
                return self.states[-1]
            time.sleep(0.005)
        raise AssertionError(f"state condition not met in {timeout_s} s; last: {self.states[-1:]}")

    def stream(self, q0, stop: threading.Event, v_rad_s: float = 0.2) -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            q = np.array(q0, float)
            q[0] += v_rad_s * min(time.monotonic() - t0, 0.5)  # at most 0.1 rad
            self.send(q)
            time.sleep(0.002)


@pytest.fixture
def rig(bus_cfg):
    r = Rig(bus_cfg)
    yield r
    r.close()


# ---------------------------------------------------------------------- parameters and connect
@pytest.mark.parametrize("key,value,msg", [
    ("lookahead_time_s", 0.02, "outside [0.03, 0.2]"), ("lookahead_time_s", 0.25, "outside [0.03, 0.2]"),
    ("gain", 50, "outside [100, 2000]"), ("gain", 2500, "outside [100, 2000]"),
    ("frequency_hz", 125, "differs from native_rate_hz 500"), ("host", None, "'host' (controller address) is required"),
])
def test_bad_params_are_rejected_by_name(bus_cfg, key, value, msg):
    with pytest.raises(DriverError, match="ur_rtde driver 'manip'") as e:
        URRtdeDriver(ROBOT, ARM, bus_cfg, {"host": "127.0.0.9", key: value})
    assert msg in str(e.value) and key in str(e.value)


def test_refused_port_names_host_and_port(bus_cfg):
    host = free_loopback_host()  # nothing listens there
    d = driver(bus_cfg, host, connect_timeout_s=0.2)
    with pytest.raises(DriverError, match=rf"cannot reach the UR dashboard server at {host}:29999 .*refused"):
        d.start()


def test_unknown_host_name_is_a_driver_error(bus_cfg):
    d = driver(bus_cfg, "no-such-ur.invalid", connect_timeout_s=0.2)
    with pytest.raises(DriverError, match="no-such-ur.invalid:29999"):
        d.start()


@pytest.mark.parametrize("mode,text", [({"safety_mode": 3}, "safety mode PROTECTIVE_STOP (3) at start"),
                                       ({"safety_mode": 7}, "safety mode ROBOT_EMERGENCY_STOP (7) at start"),
                                       ({"robot_mode": 3}, "robot mode POWER_OFF (3) at start")])
def test_robot_not_ready_at_start_refuses_without_uploading_a_script(bus_cfg, mode, text):
    with FakeURProcess(ROBOT.q_home_rad) as fake:
        fake.request("set", **mode)
        d = driver(bus_cfg, fake.host)
        with pytest.raises(DriverError, match="nothing was commanded") as e:
            d.start()
        assert text in str(e.value)
        st = fake.state()
        assert st["scripts"] == 0 and st["runtime_state"] == 1 and len(fake.servoj()["t_s"]) == 0


# ---------------------------------------------------------------------- faults while running
def test_protective_stop_mid_motion_latches_and_stops_servoj(rig):
    q0 = rig.wait(lambda s: True).q_rad.copy()
    assert rig.control("enable").ok
    stop = threading.Event()
    th = threading.Thread(target=rig.stream, args=(q0, stop))
    th.start()
    try:
        rig.wait(lambda s: s.mode == "tracking" and s.q_rad[0] > q0[0] + 0.01)
        rig.fake.inject("protective_stop")
        st = rig.wait(lambda s: s.mode == "fault")
        assert "safety mode PROTECTIVE_STOP (3)" in st.faults[0]
        time.sleep(0.05)
        n_fault, q_stopped = len(rig.fake.servoj()["t_s"]), np.array(rig.fake.state()["q_rad"])
        time.sleep(0.1)  # the stream goes on: nothing of it reaches the controller or moves the arm
    finally:
        stop.set()
        th.join()
    assert len(rig.fake.servoj()["t_s"]) == n_fault  # no servoJ sent at all once the fault was seen
    np.testing.assert_array_equal(rig.fake.state()["q_rad"], q_stopped)
    assert abs(q_stopped[0] - q0[0]) > 0.01  # it had moved: the stop came mid-motion
    rep = rig.control("clear_fault")  # unlocks via the dashboard, re-uploads the script
    assert rep.ok and rep.mode == "holding", rep
    assert "unlock protective stop" in rig.fake.state()["dashboard"]
    rig.wait(lambda s: s.mode == "holding" and not any("PROTECTIVE" in f for f in s.faults))
    time.sleep(0.05)
    after = rig.fake.servoj(since=n_fault)
    assert len(after["t_s"]) > 0 and after["applied"].all()
    np.testing.assert_array_equal(after["q_rad"][0], q_stopped)  # holds where it stopped: no jump back


def test_program_stopped_externally_is_a_fault_until_reuploaded(rig):
    assert rig.control("enable").ok
    rig.wait(lambda s: s.mode == "idle")
    scripts = rig.fake.state()["scripts"]
    rig.fake.inject("stop_program")
    st = rig.wait(lambda s: s.mode == "fault")
    assert "control script not running (runtime state STOPPED (1))" in st.faults[0]
    n = len(rig.fake.servoj()["t_s"])
    time.sleep(0.05)
    assert len(rig.fake.servoj()["t_s"]) == n
    rep = rig.control("clear_fault")
    assert rep.ok, rep
    assert rig.fake.state()["scripts"] == scripts + 1 and rig.fake.state()["runtime_state"] == 2


def test_disable_sends_servostop_and_stopscript_and_enable_reuploads(rig):
    assert rig.control("enable").ok
    rig.wait(lambda s: s.mode == "idle")
    scripts = rig.fake.state()["scripts"]
    rep = rig.control("disable")
    assert rep.ok and rep.mode == "disabled", rep
    st = rig.fake.state()
    assert st["commands"][-2:] == [16, 255] and st["runtime_state"] == 1  # servoStop, stopScript
    time.sleep(0.05)
    assert rig.states[-1].mode == "disabled"  # a stop we asked for is no fault
    assert rig.control("enable").ok
    assert rig.fake.state()["scripts"] == scripts + 1


# ---------------------------------------------------------------------- gripper
def test_width_pos_mapping_over_the_85_mm_stroke():
    assert (width_to_pos(0.085), width_to_pos(0.0), width_to_pos(0.2), width_to_pos(-0.01)) == (0, 255, 0, 255)
    assert abs(pos_to_width(width_to_pos(0.04)) - 0.04) <= 0.085 / 255 / 2


def test_robotiq_closes_and_opens_over_the_socket(rig):
    q0 = rig.wait(lambda s: True).q_rad.copy()
    assert rig.control("enable").ok
    for target, pos in ((0.0, 255), (0.085, 0)):
        deadline = time.monotonic() + 2.0
        while abs(rig.fake.state()["gripper_width_m"] - target) > 1e-9 and time.monotonic() < deadline:
            rig.send(q0, gripper=target)
            time.sleep(0.02)
        rig.wait(lambda s: abs(s.gripper_m - target) < 1e-9)
        assert f"SET POS {pos}" in rig.fake.state()["gripper_log"]
    log = rig.fake.state()["gripper_log"]
    assert "SET ACT 1" in log and log.index("SET ACT 1") < log.index("SET POS 255")
