"""The driver contract (DESIGN §5) asserted over a real zenoh loopback session.

Every test runs against each entry of ``DRIVERS``. A hardware adapter joins with a module
``tests/contract_spec_<name>.py`` whose ``SPECS`` lists ``DriverSpec``s: how to build the
driver in-process on its fake hardware (fake UR controller, virtual CAN bus, fake flexivrdk)
and tear the fake down, how to start it as a process (a context manager that runs the fake
around the process), and how to read back the commands it applied (in the
:func:`drivers.sim_log.load_sim_log` layout). Nothing else changes.
"""

from __future__ import annotations

import importlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import msgpack
import numpy as np
import pytest

from agrt.bus.codec import PROTOCOL_VERSION
from agrt.bus.messages import ArmState, ControlReply, ControlRequest, DriverInfo, EStop, Setpoint
from agrt.bus.session import ROLE_PORTS, Bus
from agrt.timing import now_ns
from agrt.config import load_robot
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from drivers.base import DriverBase
from drivers.sim_arm import SimArmDriver
from drivers.sim_log import check_limits, load_sim_log, read_jsonl

REPO = Path(__file__).resolve().parents[1]
ARM = "manip"


@dataclass(frozen=True)
class DriverSpec:
    name: str
    robot: str
    make: Callable[[RobotConfig, BusConfig, Path, dict], DriverBase]  # in-process driver
    commands: Callable[[DriverBase, Path], dict]  # applied commands, load_sim_log layout
    # Context manager around one driver process: starts its fake hardware (if any), yields the
    # argv after `python -m`, stops the fake on exit.
    process: Callable[[BusConfig, Path], AbstractContextManager[list[str]]]
    teardown: Callable[[DriverBase], None] | None = None  # after driver.close(): stop the fake
    check_process_log: Callable[[Path], None] | None = None  # what a cleanly exited process left
    # Measured positions of real hardware are quantized and servoed (YAM: 16-bit encoding, 0.38 mrad,
    # plus the motors' own PD): tolerance of the tests that compare them; 0 = exact (simulator).
    q_meas_tol_rad: float = 0.0


def _sim_commands(driver: DriverBase, log_path: Path) -> dict:
    driver.flush_log()
    return load_sim_log(log_path)


def _sim(robot: str) -> DriverSpec:
    @contextmanager
    def process(bus: BusConfig, log_path: Path) -> Iterator[list[str]]:
        yield ["drivers.sim_arm", "--rig", "ur5_yam", "--arm", ARM, "--robot", robot, "--log", str(log_path),
                "--rig-id", bus.rig_id, "--base-port", str(bus.base_port), "--exit-when-parent-dies"]

    return DriverSpec(f"sim-{robot}", robot, lambda r, b, log, p: SimArmDriver(r, ARM, b, p, log_path=log),
                      _sim_commands, process, check_process_log=_sim_process_log)


def _sim_process_log(log_path: Path) -> None:
    lines = read_jsonl(log_path)
    assert lines[0]["type"] == "header" and lines[-1]["type"] == "summary"


HARDWARE_SPEC_MODULES = ("contract_spec_ur5", "contract_spec_flexiv", "contract_spec_yam")


# The simulator on the UR5 (500 Hz, gripper) by default; AGRT_CONTRACT_ROBOTS=ur5,yam,flexiv_rizon4
# also runs it at 250 Hz without a gripper and at 100 Hz with 7 joints.
DRIVERS = [_sim(r) for r in os.environ.get("AGRT_CONTRACT_ROBOTS", "ur5").split(",")]
for _mod in HARDWARE_SPEC_MODULES:
    DRIVERS += importlib.import_module(_mod).SPECS


