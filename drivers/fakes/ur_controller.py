"""A fake UR controller on loopback that the real ``ur_rtde`` clients connect to (DESIGN §9).

Servers (all on ``host``): RTDE 30004 (:mod:`drivers.fakes.ur_rtde_proto`), dashboard 29999
and the URScript sink 30002/30003 (:mod:`drivers.fakes.ur_servers`), Robotiq 63352
(:mod:`drivers.fakes.ur_robotiq`). ur_rtde 1.6.5 hard-codes 30004/29999/30003, so parallel
instances differ by address, not port: Linux routes all of 127.0.0.0/8 to loopback and
:func:`free_loopback_host` picks a 127.x.y.z on which every port is free.

The control script is not interpreted: an upload starts the "program" (runtime_state PLAYING,
``output_int_register_0`` = 1 ready) and the register handshake of ur_rtde's script is played:
command id in ``input_int_register_0``; RT commands (servoJ 11, speedJ 9, ...) are applied
without a reply, others answer 2 (done) until the client clears the register (0 -> 1 ready);
255 ends the script. Joints follow the newest servoJ/moveJ target at most ``v_max_rad_s``
(``tau_s`` > 0 adds a first-order lag); servoStop/stopJ/speedStop hold where the arm is.
Protective stop, e-stop and an external program stop can be injected; every servoJ received
is recorded (``servoj``: monotonic time, q, and whether the arm obeyed it).

ur_rtde's constructors hold the GIL while they wait for the server, so the fake cannot share
an interpreter with the client: it runs as its own process (:mod:`drivers.fakes.ur_process`,
which also serves a JSON test port for injection and the recorder):

    python -m drivers.fakes.ur_controller --host 127.0.0.5 [--q0 a,b,c,d,e,f] [--version 5.15.0.0]
"""

from __future__ import annotations

import itertools
import os
import socket
import struct
import sys
import threading
from dataclasses import dataclass

import numpy as np

from agrt import timing
from agrt.errors import DriverError
from drivers.fakes import ur_rtde_proto as P
from drivers.fakes.ur_robotiq import FakeRobotiq
from drivers.fakes.ur_servers import TcpServer, dashboard_handler, script_handler

PORTS = {"rtde": 30004, "dashboard": 29999, "script": 30003, "script_secondary": 30002, "robotiq": 63352}
RUNNING, POWER_OFF = 7, 3  # robot modes
NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 7  # safety modes
STOPPED, PLAYING, PAUSED = 1, 2, 4  # runtime states
SAFETY_NAMES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT"}
ROBOT_NAMES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
SAFETY_BITS = {1: 1 << 0, 2: 1 << 1, 3: 1 << 2, 5: 1 << 4, 6: (1 << 5) | (1 << 7), 7: (1 << 6) | (1 << 7)}
SERVOJ, STOP_SCRIPT, NO_CMD = 11, 255, 0
RT_COMMANDS = {9, 10, 11, 24, 3, 25, 41}  # speedJ, speedL, servoJ, servoL, forceMode, servoC, watchdog kick
HOLD_COMMANDS = {15, 16, 34, 35}  # speedStop, servoStop, stopJ, stopL
MOVEJ = 1
_hosts = itertools.count(1)


@dataclass(frozen=True)
class ServoJ:
    t_s: float  # monotonic time of receipt
    q_rad: np.ndarray  # (6,)
    time_s: float
    lookahead_s: float
    gain: float
    q_actual_rad: np.ndarray  # (6,) the fake arm's position when it arrived
    qd_actual_rad: np.ndarray  # (6,) and its velocity
    applied: bool  # False: the program was not running or the robot was stopped


def free_loopback_host(ports=tuple(PORTS.values())) -> str:
    """A 127.x.y.z (never 127.0.0.1) on which all ``ports`` can be bound right now."""
    pid = os.getpid()
    for _ in range(500):
        n = next(_hosts)
        host = f"127.{100 + pid % 150}.{(pid // 150) % 250 + 1}.{n % 250 + 2}"
        socks = []
        try:
            for port in ports:
                s = socket.socket()
                socks.append(s)
                s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise DriverError(f"no loopback address with free ports {list(ports)} found")


