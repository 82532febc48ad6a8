"""A chain of Damiao motors on one CAN bus, host side: send frames, keep each motor's newest feedback.

:class:`MotorChain` opens the python-can bus, runs one receive thread that decodes feedback
frames (``motor id + 0x10``) into a per-motor slot, and tracks for each motor the oldest
request it has not answered yet, so a silent motor is told apart from a host that simply
sent nothing (a stalled loop must not read as a dead motor). Sending is serialised by a lock;
every method is safe from any thread. Protocol details live in :mod:`drivers.damiao`.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable, Sequence

import can

from agrt import timing
from agrt.errors import DriverError
from drivers import damiao as dm

log = logging.getLogger("drivers.damiao_chain")


def open_bus(interface: str, channel: str, port: int | None = None) -> can.BusABC:
    """A python-can bus for the simulated motors or the driver (classic CAN, 11-bit ids)."""
    kw: dict = {}
    if interface == "udp_multicast":
        kw = {"fd": False, "hop_limit": 0, **({"port": port} if port else {})}
    elif port is not None:
        raise DriverError(f"CAN interface {interface!r}: 'port' applies only to udp_multicast")
    return can.Bus(interface=interface, channel=channel, **kw)


@dataclass(frozen=True)
class Reading:
    """Newest feedback of one motor (values at their quantization bin's centre), when it arrived
    (monotonic s), and the oldest request it has not answered (None: all answered)."""

    fb: dm.Feedback | None
    t_rx_s: float
    t_unanswered_s: float | None  # oldest request sent since the last feedback


class MotorChain:
    """Motors ``chain`` (CAN ids and types) on ``interface``/``channel``; ``where`` prefixes errors."""

    def __init__(self, chain: Sequence[dm.ChainMotor], interface: str, channel: str, *, port: int | None = None,
                 where: str = "damiao chain"):
        self.chain, self.where = list(chain), where
        self.types = [dm.motor_type(m.type_name) for m in self.chain]
        self._index = {m.can_id + dm.FEEDBACK_OFFSET: i for i, m in enumerate(self.chain)}
        try:
            self._bus = open_bus(interface, channel, port)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise DriverError(f"{where}: cannot open CAN interface {interface!r} channel {channel!r}: {e}; "
                              f"check that the adapter is plugged in and the link is up "
                              f"(`ip link set {channel} up type can bitrate 1000000`)") from None
        n = len(self.chain)
        self._lock = threading.Lock()
        self._tx_lock = threading.Lock()
        self._fb: list[dm.Feedback | None] = [None] * n
        self._t_rx = [0.0] * n
        self._t_unanswered: list[float | None] = [None] * n
        self.frames_tx = self.frames_rx = 0
        self._stop = threading.Event()
        self.rx_error: str | None = None
        self._thread = threading.Thread(target=self._rx_loop, name=f"can-rx-{channel}", daemon=True)
        self._thread.start()

    def label(self, i: int) -> str:
        m = self.chain[i]
        return f"motor 0x{m.can_id:02X} ({m.name}, {m.type_name})"

    # ------------------------------------------------------------------ sending
    def send_special(self, frame: bytes, idx: Sequence[int] | None = None) -> None:
        """Send one special frame (dm.ENABLE, ...) to the motors ``idx`` (default: all)."""
        for i in range(len(self.chain)) if idx is None else idx:
            self._send(i, frame)

    def send_mit(self, cmds: Sequence[dm.MitCommand]) -> None:
        """One MIT command per motor, chain order."""
        for i, (c, mt) in enumerate(zip(cmds, self.types)):
            self._send(i, dm.pack_mit(c, mt))

    def _send(self, i: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=self.chain[i].can_id + dm.MIT_OFFSET, data=data, is_extended_id=False)
        with self._lock:  # before sending: the answer may arrive before send() returns
            if self._t_unanswered[i] is None:
                self._t_unanswered[i] = timing.wall_monotonic_s()
        with self._tx_lock:
            self._bus.send(msg, timeout=0.01)
            self.frames_tx += 1

    # ------------------------------------------------------------------ receiving
    def readings(self) -> list[Reading]:
        with self._lock:
            return [Reading(f, t, u) for f, t, u in zip(self._fb, self._t_rx, self._t_unanswered)]

    def wait_for(self, ok: Callable[[int, dm.Feedback], bool], idx: Sequence[int], timeout_s: float,
                 after_s: float, resend: Callable[[list[int]], None] | None = None,
                 resend_s: float = 0.02) -> list[int]:
        """Wait until each motor in ``idx`` sent feedback after ``after_s`` satisfying ``ok``;
        ``resend(missing)`` every ``resend_s``. Returns the indices still not satisfied."""
        deadline = timing.wall_monotonic_s() + timeout_s
        t_resend = timing.wall_monotonic_s() + resend_s
        while True:
            with self._lock:
                missing = [i for i in idx if not (self._fb[i] is not None and self._t_rx[i] > after_s
                                                  and ok(i, self._fb[i]))]
            now = timing.wall_monotonic_s()
            if not missing or now > deadline:
                return missing
            if resend is not None and now > t_resend:
                resend(missing)
                t_resend = now + resend_s
            timing.wall_sleep_s(0.001)

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(0.01)
            except (can.CanError, OSError) as e:
                if not self._stop.is_set():
                    self.rx_error = f"CAN receive failed: {type(e).__name__}: {e}"
                    log.error("%s: %s", self.where, self.rx_error)
                return
            if msg is None or msg.is_extended_id or msg.is_error_frame:
                continue
            i = self._index.get(msg.arbitration_id)
            if i is None or len(msg.data) != dm.FRAME_LEN:
                continue  # other traffic (own frames on udp_multicast, other devices)
            # Bin centres: the unbiased reading of the firmware's truncated fixed point.
            fb = dm.feedback_bin_centre(dm.unpack_feedback(bytes(msg.data), self.types[i]), self.types[i])
            t = timing.wall_monotonic_s()
            with self._lock:
                self._fb[i], self._t_rx[i], self._t_unanswered[i] = fb, t, None
                self.frames_rx += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._bus.shutdown()