class Harness:
    """One driver under test plus a tool session that watches and commands it."""

    def __init__(self, spec: DriverSpec, bus_cfg: BusConfig, tmp_path: Path, params: dict | None = None):
        self.spec, self.bus_cfg = spec, bus_cfg
        self.robot = load_robot(spec.robot)
        self.log_path = tmp_path / f"{ARM}.jsonl"
        self.driver = spec.make(self.robot, bus_cfg, self.log_path, {"spin_s": 0.0002, **(params or {})})
        self.states: list[ArmState] = []
        self._lock = threading.Lock()
        self.seq = 0
        self.deadline_s = 0.05  # default setpoint deadline after t_ns
        self.tool: Bus | None = None

    def __enter__(self) -> "Harness":
        errors: list[BaseException] = []

        def start() -> None:
            try:
                self.driver.start()
            except BaseException as e:  # re-raised below, in the test's thread
                errors.append(e)

        t = threading.Thread(target=start)  # both sessions open in parallel (~0.5 s each)
        t.start()
        self.tool = Bus(self.bus_cfg, "tool")
        t.join()
        if errors:
            self.__exit__(None, None, None)
            raise errors[0]
        self.tool.subscribe(self.tool.keys.state(ARM), ArmState, self._on_state)
        self._pub = self.tool.publisher(self.tool.keys.setpoint(ARM), realtime=True)
        self._raw = self.tool.session.declare_publisher(self.tool.keys.setpoint(ARM))
        self.wait_state(lambda s: True, 3.0)
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.tool is not None:
                self.tool.close()
        finally:
            try:
                self.driver.close()
            finally:
                if self.spec.teardown is not None:
                    self.spec.teardown(self.driver)

    def _on_state(self, st: ArmState) -> None:
        with self._lock:
            self.states.append(st)

    # ------------------------------------------------------------------ helpers
    @property
    def last(self) -> ArmState:
        with self._lock:
            return self.states[-1]

    def wait_state(self, pred, timeout_s: float = 1.0) -> ArmState:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                st = self.states[-1] if self.states else None
            if st is not None and pred(st):
                return st
            time.sleep(0.002)
        raise AssertionError(f"state condition not met within {timeout_s} s; last state: {st}")

    def control(self, command: str, reason: str = "test") -> ControlReply:
        return ControlReply.decode(self.tool.query(self.tool.keys.control(ARM),
                                                   ControlRequest(command, reason).encode()))

    def enable(self) -> np.ndarray:
        rep = self.control("enable")
        assert rep.ok and rep.mode == "idle", rep
        return self.wait_state(lambda s: s.mode == "idle").q_rad.copy()

    def setpoint(self, q, dq=None, ddq=None, *, seq=None, deadline_s=None, t_ns=None, gripper=None) -> Setpoint:
        deadline_s = self.deadline_s if deadline_s is None else deadline_s
        if seq is None:
            self.seq += 1
            seq = self.seq
        t = now_ns() if t_ns is None else t_ns
        z = np.zeros(len(q))
        return Setpoint(ARM, seq, t, t + int(deadline_s * 1e9), np.asarray(q, float),
                        z if dq is None else np.asarray(dq, float), z if ddq is None else np.asarray(ddq, float),
                        gripper, 7)

    def send(self, *args, **kw) -> Setpoint:
        sp = self.setpoint(*args, **kw)
        self._pub.put(sp.encode())
        return sp

    def put_raw(self, payload: bytes) -> None:
        self._raw.put(payload)

    def stream(self, plan, duration_s: float, rate_hz: float = 500.0, stop: threading.Event | None = None,
               deadline_s: float = 0.05) -> int:
        """Send ``plan(t_s) -> (q, dq, ddq)`` on an absolute schedule; returns the last seq."""
        t0_ns = now_ns()
        k = 0
        while (t := ((t_ns := now_ns()) - t0_ns) / 1e9) < duration_s and not (stop and stop.is_set()):
            self.send(*plan(t), t_ns=t_ns, deadline_s=deadline_s)  # q is the plan at exactly t_ns
            k += 1
            time.sleep(max(0.0, (t0_ns - now_ns()) / 1e9 + k / rate_hz))
        return self.seq

    def commands(self) -> dict:
        return self.spec.commands(self.driver, self.log_path)


@pytest.fixture(params=DRIVERS, ids=lambda s: s.name)
def spec(request) -> DriverSpec:
    return request.param


# Tolerates ~0.1 s stalls of the test process on a loaded machine (longer deadline/extrapolation)
# where a test is not about timing; the timing tests use the contract's defaults.
TOLERANT = {"extrapolate_max_s": 0.1, "setpoint_timeout_s": 0.3}


@pytest.fixture
def h(spec, bus_cfg, tmp_path):
    with Harness(spec, bus_cfg, tmp_path) as harness:
        yield harness


