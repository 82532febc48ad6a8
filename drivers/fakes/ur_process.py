"""The fake UR controller as a process, plus its JSON test port and a client for tests.

Why a process: ur_rtde's constructors keep the GIL while they wait for the controller's
replies, so a fake in the client's interpreter deadlocks (measured: the RTDEReceiveInterface
constructor never returns). The test port (default 30999 on the fake's address; not a UR
port) takes one JSON object per line and answers one:

- ``{"op": "inject", "what": "protective_stop"|"estop"|"release_estop"|"stop_program"|"freeze"}``
  (``freeze``: the RTDE streams stop sending, as if the link hung)
- ``{"op": "set", "robot_mode": int, "safety_mode": int}``: start conditions (either key)
- ``{"op": "servoj", "since": i}``: servoJ records from index i (``t_s`` is CLOCK_MONOTONIC,
  comparable across processes on this host)
- ``{"op": "state"}``: joints, modes, scripts received, other commands, dashboard lines,
  gripper width and the gripper socket's command lines
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from agrt.signals import set_on_signals
from agrt.errors import DriverError
from drivers.fakes.ur_controller import PORTS, FakeURController, free_loopback_host
from drivers.fakes.ur_robotiq import FakeRobotiq
from drivers.fakes.ur_servers import TcpServer, read_lines

TEST_PORT = 30999
REPO = Path(__file__).resolve().parents[2]


def _answer(ctrl: FakeURController, req: dict) -> dict:
    op = req.get("op")
    if op == "inject":
        fn = {"protective_stop": ctrl.inject_protective_stop, "estop": ctrl.inject_estop,
              "release_estop": ctrl.release_estop, "stop_program": ctrl.stop_program,
              "freeze": ctrl.freeze_stream}.get(req.get("what"))
        if fn is None:
            return {"ok": False, "error": f"unknown injection {req.get('what')!r}"}
        fn()
        return {"ok": True}
    if op == "set":
        with ctrl._lock:
            ctrl.robot_mode = int(req.get("robot_mode", ctrl.robot_mode))
            ctrl.safety_mode = int(req.get("safety_mode", ctrl.safety_mode))
        return {"ok": True}
    if op == "servoj":
        with ctrl._lock:
            recs = ctrl.servoj[int(req.get("since", 0)):]
        return {"ok": True, "records": [
            {"t_s": r.t_s, "q_rad": r.q_rad.tolist(), "q_actual_rad": r.q_actual_rad.tolist(),
             "qd_actual_rad": r.qd_actual_rad.tolist(), "time_s": r.time_s,
             "lookahead_s": r.lookahead_s, "gain": r.gain, "applied": r.applied} for r in recs]}
    if op == "state":
        snap = ctrl.snapshot()
        with ctrl._lock:
            return {"ok": True, "q_rad": snap["actual_q"].tolist(), "robot_mode": ctrl.robot_mode,
                    "safety_mode": ctrl.safety_mode, "runtime_state": ctrl.runtime_state, "scripts": ctrl.scripts,
                    "commands": [c for _, c in ctrl.commands], "dashboard": list(ctrl.dashboard_log),
                    "gripper_width_m": ctrl.gripper.width_m(), "gripper_log": [ln for _, ln in ctrl.gripper.log]}
    return {"ok": False, "error": f"unknown op {op!r}; allowed: inject, set, servoj, state"}


def test_port_handler(ctrl: FakeURController):
    def handle(sock: socket.socket) -> None:
        for line in read_lines(sock):
            try:
                rep = _answer(ctrl, json.loads(line))
            except (ValueError, TypeError) as e:
                rep = {"ok": False, "error": f"bad request {line!r}: {e}"}
            sock.sendall((json.dumps(rep) + "\n").encode())
    return handle


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.fakes.ur_controller",
                                 description="Fake UR controller (RTDE, dashboard, script, Robotiq) on loopback")
    ap.add_argument("--host", default="127.0.0.1", help="loopback address to listen on (default 127.0.0.1)")
    ap.add_argument("--q0", help="initial joint angles, rad, comma-separated (default zeros)")
    ap.add_argument("--version", default="5.15.0.0", help="controller version major.minor.bugfix.build")
    ap.add_argument("--tau-s", type=float, default=0.0, help="first-order lag of the joints, s (0: exact)")
    ap.add_argument("--unlock-delay-s", type=float, default=0.0,
                    help="protective stop cannot be unlocked sooner (a real UR: 5 s)")
    ap.add_argument("--gripper-width-m", type=float, default=0.085, help="initial Robotiq opening, m")
    ap.add_argument("--test-port", type=int, default=TEST_PORT, help="JSON test port (0: none)")
    ap.add_argument("--rt-priority", type=int, default=30,
                    help="SCHED_FIFO priority of every thread (0: off; falls back where not permitted)")
    args = ap.parse_args(argv)
    if args.rt_priority > 0:  # threads inherit it: a controller's stream does not pause under load
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except (OSError, AttributeError) as e:
            print(f"ur_controller: SCHED_FIFO {args.rt_priority} refused ({e}); normal scheduling", file=sys.stderr)
    try:
        q0 = [float(x) for x in args.q0.split(",")] if args.q0 else None
        version = tuple(int(x) for x in args.version.split("."))
        if (q0 is not None and len(q0) != 6) or len(version) != 4:
            raise ValueError("--q0 needs 6 values and --version 4 numbers")
        pos0 = int(round((1.0 - args.gripper_width_m / 0.085) * 255))
        ctrl = FakeURController(args.host, q0, version=version, tau_s=args.tau_s, unlock_delay_s=args.unlock_delay_s,
                                gripper=FakeRobotiq(pos0=min(max(pos0, 0), 255))).start()
        extra = TcpServer(args.host, args.test_port, test_port_handler(ctrl), "test") if args.test_port else None
    except (ValueError, DriverError, OSError) as e:
        print(f"ur_controller: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    set_on_signals(stop)
    print(f"ready {args.host}", flush=True)
    try:
        stop.wait()
    finally:
        if extra is not None:
            extra.close()
        ctrl.close()
    return 0


class FakeURProcess:
    """Runs ``python -m drivers.fakes.ur_controller`` on a free loopback address; talks to its test port."""

    def __init__(self, q0_rad=None, *, host: str | None = None, extra_args: list[str] | None = None,
                 ready_timeout_s: float = 10.0):
        self.host = host or free_loopback_host((*PORTS.values(), TEST_PORT))
        argv = [sys.executable, "-m", "drivers.fakes.ur_controller", "--host", self.host, *(extra_args or [])]
        if q0_rad is not None:
            argv.append("--q0=" + ",".join(repr(float(x)) for x in q0_rad))  # "=": values may start with "-"
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self._ready_line(ready_timeout_s)
        if line.strip() != f"ready {self.host}":
            self.close()
            raise DriverError(f"fake UR controller on {self.host} did not start: {line.strip()}")
        self._sock = socket.create_connection((self.host, TEST_PORT), timeout=5.0)
        self._lines = read_lines(self._sock)
        self._lock = threading.Lock()

    def _ready_line(self, timeout_s: float) -> str:
        """The ready line; anything printed before it (warnings) is passed on in the error text."""
        out: list[str] = []

        def read() -> None:
            for line in self.proc.stdout:
                out.append(line)
                if line.startswith("ready "):
                    return

        t = threading.Thread(target=read, daemon=True)
        t.start()
        t.join(timeout_s)
        if out and out[-1].startswith("ready "):
            return out[-1]
        return "".join(out) or f"no ready line within {timeout_s} s"

    def request(self, op: str, **kw) -> dict:
        with self._lock:
            self._sock.sendall((json.dumps({"op": op, **kw}) + "\n").encode())
            rep = json.loads(next(self._lines))
        if not rep.get("ok"):
            raise DriverError(f"fake UR test port: {rep.get('error')}")
        return rep

    def inject(self, what: str) -> None:
        self.request("inject", what=what)

    def state(self) -> dict:
        return self.request("state")

    def servoj(self, since: int = 0) -> dict:
        """Records as arrays: t_s (N,), q_rad (N, 6), q_actual_rad (N, 6), applied (N,) and the params."""
        recs = self.request("servoj", since=since)["records"]
        out = {k: np.array([r[k] for r in recs], dtype=float) for k in ("t_s", "time_s", "lookahead_s", "gain")}
        for k in ("q_rad", "q_actual_rad", "qd_actual_rad"):
            out[k] = np.array([r[k] for r in recs], dtype=float).reshape(len(recs), 6)
        out["applied"] = np.array([r["applied"] for r in recs], dtype=bool)
        return out

    def close(self) -> None:
        if getattr(self, "_sock", None) is not None:
            self._sock.close()
            self._sock = None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def __enter__(self) -> "FakeURProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
