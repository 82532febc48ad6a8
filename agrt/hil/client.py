"""The harness side of the bus: one session that records an arm's state and liveliness,
queries info/control, puts setpoints and e-stops, and streams time-parametrised plans.

Times: ``t_ns`` are bus stamps (wall clock, ``agrt.timing.now_ns``); ``t_rx_ns`` is when a state
reached this process, on the same clock. Everything received is kept for the report and plot.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from agrt import timing
from agrt.bus.messages import ArmState, ControlReply, ControlRequest, DriverInfo, EStop, Setpoint
from agrt.bus.session import Bus
from agrt.timing import now_ns
from agrt.config.rig import BusConfig
from agrt.errors import BusError, DecodeError, DriverError

Plan = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]  # t_s -> (q_rad, dq_rad_s, ddq_rad_s2)
ESTOP_SOURCE = "agrt-hil"


@dataclass
class Sent:
    """Setpoints put by one ``stream`` call; arrays (N,) / (N, n)."""

    t_ns: np.ndarray  # send time = the setpoint's t_ns
    seq: np.ndarray
    deadline_ns: np.ndarray
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    t0_ns: int  # plan time 0


class ArmClient:
    """Watches and commands one arm. ``close()`` always (a subscriber keeps the process alive)."""

    def __init__(self, bus_cfg: BusConfig, arm: str, role: str = "hil"):
        self.arm = arm
        self.bus = Bus(bus_cfg, role)
        k = self.bus.keys
        self._lock = threading.Lock()
        self.states: list[tuple[int, ArmState]] = []  # (t_rx_ns, state)
        self.alive_events: list[tuple[int, bool]] = []  # (t_rx_ns, alive)
        self.sent_log: list[Sent] = []
        self.seq = 0
        try:
            self.bus.subscribe(k.state(arm), ArmState, self._on_state)
            self.bus.watch_alive(k.alive(arm), self._on_alive)
            self._sp_pub = self.bus.publisher(k.setpoint(arm), realtime=True)
            self._estop_pub = self.bus.publisher(k.estop, realtime=True)
        except Exception:
            self.bus.close()
            raise

    def close(self) -> None:
        self.bus.close()

    def _on_state(self, st: ArmState) -> None:
        if st.arm == self.arm:
            with self._lock:
                self.states.append((now_ns(), st))

    def _on_alive(self, _key: str, alive: bool) -> None:
        with self._lock:
            self.alive_events.append((now_ns(), alive))

    # ------------------------------------------------------------------ reading
    def last(self) -> ArmState | None:
        with self._lock:
            return self.states[-1][1] if self.states else None

    def since(self, t_rx_ns: int) -> list[tuple[int, ArmState]]:
        """States received at or after ``t_rx_ns``."""
        with self._lock:
            return [x for x in self.states if x[0] >= t_rx_ns]

    def wait_state(self, pred: Callable[[ArmState], bool], timeout_s: float, what: str,
                   after_rx_ns: int | None = None) -> tuple[int, ArmState]:
        """First state received after ``after_rx_ns`` (default: now) meeting ``pred``;
        DriverError on timeout."""
        after_rx_ns = now_ns() if after_rx_ns is None else after_rx_ns
        deadline = timing.wall_monotonic_s() + timeout_s
        i = 0
        while True:
            with self._lock:
                new, i = self.states[i:], len(self.states)
            for t_rx, st in new:
                if t_rx >= after_rx_ns and pred(st):
                    return t_rx, st
            if timing.wall_monotonic_s() > deadline:
                last = self.last()
                got = "no state at all" if last is None else f"mode {last.mode}, faults {last.faults}"
                raise DriverError(f"arm '{self.arm}': {what} not seen within {timeout_s:.1f} s ({got})")
            timing.wall_sleep_s(0.001)

    def wait_alive(self, alive: bool, timeout_s: float, after_rx_ns: int = 0) -> int:
        """Receive time of the first liveliness event ``alive`` after ``after_rx_ns``."""
        deadline = timing.wall_monotonic_s() + timeout_s
        while timing.wall_monotonic_s() < deadline:
            with self._lock:
                hit = [t for t, a in self.alive_events if a == alive and t >= after_rx_ns]
            if hit:
                return hit[0]
            timing.wall_sleep_s(0.001)
        raise DriverError(f"arm '{self.arm}': liveliness token {'appearing' if alive else 'vanishing'} "
                          f"not seen within {timeout_s:.1f} s")

    # ------------------------------------------------------------------ queries
    def info(self, timeout_s: float = 2.0) -> DriverInfo:
        try:
            return DriverInfo.decode(self.bus.query(self.bus.keys.info(self.arm), timeout_s=timeout_s))
        except (BusError, DecodeError) as e:
            raise DriverError(f"arm '{self.arm}': info query failed: {e}") from None

    def control(self, command: str, reason: str, timeout_s: float = 5.0) -> ControlReply:
        try:
            payload = self.bus.query(self.bus.keys.control(self.arm), ControlRequest(command, reason).encode(),
                                     timeout_s=timeout_s)
            return ControlReply.decode(payload)
        except (BusError, DecodeError) as e:
            raise DriverError(f"arm '{self.arm}': control '{command}' failed: {e}") from None

    def enable(self, reason: str) -> ControlReply:
        """Enable (or reset the setpoint session of an enabled driver). ``seq`` keeps increasing
        across sessions, so a state's ``last_applied_seq`` never confuses two sessions."""
        rep = self.control("enable", reason)
        if not rep.ok:
            raise DriverError(f"arm '{self.arm}': enable refused in mode {rep.mode}: {rep.message}")
        return rep

    def estop(self, engaged: bool, reason: str) -> int:
        t = now_ns()
        self._estop_pub.put(EStop(ESTOP_SOURCE, reason, t, engaged).encode())
        return t

    def put_one(self, q_rad: np.ndarray, deadline_ns: int, t_ns: int | None = None) -> int:
        """One resting setpoint with an explicit deadline (e.g. already expired); returns its seq."""
        self.seq += 1
        t = now_ns() if t_ns is None else t_ns
        z = np.zeros(len(q_rad))
        self._sp_pub.put(Setpoint(self.arm, self.seq, t, deadline_ns, np.asarray(q_rad, float), z, z).encode())
        return self.seq

    # ------------------------------------------------------------------ streaming
    def stream(self, plan: Plan, duration_s: float, rate_hz: float, deadline_s: float,
               stop: threading.Event | None = None, on_sent: Callable | None = None) -> Sent:
        """Put ``plan(t_s)`` at ``rate_hz`` on an absolute schedule for ``duration_s``; each
        setpoint is the plan at its own send time ``t_ns`` and expires ``deadline_s`` later;
        ``on_sent(t_ns, seq, q_rad)`` after each put."""
        rows: list[tuple] = []
        t0_ns = now_ns()
        k = 0
        while (t_ns := now_ns()) - t0_ns < duration_s * 1e9 and not (stop is not None and stop.is_set()):
            q, dq, ddq = plan((t_ns - t0_ns) / 1e9)
            self.seq += 1
            dl = t_ns + int(deadline_s * 1e9)
            self._sp_pub.put(Setpoint(self.arm, self.seq, t_ns, dl, q, dq, ddq, None, -1).encode())
            rows.append((t_ns, self.seq, dl, q, dq))
            if on_sent is not None:
                on_sent(t_ns, self.seq, q)
            k += 1
            timing.wall_sleep_s(max(0.0, (t0_ns + k * 1e9 / rate_hz - now_ns()) / 1e9))
        sent = _to_sent(rows, t0_ns)
        with self._lock:
            self.sent_log.append(sent)
        return sent


def read_record(path: str | Path) -> Sent:
    """The lines a ``stream_child --record`` wrote (a torn last line is skipped)."""
    rows = []
    for line in Path(path).read_text().splitlines():
        f = line.split()
        try:
            rows.append((int(f[0]), int(f[1]), 0, np.array([float(x) for x in f[2:]]), np.zeros(len(f) - 2)))
        except (ValueError, IndexError):
            continue
    if rows and any(len(r[3]) != len(rows[0][3]) for r in rows):
        rows = [r for r in rows if len(r[3]) == len(rows[0][3])]
    return _to_sent(rows, rows[0][0] if rows else 0)


def _to_sent(rows: list[tuple], t0_ns: int) -> Sent:
    if not rows:
        z = np.zeros(0, dtype=np.int64)
        return Sent(z, z, z, np.zeros((0, 0)), np.zeros((0, 0)), t0_ns)
    t, seq, dl, q, dq = zip(*rows)
    i64 = np.int64
    return Sent(np.array(t, i64), np.array(seq, i64), np.array(dl, i64), np.array(q), np.array(dq), t0_ns)