@pytest.fixture
def ht(spec, bus_cfg, tmp_path):
    with Harness(spec, bus_cfg, tmp_path, TOLERANT) as harness:
        harness.deadline_s = 0.1
        yield harness


def cosine_move(q0: np.ndarray, dq_total: np.ndarray, T_s: float):
    """q0 -> q0 + dq_total with zero velocity at both ends (smooth, bounded jerk)."""

    def plan(t: float):
        s = min(t / T_s, 1.0)
        w = np.pi / T_s
        q = q0 + dq_total * 0.5 * (1 - np.cos(np.pi * s))
        dq = dq_total * 0.5 * w * np.sin(np.pi * s) if s < 1 else 0 * q0
        ddq = dq_total * 0.5 * w * w * np.cos(np.pi * s) if s < 1 else 0 * q0
        return q, dq, ddq

    return plan


def _a_sources(log: dict, st: ArmState):
    """Sources whose finite-difference acceleration must be within limits. All of them when
    the test's stream was timely; on a loaded machine the test process can stall, and a
    setpoint extrapolated for tens of ms (or rejected) makes the command jump when the stream
    resumes: then only the driver's own stop/hold motion is held to the limit."""
    sp = log["src"] == "setpoint"
    age_s = (log["t_ns"][sp] - log["t_sp_ns"][sp]) / 1e9
    period_s = float(log["header"]["period_s"])
    timely = st.rejected == 0 and (age_s.size == 0 or age_s.max() < 2 * period_s + 0.002)
    return None if timely else ("ramp", "hold")


# ---------------------------------------------------------------------- info and state
def test_info_reply_describes_the_arm(h):
    info = DriverInfo.decode(h.tool.query(h.tool.keys.info(ARM)))
    r = h.robot
    assert (info.arm, info.robot, info.joint_names) == (ARM, r.name, r.joint_names)
    np.testing.assert_allclose(info.q_min_rad, r.q_min_rad)
    np.testing.assert_allclose(info.q_max_rad, r.q_max_rad)
    np.testing.assert_allclose(info.v_max_rad_s, r.v_max_rad_s)
    np.testing.assert_allclose(info.a_max_rad_s2, r.a_max_rad_s2)
    assert info.native_rate_hz == r.native_rate_hz and info.setpoint_timeout_s == pytest.approx(0.1)
    assert info.has_gripper == (r.gripper.kind != "none") and "estop" in info.modes


def test_state_published_at_native_rate_and_starts_disabled(h):
    n0, t0 = len(h.states), time.monotonic()
    time.sleep(0.4)
    n, dt = len(h.states) - n0, time.monotonic() - t0
    rate = h.robot.native_rate_hz
    assert 0.5 * rate < n / dt < 1.3 * rate
    recent = h.states[-20:]
    assert all(b.t_ns > a.t_ns and b.seq > a.seq for a, b in zip(recent, recent[1:]))
    assert abs(now_ns() - recent[-1].t_ns) < 50e6  # measurement time, fresh
    st = h.last
    assert st.mode == "disabled" and st.last_applied_seq == -1
    np.testing.assert_allclose(st.q_rad, h.robot.q_home_rad, atol=h.spec.q_meas_tol_rad)


def test_disabled_driver_ignores_setpoints(ht):
    q0 = ht.last.q_rad.copy()
    for _ in range(5):
        ht.send(q0 + 0.001)
        time.sleep(0.005)
    st = ht.wait_state(lambda s: s.rejected >= 5)
    assert st.mode == "disabled" and st.last_applied_seq == -1
    np.testing.assert_array_equal(st.q_rad, q0)
    assert any("disabled" in f for f in st.faults)
    assert len(ht.commands()["t_ns"]) == 0  # nothing was written to the hardware


# ---------------------------------------------------------------------- tracking
def test_enabled_driver_tracks_a_stream_within_limits(spec, bus_cfg, tmp_path):
    with Harness(spec, bus_cfg, tmp_path, TOLERANT) as h:
        _track(h)


