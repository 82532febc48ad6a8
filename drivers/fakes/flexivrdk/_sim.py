"""The simulated Flexiv robot behind the fake ``flexivrdk`` (version independent).

``SimRobot`` is what the real SDK talks to over the network: the safety state machine
(e-stop, faults, servo on / brake release, operational status, modes), the NRT joint-position
motion generator and a Flexiv gripper. Motion advances lazily to the wall clock on every
access in 1 ms steps (the robot's own 1 kHz loop), so no thread runs. Everything the fake
robot received is recorded (``sent``: every SendJointPosition with the state measured at that
moment; ``calls``: every other command) for tests.

Motion generator (facts/drivers.md §1.2: "a new command re-plans online"; the target velocity
is "maintained when the target is reached"): the reference is ``q_d + dq_d * (t - t_cmd)``; the
joint velocity follows ``dq_d`` plus a braking-curve correction toward the reference, bounded
by the command's ``dq_max`` and ``ddq_max`` and the robot's own velocity limits; positions are
clipped to the software limits. Errors below 1e-9 rad at rest snap to the target (encoder
resolution is far coarser), so a held robot reads exactly its command.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field

import numpy as np

from agrt import timing

DOF = 7
# Rizon 4 software limits (facts/drivers.md §1.5): rad, rad/s, Nm.
Q_MIN = np.array([-2.7925, -2.2689, -2.9671, -1.8675, -2.9671, -1.3963, -2.9671])
Q_MAX = np.array([2.7925, 2.2689, 2.9671, 2.6878, 2.9671, 4.5379, 2.9671])
DQ_MAX = np.array([2.0944, 2.0944, 2.4435, 2.4435, 4.8869, 4.8869, 4.8869])
TAU_MAX = np.array([123.0, 123.0, 64.0, 64.0, 39.0, 39.0, 39.0])
# Stand-in for the gravity load the joints carry (Nm per sin(q)); not a dynamics model.
TAU_GRAVITY = np.array([0.0, 30.0, 0.0, 15.0, 0.0, 2.0, 0.0])
SUBSTEP_S = 0.001
TAU_TRACK_S = 0.003  # time constant of the correction toward the reference
SNAP_RAD = 1e-9


@dataclass
class SimGripper:
    """A Flexiv-supported parallel gripper (width in m, speed in m/s, force in N)."""

    names: tuple[str, ...] = ("Flexiv-GN01",)
    min_width_m: float = 0.0
    max_width_m: float = 0.085
    min_vel_m_s: float = 0.001
    max_vel_m_s: float = 0.1
    min_force_n: float = 5.0
    max_force_n: float = 40.0
    width_m: float = 0.085
    enabled: str | None = None  # name of the enabled gripper
    target_m: float | None = None
    vel_m_s: float = 0.0
    t_last: float = field(default_factory=timing.wall_monotonic_s)

    def advance(self, now: float) -> None:
        dt, self.t_last = now - self.t_last, now
        if self.target_m is None:
            return
        step = self.vel_m_s * max(dt, 0.0)
        e = self.target_m - self.width_m
        self.width_m = self.target_m if abs(e) <= step else self.width_m + np.sign(e) * step

    @property
    def moving(self) -> bool:
        return self.target_m is not None and self.width_m != self.target_m


class SimRobot:
    """One fake robot on the network, found by its serial number. Thread-safe."""

    def __init__(self, serial: str, q0_rad=None, *, model: str | None = None, software_ver: str = "v3.8",
                 brake_release_s: float = 0.05, clear_fault_s: float = 0.05, auto_mode: bool = True,
                 record_path: str | None = None):
        self.serial = serial
        self.model = model or serial.rsplit("-", 1)[0]
        self.software_ver = software_ver
        self.q = np.zeros(DOF) if q0_rad is None else np.array(q0_rad, dtype=float)
        if self.q.shape != (DOF,):
            raise ValueError(f"fake flexivrdk: q0_rad needs {DOF} values, got {self.q.tolist()}")
        self.dq = np.zeros(DOF)
        self.q_min, self.q_max, self.dq_max = Q_MIN.copy(), Q_MAX.copy(), DQ_MAX.copy()
        self.brake_release_s, self.clear_fault_s = brake_release_s, clear_fault_s
        self.auto_mode = auto_mode
        self.servo_on = False
        self.t_operational = 0.0  # monotonic time the brakes are released
        self.mode = 1  # Mode.IDLE
        self.fault: tuple[str, str, bool] | None = None  # (minor | critical, text, clearable)
        self.estop = False
        self.connected = True
        self.send_delay_s = 0.0  # injected latency of SendJointPosition (a hung link)
        self.target: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self.gripper = SimGripper()
        self.sent: list[dict] = []
        self.calls: list[tuple[int, str, tuple]] = []
        self.clients = 0
        self.lock = threading.RLock()
        self._t_last = timing.wall_monotonic_s()
        self._record = open(record_path, "a", buffering=1) if record_path else None

    # ------------------------------------------------------------------ injection (tests)
    def inject_fault(self, text: str = "joint 2 torque limit exceeded", *, critical: bool = False,
                     clearable: bool = True) -> None:
        """A fault stops the robot where it is (brakes) and drops servo-on."""
        with self.lock:
            self._advance()
            self.fault = ("critical" if critical else "minor", text, clearable)
            self._halt()

    def press_estop(self) -> None:
        with self.lock:
            self._advance()
            self.estop = True
            self._halt()

    def release_estop(self) -> None:
        with self.lock:
            self.estop = False

    def _halt(self) -> None:
        self.dq[:] = 0.0
        self.servo_on, self.mode, self.target = False, 1, None

    # ------------------------------------------------------------------ state
    def status_value(self) -> int:
        """OperationalStatus value (same numbering in 1.9, 2.0 and 2.1)."""
        with self.lock:
            if self.estop:
                return 3  # ESTOP_NOT_RELEASED
            if self.fault is not None:
                return 7 if self.fault[0] == "critical" else 6
            if not self.servo_on:
                return 4  # NOT_ENABLED / NOT_SERVO_ON
            if timing.wall_monotonic_s() < self.t_operational:
                return 5  # RELEASING_BRAKE
            return 1 if self.auto_mode else 10  # READY / IN_MANUAL_MODE

    def operational(self) -> bool:
        return self.status_value() == 1

    def measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_rad, dq_rad_s, tau_nm) now."""
        with self.lock:
            self._advance()
            return self.q.copy(), self.dq.copy(), TAU_GRAVITY * np.sin(self.q)

    def log_call(self, name: str, *args) -> None:
        with self.lock:
            t = timing.wall_ns()
            self.calls.append((t, name, args))
            if self._record is not None:
                self._record.write(json.dumps({"t_ns": t, "call": name, "args": [repr(a) for a in args],
                                               "n_sent": len(self.sent)}) + "\n")

    # ------------------------------------------------------------------ commands
    def enable(self) -> None:
        with self.lock:
            self.log_call("Enable")
            if self.estop:
                raise RuntimeError("[flexiv::rdk::Robot] Enable: E-stop is not released")
            if self.fault is not None:
                raise RuntimeError("[flexiv::rdk::Robot] Enable: robot is in fault state; clear the fault first")
            if not self.servo_on:
                self.servo_on, self.t_operational = True, timing.wall_monotonic_s() + self.brake_release_s

    def clear_fault(self, timeout_s: float) -> bool:
        self.log_call("ClearFault", timeout_s)
        with self.lock:
            if self.fault is None:
                return True
            clearable = self.fault[2] and not self.estop
        timing.wall_sleep_s(min(float(timeout_s), self.clear_fault_s))
        with self.lock:
            if clearable:
                self.fault = None
            return self.fault is None

    def switch_mode(self, mode_value: int, mode_name: str) -> None:
        with self.lock:
            self.log_call("SwitchMode", mode_name)
            if mode_value != 1 and not self.operational():
                raise RuntimeError(f"[flexiv::rdk::Robot] SwitchMode: robot is not operational; cannot switch "
                                   f"to {mode_name}")
            self._advance()
            self.dq[:] = 0.0  # "if the robot is moving it stops first"
            self.mode, self.target = mode_value, None

    def send_joint_position(self, q_d, dq_d, dq_max, ddq_max) -> None:
        if self.send_delay_s:
            timing.wall_sleep_s(self.send_delay_s)
        vec = [np.asarray(x, dtype=float) for x in (q_d, dq_d, dq_max, ddq_max)]
        for name, x in zip(("positions", "velocities", "max_vel", "max_acc"), vec):
            if x.shape != (DOF,) or not np.all(np.isfinite(x)):
                raise ValueError(f"[flexiv::rdk::Robot] SendJointPosition: {name} must be {DOF} finite values")
        if np.any(vec[2] <= 0) or np.any(vec[3] <= 0):
            raise ValueError("[flexiv::rdk::Robot] SendJointPosition: max_vel and max_acc must be > 0")
        with self.lock:
            if self.mode != 6:
                raise RuntimeError("[flexiv::rdk::Robot] SendJointPosition: robot is not in NRT_JOINT_POSITION mode")
            if not self.operational():
                raise RuntimeError("[flexiv::rdk::Robot] SendJointPosition: robot is not operational")
            self._advance()
            g = self.gripper
            self.sent.append({"t_ns": timing.wall_ns(), "q_d": vec[0], "dq_d": vec[1], "dq_max": vec[2],
                              "ddq_max": vec[3], "q": self.q.copy(), "dq": self.dq.copy(),
                              "gripper_target": g.target_m, "gripper_width": g.width_m})
            self.target = (*vec, timing.wall_monotonic_s())

    def stop(self) -> None:
        """Decelerate to rest within the last command's acceleration bound, then IDLE (blocks)."""
        self.log_call("Stop")
        while True:
            with self.lock:
                self._advance()
                if self.target is None or not np.any(self.dq):
                    self.dq[:] = 0.0
                    self.mode, self.target = 1, None
                    return
                _, _, vmax, amax, _ = self.target
                self.target = (self.q.copy(), np.zeros(DOF), vmax, amax, timing.wall_monotonic_s())
            timing.wall_sleep_s(0.002)

    # ------------------------------------------------------------------ motion
    def _advance(self) -> None:
        now = timing.wall_monotonic_s()
        self.gripper.advance(now)
        dt_total, self._t_last = now - self._t_last, now
        if self.target is None or self.mode != 6 or not self.servo_on:
            self.dq[:] = 0.0
            return
        q_d, dq_d, vmax, amax, t_cmd = self.target
        vmax = np.minimum(vmax, self.dq_max)
        n = min(int(np.ceil(dt_total / SUBSTEP_S)), 1000)
        if n <= 0:
            return
        dt = dt_total / n if dt_total < 1000 * SUBSTEP_S else SUBSTEP_S
        t = now - n * dt
        for _ in range(n):
            t += dt
            ref = q_d + dq_d * (t - t_cmd)
            e = ref - self.q
            if not np.any(dq_d) and np.all(np.abs(e) < SNAP_RAD) and np.all(np.abs(self.dq) < 1e-6):
                self.q, self.dq = np.clip(ref, self.q_min, self.q_max), np.zeros(DOF)
                continue
            fb = np.sign(e) * np.minimum(np.abs(e) / max(TAU_TRACK_S, dt), np.sqrt(2.0 * amax * np.abs(e)))
            v = np.clip(np.clip(dq_d + fb, -vmax, vmax), self.dq - amax * dt, self.dq + amax * dt)
            self.q = np.clip(self.q + v * dt, self.q_min, self.q_max)
            self.dq = v

    def close_record(self) -> None:
        if self._record is not None:
            self._record.close()
            self._record = None


class World:
    """The fake robots reachable from this process, by serial number."""

    def __init__(self):
        self.robots: dict[str, SimRobot] = {}
        self.connect_timeout_s = 0.1  # how long Robot() searches before "Failed to connect"

    def add_robot(self, serial: str = "Rizon4-123456", q0_rad=None, **kw) -> SimRobot:
        sim = SimRobot(serial, q0_rad, **kw)
        self.robots[serial] = sim
        return sim

    def reset(self) -> None:
        for r in self.robots.values():
            r.close_record()
        self.robots.clear()

    def from_env(self) -> None:
        """AGRT_FAKE_FLEXIVRDK_ROBOT=<serial> [AGRT_FAKE_FLEXIVRDK_Q0=a,b,..] [AGRT_FAKE_FLEXIVRDK_RECORD=path]."""
        serial = os.environ.get("AGRT_FAKE_FLEXIVRDK_ROBOT")
        if serial:
            q0 = os.environ.get("AGRT_FAKE_FLEXIVRDK_Q0")
            self.add_robot(serial, [float(v) for v in q0.split(",")] if q0 else None,
                           record_path=os.environ.get("AGRT_FAKE_FLEXIVRDK_RECORD") or None)
