"""Robotiq 2F-85 through the Robotiq URCap's ASCII socket on the UR controller (port 63352).

Commands are lines: ``SET POS 128`` (answer ``ack``), ``GET POS`` (answer ``POS 128``); the
variables used here are ACT (activate), GTO (go to the request), POS (0 open .. 255 closed),
SPE/FOR (speed/force 0..255), STA (3 = activated). A worker thread owns the socket: it sends a
changed position request and polls the position every ``poll_s``, so the 500 Hz servo loop
never waits on the gripper. Width <-> POS is linear over the stroke (85 mm); one POS step is
0.33 mm, the resolution of every width this module reports or commands.
"""

from __future__ import annotations

import socket
import threading

from agrt import timing
from agrt.errors import DriverError

STROKE_M = 0.085


def width_to_pos(width_m: float, stroke_m: float = STROKE_M) -> int:
    """Opening width (m, 0 closed .. stroke open) -> POS 0 (open) .. 255 (closed)."""
    return int(min(255, max(0, round((1.0 - width_m / stroke_m) * 255.0))))


def pos_to_width(pos: int, stroke_m: float = STROKE_M) -> float:
    return stroke_m * (1.0 - pos / 255.0)


class RobotiqSocket:
    """One connection to the URCap socket at (host, port); thread-safe requests."""

    def __init__(self, host: str, port: int = 63352, timeout_s: float = 1.0, poll_s: float = 0.01,
                 speed: int = 255, force: int = 150):
        self.where = f"Robotiq socket {host}:{port}"
        for name, v in (("speed", speed), ("force", force)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise DriverError(f"{self.where}: gripper {name} = {v!r}; allowed: integer 0..255")
        self.poll_s, self.speed, self.force = poll_s, speed, force
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as e:
            raise DriverError(f"{self.where}: cannot connect ({e}); is the Robotiq URCap installed "
                              "and the gripper powered?") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = b""
        self._io = threading.Lock()
        self._target_pos: int | None = None
        self._sent_pos: int | None = None
        self.width_m = pos_to_width(self.get("POS"))
        self.error: str | None = None  # set by the worker when the socket fails
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ requests
    def _line(self, text: str) -> str:
        with self._io:
            try:
                self._sock.sendall((text + "\n").encode())
                while b"\n" not in self._buf:
                    chunk = self._sock.recv(256)
                    if not chunk:
                        raise DriverError(f"{self.where}: connection closed by the controller")
                    self._buf += chunk
            except OSError as e:
                raise DriverError(f"{self.where}: '{text}' failed: {e}") from None
            line, self._buf = self._buf.split(b"\n", 1)
        return line.decode(errors="replace").strip()

    def get(self, var: str) -> int:
        rep = self._line(f"GET {var}")
        parts = rep.split()
        if len(parts) != 2 or parts[0] != var or not parts[1].isdigit():
            raise DriverError(f"{self.where}: 'GET {var}' answered {rep!r}; expected '{var} <int>'")
        return int(parts[1])

    def set(self, **values: int) -> None:
        text = "SET " + " ".join(f"{k} {int(v)}" for k, v in values.items())
        rep = self._line(text)
        if rep != "ack":
            raise DriverError(f"{self.where}: '{text}' answered {rep!r}; expected 'ack'")

    def activate(self, timeout_s: float = 5.0) -> None:
        """Activate (the fingers may move: call only when motion is allowed), then enable GTO."""
        if self.get("STA") != 3:
            self.set(ACT=1)
            deadline = timing.wall_monotonic_s() + timeout_s
            while self.get("STA") != 3:
                if timing.wall_monotonic_s() > deadline:
                    raise DriverError(f"{self.where}: not activated (STA 3) within {timeout_s} s")
                timing.wall_sleep_s(0.01)
        self.set(SPE=self.speed, FOR=self.force, GTO=1)

    # ------------------------------------------------------------------ worker
    def command_width(self, width_m: float) -> None:
        """Non-blocking: the worker sends it on its next pass (only if POS changes)."""
        self._target_pos = width_to_pos(width_m)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._work, name="robotiq", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                target = self._target_pos
                if target is not None and target != self._sent_pos:
                    self.set(POS=target)
                    self._sent_pos = target
                self.width_m = pos_to_width(self.get("POS"))
            except DriverError as e:
                self.error = str(e)
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        self._sock.close()