def _track(h: Harness) -> None:
    q0 = h.enable()
    dq_total = np.zeros(h.robot.dof)
    dq_total[:2] = [0.1, -0.08]
    last = h.stream(cosine_move(q0, dq_total, 0.5), 0.65, deadline_s=0.1)  # ends with 0.15 s at the target
    st = h.wait_state(lambda s: s.last_applied_seq == last and s.mode != "tracking")
    np.testing.assert_allclose(st.q_rad, q0 + dq_total, atol=max(1e-4, h.spec.q_meas_tol_rad))
    assert st.clamps == 0
    log = h.commands()
    assert set(log["seq"][log["src"] == "setpoint"]) <= set(range(1, last + 1))
    assert check_limits(log, h.robot, a_sources=_a_sources(log, st)) == []
    moving = log["src"] == "setpoint"
    assert np.abs(log["q_meas"][moving] - log["q_cmd"][moving]).max() < 0.01  # follows the command


def test_setpoint_past_deadline_is_never_applied(h):
    q0 = h.enable()
    late = h.send(q0, deadline_s=-0.001)
    st = h.wait_state(lambda s: s.rejected >= 1)
    assert st.last_applied_seq == -1
    assert any("past deadline by" in f and f"(seq {late.seq})" in f for f in st.faults)
    # A stream whose setpoints are fresh (t_ns now) but all expire at one deadline 0.5 s away: applied
    # until then, never after (the margin absorbs a stalled test process; no retries).
    dq = np.zeros(h.robot.dof)
    dq[0] = 0.05
    q_start, t_start = h.last.q_rad.copy(), now_ns()
    t_dead = t_start + 500_000_000
    sent = []
    while (t := now_ns()) < t_dead + 300_000_000:
        sent.append(h.send(q_start + dq * (t - t_start) / 1e9, dq, t_ns=t, deadline_s=(t_dead - t) / 1e9).seq)
        time.sleep(0.01)
    h.wait_state(lambda s: s.mode == "holding")
    log = h.commands()
    assert late.seq not in log["seq"]
    ours = np.isin(log["seq"], sent)
    assert ours.any(), "no setpoint of the stream was applied before its deadline"
    assert log["t_ns"][ours].max() <= t_dead
    after = log["t_ns"] > t_dead
    assert after.any() and set(log["src"][after]) <= {"ramp", "hold"}


def test_out_of_order_seq_is_rejected(ht):
    q0 = ht.enable()
    ht.send(q0, seq=10)
    ht.wait_state(lambda s: s.last_applied_seq == 10)
    ht.send(q0, seq=5)
    st = ht.wait_state(lambda s: s.rejected == 1)
    assert st.last_applied_seq == 10 and any("seq 5 is not after seq 10" in f for f in st.faults)


def test_setpoint_outside_limits_faults_without_motion(ht):
    q0 = ht.enable()
    bad = q0.copy()
    bad[2] = ht.robot.q_max_rad[2] + 0.2
    ht.send(bad)
    st = ht.wait_state(lambda s: s.mode == "fault")
    assert "outside" in st.faults[0] and ht.robot.joint_names[2] in st.faults[0]
    ht.send(q0)  # a latched fault rejects everything until clear_fault
    st = ht.wait_state(lambda s: s.rejected >= 1)
    np.testing.assert_allclose(st.q_rad, q0, atol=max(1e-12, ht.spec.q_meas_tol_rad))
    assert st.last_applied_seq == -1
    rep = ht.control("clear_fault")
    assert rep.ok and rep.mode == "holding"
    sp = ht.send(q0, seq=1)  # clear_fault starts a new session: seq may restart
    assert ht.wait_state(lambda s: s.last_applied_seq == sp.seq).mode == "tracking"