class FakeURController:
    def __init__(self, host: str = "127.0.0.1", q0_rad=None, *, version=(5, 15, 0, 0), v_max_rad_s: float = 3.14,
                 tau_s: float = 0.0, unlock_delay_s: float = 0.0, remote_control: bool = True,
                 gripper: FakeRobotiq | None = None, ports: dict | None = None):
        self.host, self.version = host, tuple(version)
        self.ports = {**PORTS, **(ports or {})}
        self.v_max_rad_s, self.tau_s, self.unlock_delay_s = v_max_rad_s, tau_s, unlock_delay_s
        self.remote_control = remote_control
        self.frozen = False
        self.gripper = gripper if gripper is not None else FakeRobotiq()
        self._lock = threading.Lock()
        self.q = np.zeros(6) if q0_rad is None else np.array(q0_rad, dtype=float)
        self.qd = np.zeros(6)
        self._target: np.ndarray | None = None
        self._t_phys = self._t0 = timing.wall_monotonic_s()
        self.robot_mode, self.safety_mode, self.runtime_state = RUNNING, NORMAL, STOPPED
        self._t_safety = 0.0
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.servoj: list[ServoJ] = []
        self.commands: list[tuple[float, int]] = []  # (monotonic s, command id) other than servoJ
        self.scripts = 0  # control scripts received
        self.dashboard_log: list[str] = []
        self._servers: list[TcpServer] = []
        self._sessions: list["RtdeSession"] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "FakeURController":
        specs = [("rtde", self._rtde_client), ("dashboard", dashboard_handler(self)),
                 ("script", script_handler(self)), ("script_secondary", script_handler(self)),
                 ("robotiq", self.gripper.handle)]
        try:
            for name, handler in specs:
                self._servers.append(TcpServer(self.host, self.ports[name], handler, name))
        except OSError as e:
            self.close()
            raise DriverError(f"fake UR controller: cannot listen on {self.host}:{self.ports[name]} "
                              f"({name}): {e}") from None
        return self

    def close(self) -> None:
        for s in self._servers:
            s.close()
        self._servers = []
        for sess in list(self._sessions):
            sess.stop()

    def __enter__(self) -> "FakeURController":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ injection
    def inject_protective_stop(self) -> None:
        with self._lock:
            self._safety_stop(PROTECTIVE_STOP, PAUSED)

    def inject_estop(self) -> None:
        with self._lock:
            self._safety_stop(ROBOT_EMERGENCY_STOP, STOPPED)

    def release_estop(self) -> None:
        with self._lock:
            if self.safety_mode == ROBOT_EMERGENCY_STOP:
                self.safety_mode, self.robot_mode = NORMAL, POWER_OFF  # power on + brake release needed

    def freeze_stream(self) -> None:
        """Every RTDE data stream stops (connections stay open): a hung link."""
        self.frozen = True

    def stop_program(self) -> None:
        """As if someone pressed stop on the pendant: the control script ends, the arm holds."""
        with self._lock:
            self._advance()
            self.runtime_state, self._target = STOPPED, None
            self.out_int[0] = 0

    def _safety_stop(self, mode: int, runtime: int) -> None:
        self._advance()
        self.safety_mode, self._t_safety = mode, timing.wall_monotonic_s()
        self.runtime_state, self._target, self.out_int[0] = runtime, None, 0

    # ------------------------------------------------------------------ arm model
    def _advance(self) -> None:
        """Integrate the joints to now (under the lock), in steps of at most 2 ms."""
        t = timing.wall_monotonic_s()
        dt_total, self._t_phys = t - self._t_phys, t
        if self._target is None or dt_total <= 0:
            self.qd = np.zeros(6)
            return
        q0 = self.q.copy()
        n = max(1, int(np.ceil(dt_total / 0.002)))
        dt = dt_total / n
        step = self.v_max_rad_s * dt
        for _ in range(n):
            err = self._target - self.q
            if self.tau_s > 0:
                self.q = self.q + np.clip(err * min(1.0, dt / self.tau_s), -step, step)
            else:  # exact within the speed limit: lands on the target bit for bit
                self.q = np.where(np.abs(err) <= step, self._target, self.q + np.clip(err, -step, step))
        self.qd = (self.q - q0) / dt_total

    def moving_allowed(self) -> bool:
        return self.runtime_state == PLAYING and self.safety_mode in (1, 2) and self.robot_mode == RUNNING

    def snapshot(self) -> dict:
        """Every output variable ur_rtde may ask for, at this instant."""
        with self._lock:
            self._advance()
            q, qd = self.q.copy(), self.qd.copy()
            status = (1 if self.robot_mode in (4, 5, 7) else 0) | (2 if self.runtime_state == PLAYING else 0)
            values = {"timestamp": timing.wall_monotonic_s() - self._t0, "actual_q": q, "target_q": q, "actual_qd": qd,
                      "target_qd": qd, "actual_current": 0.5 * qd, "robot_mode": self.robot_mode,
                      "safety_mode": self.safety_mode, "safety_status": self.safety_mode,
                      "safety_status_bits": SAFETY_BITS.get(self.safety_mode, 0), "runtime_state": self.runtime_state,
                      "robot_status_bits": status, "speed_scaling": 1.0, "target_speed_fraction": 1.0,
                      "joint_mode": [255] * 6}
            for i in range(48):
                values[f"output_int_register_{i}"] = self.out_int[i]
                values[f"output_double_register_{i}"] = self.out_double[i]
        return values

    # ------------------------------------------------------------------ control script
    def script_bytes(self, chunk: bytes, new_script: bool) -> None:
        with self._lock:
            if not new_script:
                return
            self.scripts += 1
            if self.robot_mode == RUNNING and self.safety_mode in (1, 2):  # else the controller refuses it
                self.runtime_state, self.out_int[0] = PLAYING, 1

    def on_input(self, values: dict) -> None:
        """A data package from a client's input recipe: the register handshake."""
        cmd = values.get("input_int_register_0")
        if cmd is None:
            return
        d = [values.get(f"input_double_register_{i}", 0.0) for i in range(11)]
        with self._lock:
            self._advance()
            ok = self.moving_allowed()
            if cmd == SERVOJ:
                self.servoj.append(ServoJ(timing.wall_monotonic_s(), np.array(d[:6]), d[8], d[9], d[10], self.q.copy(),
                                          self.qd.copy(), ok))
                if ok:
                    self._target = np.array(d[:6])
                return
            if cmd == NO_CMD:
                if self.runtime_state == PLAYING:
                    self.out_int[0] = 1
                return
            self.commands.append((timing.wall_monotonic_s(), cmd))
            if not ok or cmd in RT_COMMANDS:
                return
            if cmd == STOP_SCRIPT:
                self.runtime_state, self._target, self.out_int[0] = STOPPED, None, 0
                return
            if cmd in HOLD_COMMANDS:
                self._target = None
            elif cmd == MOVEJ:
                self._target = np.array(d[:6])
            self.out_int[0] = 2  # done; the client clears the register next

    # ------------------------------------------------------------------ dashboard
    def dashboard(self, line: str) -> str:
        with self._lock:
            self.dashboard_log.append(line)
            return self._dashboard(line)

    def _dashboard(self, line: str) -> str:
        v = ".".join(str(x) for x in self.version)
        running = self.runtime_state == PLAYING
        if line == "PolyscopeVersion":
            return f"URSoftware {v} (Jan 01 2025)"
        fixed = {"get serial number": "20235500001", "is in remote control": str(self.remote_control).lower(),
                 "robotmode": f"Robotmode: {ROBOT_NAMES.get(self.robot_mode, self.robot_mode)}",
                 "safetymode": f"Safetymode: {SAFETY_NAMES.get(self.safety_mode, self.safety_mode)}",
                 "safetystatus": f"Safetystatus: {SAFETY_NAMES.get(self.safety_mode, self.safety_mode)}",
                 "running": f"Program running: {str(running).lower()}",
                 "programState": f"{'PLAYING' if running else 'STOPPED'} rtde_control", "quit": "Disconnected",
                 "close safety popup": "closing safety popup", "close popup": "closing popup",
                 "get loaded program": "No program loaded"}
        if line in fixed:
            return fixed[line]
        if line == "unlock protective stop":
            if self.safety_mode != PROTECTIVE_STOP:
                return "Cannot unlock protective stop, robot is not protective stopped"
            if timing.wall_monotonic_s() - self._t_safety < self.unlock_delay_s:
                return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking"
            self.safety_mode = NORMAL
            return "Protective stop releasing"
        if line in ("power on", "brake release"):
            if self.safety_mode in (6, 7):
                return f"Cannot {line}: robot is emergency stopped"
            self.robot_mode = RUNNING if line == "brake release" else 5
            return "Powering on" if line == "power on" else "Brake releasing"
        if line == "power off":
            self.robot_mode, self.runtime_state, self._target = POWER_OFF, STOPPED, None
            return "Powering off"
        if line in ("stop", "pause"):
            if not running:
                return f"Failed to execute: {line}"
            self._advance()
            self.runtime_state, self._target, self.out_int[0] = (STOPPED if line == "stop" else PAUSED), None, 0
            return "Stopped" if line == "stop" else "Pausing program"
        if line == "play":
            return "Failed to execute: play"  # no .urp loaded in the fake
        return f"could not understand: '{line}'"

    # ------------------------------------------------------------------ RTDE
    def _rtde_client(self, sock: socket.socket) -> None:
        sess = RtdeSession(self, sock)
        self._sessions.append(sess)
        try:
            sess.run()
        finally:
            sess.stop()
            self._sessions.remove(sess)


