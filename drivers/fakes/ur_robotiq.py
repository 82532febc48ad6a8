"""Fake Robotiq 2F-85 behind the URCap's ASCII socket on the UR controller (port 63352).

Protocol (one command per line, ASCII): ``SET <VAR> <int> [<VAR> <int> ...]`` answers ``ack``;
``GET <VAR>`` answers ``<VAR> <int>``. Variables: ACT (activate 0/1), GTO (go to 0/1), POS
(requested position on SET, actual on GET; 0 open .. 255 closed), PRE (echo of the request),
SPE / FOR (speed / force 0..255), STA (0 reset, 1 activating, 3 active), OBJ (0 moving,
1/2 object met while opening/closing, 3 at the requested position), FLT (0 no fault).
The fingers move toward the request at ``min_speed + (max_speed - min_speed) * SPE / 255``
(m/s of opening width) once activated with GTO 1; activation takes ``activate_s``. A bad
command answers ``?`` (as the URCap does for unknown input) and changes nothing.
"""

from __future__ import annotations

import socket
import threading

from agrt import timing
from drivers.fakes.ur_servers import read_lines

STROKE_M = 0.085


class FakeRobotiq:
    def __init__(self, stroke_m: float = STROKE_M, min_speed_m_s: float = 0.02, max_speed_m_s: float = 0.15,
                 activate_s: float = 0.05, pos0: int = 0):
        self.stroke_m, self.min_speed, self.max_speed = stroke_m, min_speed_m_s, max_speed_m_s
        self.activate_s = activate_s
        self.vars = {"ACT": 0, "GTO": 0, "PRE": pos0, "SPE": 255, "FOR": 150, "STA": 0, "OBJ": 0, "FLT": 0}
        self._pos = float(pos0)
        self._t = timing.wall_monotonic_s()
        self._t_act: float | None = None
        self._lock = threading.Lock()
        self.log: list[tuple[float, str]] = []  # (monotonic s, line) of every command received

    def width_m(self) -> float:
        with self._lock:
            self._advance()
            return self.stroke_m * (1.0 - self._pos / 255.0)

    def handle(self, sock: socket.socket) -> None:
        for line in read_lines(sock):
            sock.sendall((self.command(line) + "\n").encode())

    def command(self, line: str) -> str:
        with self._lock:
            self.log.append((timing.wall_monotonic_s(), line))
            self._advance()
            parts = line.split()
            if len(parts) == 2 and parts[0] == "GET" and (parts[1] in self.vars or parts[1] == "POS"):
                v = int(round(self._pos)) if parts[1] == "POS" else self.vars[parts[1]]
                return f"{parts[1]} {v}"
            if len(parts) >= 3 and parts[0] == "SET" and len(parts) % 2 == 1:
                pairs = list(zip(parts[1::2], parts[2::2]))
                if all(k in ("ACT", "GTO", "POS", "SPE", "FOR") and v.isdigit() and int(v) <= 255
                       for k, v in pairs):
                    for k, v in pairs:
                        self._set(k, int(v))
                    return "ack"
            return "?"

    def _set(self, key: str, value: int) -> None:
        if key == "POS":
            self.vars["PRE"] = value
        elif key == "ACT":
            self.vars["ACT"] = value
            if value and self.vars["STA"] == 0:
                self.vars["STA"], self._t_act = 1, timing.wall_monotonic_s()
            elif not value:
                self.vars.update(STA=0, GTO=0)
        else:
            self.vars[key] = value

    def _advance(self) -> None:
        t = timing.wall_monotonic_s()
        dt, self._t = t - self._t, t
        v = self.vars
        if v["STA"] == 1 and t - self._t_act >= self.activate_s:
            v["STA"] = 3
        if v["STA"] != 3 or not v["GTO"]:
            return
        speed_pos_s = (self.min_speed + (self.max_speed - self.min_speed) * v["SPE"] / 255.0) / self.stroke_m * 255
        err = v["PRE"] - self._pos
        step = speed_pos_s * dt
        self._pos = float(v["PRE"]) if abs(err) <= step else self._pos + step * (1 if err > 0 else -1)
        v["OBJ"] = 3 if self._pos == v["PRE"] else 0