def test_velocity_clamps_are_counted(ht):
    q0 = ht.enable()
    P = 1.0 / ht.robot.native_rate_hz
    step = np.zeros(ht.robot.dof)
    step[0] = 1.5 * ht.robot.v_max_rad_s[0] * P  # a position step faster than v_max
    sp = ht.send(q0 + step)
    # Clamped on an on-time tick; a tick late by a period may take the step whole (its reach is
    # v_max times the elapsed ticks): either way no tick moves faster than v_max (checked below
    # from the log), and the velocity clamp further down is counted whatever the timing.
    st = ht.wait_state(lambda s: s.last_applied_seq == sp.seq)
    names = ht.robot.joint_names
    st = ht.wait_state(lambda s: s.mode == "holding")  # each lagging tick counts
    dq = np.zeros(ht.robot.dof)
    dq[1] = 2.0 * ht.robot.v_max_rad_s[1]
    ht.send(ht.last.q_rad, dq)  # a holding arm does not jump to a speed: rejected, not clamped
    st = ht.wait_state(lambda s: s.rejected > st.rejected and any("cannot resume the holding arm" in f for f in s.faults))
    assert st.mode == "holding"
    sp = ht.send(ht.last.q_rad)  # from rest it tracks again; then the over-limit speed is clamped
    clamps = ht.wait_state(lambda s: s.last_applied_seq == sp.seq and s.mode == "tracking").clamps
    ht.send(ht.last.q_rad, dq)
    st = ht.wait_state(lambda s: s.clamps > clamps and any(f"velocity of '{names[1]}'" in f for f in s.faults))
    ht.wait_state(lambda s: s.mode == "holding", 2.0)
    log = ht.commands()
    assert np.all(np.abs(log["dq_cmd"]) <= ht.robot.v_max_rad_s + 1e-12) and log["clamped"].sum() >= 1
    # and no tick stepped the position faster than v_max (+ the driver's vel_tol, 2 %) over the
    # time since the previous one (tick stamps carry the clock offset's µs jitter: 0.1 %)
    speed = np.abs(np.diff(log["q_cmd"], axis=0)) / (np.diff(log["t_ns"])[:, None] / 1e9)
    assert np.all(speed <= ht.robot.v_max_rad_s * 1.02 * 1.001), speed.max(axis=0)


def test_silent_stream_trips_watchdog_decelerates_within_limits_and_holds(h):
    q0 = h.enable()
    r, dof = h.robot, h.robot.dof
    v = np.zeros(dof)
    v[0], v[3] = 0.4, -0.3
    T_acc = 0.25  # smooth start (cosine velocity ramp), then constant velocity

    def plan(t):
        if t < T_acc:
            s = 0.5 * (1 - np.cos(np.pi * t / T_acc))
            ds = 0.5 * np.pi / T_acc * np.sin(np.pi * t / T_acc)
            integ = 0.5 * (t - T_acc / np.pi * np.sin(np.pi * t / T_acc))
            return q0 + v * integ, v * s, v * ds
        return q0 + v * (0.5 * T_acc + t - T_acc), v, 0 * v

    h.stream(plan, T_acc + 0.1)
    t_last = time.monotonic()
    st = h.wait_state(lambda s: s.mode == "holding" and s.watchdog_trips >= 1, 2.0)
    elapsed = time.monotonic() - t_last
    a, j = r.a_max_rad_s2, r.j_max_rad_s3
    decel_s = float(np.max(np.abs(v) / a + a / j))
    assert elapsed < 0.1 + 1 / r.native_rate_hz + decel_s + 0.1
    assert any("watchdog" in f for f in st.faults)
    time.sleep(5 / r.native_rate_hz)
    log = h.commands()
    after = np.arange(len(log["seq"])) > np.nonzero(log["src"] == "setpoint")[0].max()
    ramp = log["dq_cmd"][after]
    assert set(log["src"][after]) == {"ramp", "hold"}
    assert np.all(np.diff(np.abs(ramp), axis=0) <= 1e-9)  # |dq| never grows
    assert np.all(np.abs(log["ddq_cmd"][after]) <= r.a_max_rad_s2 * (1 + 1e-6))
    assert check_limits(log, r, a_sources=_a_sources(log, st)) == []
    hold = log["q_cmd"][after & (log["src"] == "hold")]
    assert len(hold) >= 3
    np.testing.assert_allclose(hold, hold[-1:].repeat(len(hold), 0))  # holding still
    # The measured position settles at the hold (a loaded VM once read the fake Rizon 0.59 mrad
    # short of it 5 ticks into the hold: the measurement lags the command).
    tol = max(1e-9, h.spec.q_meas_tol_rad)
    h.wait_state(lambda s: np.all(np.abs(s.q_rad - hold[-1]) <= tol), 1.0)