class RtdeSession:
    """One RTDE client: requests answered in its thread, data packages streamed by another."""

    def __init__(self, ctrl: FakeURController, sock: socket.socket):
        self.ctrl, self.sock = ctrl, sock
        self._send_lock = threading.Lock()
        self.outputs: P.Recipe | None = None
        self.frequency_hz = 125.0
        self.inputs: dict[int, P.Recipe] = {}
        self._streaming = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def send(self, ptype: int, payload: bytes = b"") -> None:
        with self._send_lock:
            self.sock.sendall(P.packet(ptype, payload))

    def run(self) -> None:
        while (pkt := P.recv_packet(self.sock)) is not None:
            ptype, payload = pkt
            if ptype == P.V_PROTOCOL:
                self.send(ptype, b"\x01")
            elif ptype == P.V_CONTROLLER:
                self.send(ptype, struct.pack(">IIII", *self.ctrl.version))
            elif ptype == P.SETUP_OUTPUTS:
                self.frequency_hz = struct.unpack(">d", payload[:8])[0]
                self.outputs = P.Recipe(1, P.parse_names(payload[8:]))
                self.send(ptype, self.outputs.reply())
            elif ptype == P.SETUP_INPUTS:
                rec = P.Recipe(len(self.inputs) + 1, P.parse_names(payload))
                self.inputs[rec.id] = rec
                self.send(ptype, rec.reply())
            elif ptype == P.START:
                self.send(ptype, b"\x01" if self.outputs is not None else b"\x00")
                self._start_stream()
            elif ptype == P.PAUSE:
                self._streaming.clear()
                self.send(ptype, b"\x01")
            elif ptype == P.DATA and payload and payload[0] in self.inputs:
                self.ctrl.on_input(self.inputs[payload[0]].unpack(payload))

    def _start_stream(self) -> None:
        self._streaming.set()
        if self._thread is None and self.outputs is not None:
            self._thread = threading.Thread(target=self._stream, name="fake-ur-rtde-stream", daemon=True)
            self._thread.start()

    def _stream(self) -> None:
        period = 1.0 / max(1.0, min(self.frequency_hz, 500.0))
        t_next = timing.wall_monotonic_s()
        while not self._stop.is_set():
            if self._streaming.is_set() and not self.ctrl.frozen:
                try:
                    self.send(P.DATA, self.outputs.pack(self.ctrl.snapshot()))
                except OSError:
                    return
            t_next += period
            delay = t_next - timing.wall_monotonic_s()
            if delay > 0:
                timing.wall_sleep_s(delay)
            else:
                t_next = timing.wall_monotonic_s()  # fell behind: do not burst

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)


if __name__ == "__main__":
    from drivers.fakes.ur_process import main

    sys.exit(main())