def test_a_stream_that_ran_on_while_late_cannot_resume_a_braking_arm(h):
    """The stream pauses past its expiry while the arm is at speed, then continues where its
    plan is by now: the driver keeps braking (rejects it as a resume) instead of stepping the
    arm, comes to rest within its limits, and tracks again a stream from its commanded state."""
    q0 = h.enable()
    r = h.robot
    v = np.zeros(r.dof)
    v[0] = 0.5 * r.v_max_rad_s[0]
    T_acc = 0.2

    def plan(t):  # cosine velocity ramp to v, then constant velocity
        if t < T_acc:
            w = np.pi / T_acc
            return (q0 + v * 0.5 * (t - np.sin(w * t) / w), v * 0.5 * (1 - np.cos(w * t)),
                    v * 0.5 * w * np.sin(w * t))
        return q0 + v * (t - 0.5 * T_acc), v, 0 * v

    h.stream(plan, T_acc + 0.1)
    rej = h.last.rejected
    pause_s = h.driver.params.extrapolate_max_s + 0.03
    time.sleep(pause_s)  # past extrapolate_max_s: the driver starts braking
    h.stream(lambda t: plan(T_acc + 0.1 + pause_s + t), 0.1)
    st = h.wait_state(lambda s: s.mode == "holding", 2.0)
    assert st.rejected > rej and any("cannot resume" in f or "braking arm goes" in f for f in st.faults), st.faults
    log = h.commands()
    after = np.arange(len(log["seq"])) > np.nonzero(log["src"] == "setpoint")[0].max()
    assert set(log["src"][after]) <= {"ramp", "hold"}  # nothing of the resumed stream applied
    assert check_limits(log, r, a_sources=("ramp", "hold")) == []
    sp = h.send(st.q_cmd_rad)  # the stream restarted where the driver is
    assert h.wait_state(lambda s: s.last_applied_seq == sp.seq).mode == "tracking"


def test_estop_latches_until_clear_fault(ht):
    q0 = ht.enable()
    dq_total = np.zeros(ht.robot.dof)
    dq_total[0] = 0.2
    stop = threading.Event()
    th = threading.Thread(target=ht.stream, args=(cosine_move(q0, dq_total, 1.0), 1.0, 500.0, stop))
    th.start()
    try:
        ht.wait_state(lambda s: s.mode == "tracking" and s.last_applied_seq > 20)
        estop_pub = ht.tool.publisher(ht.tool.keys.estop)
        estop_pub.put(EStop("test-suite", "operator pressed", now_ns(), True).encode())
        st = ht.wait_state(lambda s: s.mode == "estop", 0.5)
        assert "estop: operator pressed from test-suite" in st.faults[0]
        seq_at_estop = st.last_applied_seq
        time.sleep(0.1)  # the stream keeps coming: all of it is rejected
        assert ht.last.last_applied_seq <= seq_at_estop + 2 and ht.last.rejected > 10
    finally:
        stop.set()
        th.join()
    ht.wait_state(lambda s: s.mode == "estop" and np.all(s.dq_rad_s == 0), 2.0)
    rep = ht.control("clear_fault")
    assert not rep.ok and "still engaged" in rep.message and rep.mode == "estop"
    estop_pub.put(EStop("test-suite", "released", now_ns(), False).encode())
    time.sleep(0.05)
    assert ht.last.mode == "estop"  # releasing the button does not un-latch
    rep = ht.control("clear_fault")
    assert rep.ok and rep.mode == "holding", rep


def test_malformed_setpoints_are_counted_and_survived(ht):
    q0 = ht.enable()
    good = msgpack.unpackb(ht.setpoint(q0).encode(), raw=False)

    def variant(**kw):
        return msgpack.packb({**good, **kw}, use_bin_type=True)

    nan_q = q0.copy()
    nan_q[1] = np.nan
    five = np.zeros(ht.robot.dof - 1)
    payloads = [
        b"\x00garbage\xff",
        variant(v=PROTOCOL_VERSION + 1),
        ht.setpoint(nan_q, seq=1000).encode(),
        ht.setpoint(five, five, five, seq=1001).encode(),  # consistent shapes, wrong dof
        variant(dq_rad_s=msgpack.unpackb(ht.setpoint(five).encode(), raw=False)["q_rad"]),  # shapes disagree
        variant(arm="neck", seq=1002),
    ]
    for p in payloads:
        ht.put_raw(p)
    st = ht.wait_state(lambda s: s.rejected >= len(payloads))
    assert st.rejected == len(payloads) and st.mode == "idle" and st.last_applied_seq == -1
    seq0 = st.seq
    sp = ht.send(q0, seq=2000)
    st = ht.wait_state(lambda s: s.last_applied_seq == sp.seq)
    assert st.seq > seq0


def test_stop_rejects_until_enable_and_shutdown_ends_the_loop(ht):
    q0 = ht.enable()
    assert ht.control("stop").ok
    ht.send(q0)
    st = ht.wait_state(lambda s: s.rejected == 1)
    assert st.mode == "idle" and any("stopped on request" in f for f in st.faults)
    rep = ht.control("disable")  # at rest: allowed
    assert rep.ok and rep.mode == "disabled"
    ht.wait_state(lambda s: s.mode == "disabled")
    ht.enable()
    sp = ht.send(q0)
    ht.wait_state(lambda s: s.last_applied_seq == sp.seq)
    rep = ht.control("shutdown")
    assert rep.ok
    assert ht.driver.stopped.wait(2.0)


def test_gripper_moves_toward_command_at_max_speed(ht):
    if ht.robot.gripper.kind == "none":
        pytest.skip("arm without gripper")
    q0 = ht.enable()
    g = ht.robot.gripper
    target = g.open_width_m - 0.03
    t0 = time.monotonic()
    for _ in range(5):
        ht.send(q0, gripper=target)
        time.sleep(0.01)
    st = ht.wait_state(lambda s: abs(s.gripper_m - target) < 1e-6, 2.0)
    assert time.monotonic() - t0 >= 0.03 / g.max_speed_m_s - 0.05
    assert st.gripper_m == pytest.approx(target)


# ---------------------------------------------------------------------- as a process
def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.05)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _spawn(argv: list[str], bus_cfg: BusConfig, *extra: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", *argv, *extra], cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    deadline = time.monotonic() + 15
    while not _port_open(bus_cfg.base_port + ROLE_PORTS[ARM]):
        if p.poll() is not None or time.monotonic() > deadline:
            p.kill()
            raise AssertionError(f"driver process did not come up: {p.communicate()[0].decode()}")
        time.sleep(0.02)
    return p


def _watch(bus_cfg: BusConfig):
    tool = Bus(bus_cfg, "tool")
    events: list[tuple[float, bool]] = []
    tool.watch_alive(tool.keys.alive(ARM), lambda _k, alive: events.append((time.monotonic(), alive)))
    states: list[ArmState] = []
    tool.subscribe(tool.keys.state(ARM), ArmState, states.append)
    return tool, events, states


def _wait(pred, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            out = ""
            if proc is not None:
                proc.kill()
                out = proc.communicate()[0].decode(errors="replace")
            raise AssertionError(f"timed out waiting for {what}; driver output:\n{out}")
        time.sleep(0.005)


def test_process_sigterm_exits_cleanly(spec, bus_cfg, tmp_path):
    with spec.process(bus_cfg, tmp_path / "proc.jsonl") as argv:
        p = _spawn(argv, bus_cfg, "--auto-enable")
        tool, events, states = _watch(bus_cfg)
        try:
            _wait(lambda: states and states[-1].mode == "idle", 10.0, "auto-enabled state", p)
            p.send_signal(signal.SIGTERM)
            out = p.communicate(timeout=5)[0].decode()
            assert p.returncode == 0, out
            _wait(lambda: events and not events[-1][1], 1.0, "liveliness token removal")
        finally:
            if p.poll() is None:
                p.kill()
            tool.close()
    if spec.check_process_log is not None:
        spec.check_process_log(tmp_path / "proc.jsonl")


def test_liveliness_token_disappears_quickly_after_sigkill(spec, bus_cfg, tmp_path):
    with spec.process(bus_cfg, tmp_path / "proc.jsonl") as argv:
        p = _spawn(argv, bus_cfg)
        tool, events, _ = _watch(bus_cfg)
        try:
            _wait(lambda: events and events[-1][1], 10.0, "liveliness token", p)
            t_kill = time.monotonic()
            p.kill()
            _wait(lambda: not events[-1][1], 1.0, "token removal")
            assert events[-1][0] - t_kill < 0.1
        finally:
            p.kill()
            p.wait()
            tool.close()
