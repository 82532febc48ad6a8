"""The fixed-rate loop of the streamer and every driver (DESIGN §2, §5, facts/apis.md §5).

Ticks on absolute deadlines of the installed clock. On the wall clock: ``time.sleep`` to
``spin_s`` before each deadline, then a busy-wait, in a thread that may ask for SCHED_FIFO; a
tick more than one period late skips the missed ticks (counted in ``overruns``) so a stall
never causes a burst of catch-up ticks; tick indices stay on the original grid. On the
simulated clock every deadline is met exactly and lateness is zero.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from agrt.errors import ConfigError
from agrt.timing import clock as _clock


class RateLoop:
    def __init__(self, rate_hz: float, spin_s: float = 1.5e-4, rt_priority: int = 0, n_stats: int = 8192,
                 clock: _clock.Clock | None = None):
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"RateLoop rate_hz must be > 0, got {rate_hz}")
        if not (np.isfinite(spin_s) and spin_s >= 0):
            raise ConfigError(f"RateLoop spin_s must be >= 0 s, got {spin_s}")
        self.clock = clock or _clock.current()
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(spin_s * 1e9)
        self.rt_priority = rt_priority
        self.tick = -1
        self.overruns = 0
        self.last_late_ns = 0
        self.realtime = "simulated time" if self.clock.simulated else "SCHED_OTHER (not requested)"
        self._t0_ns: int | None = None
        self._late_ns = np.zeros(n_stats, dtype=np.int64)  # ring of tick lateness
        self._n = 0

    def enter_realtime(self) -> str:
        """Ask for SCHED_FIFO for the calling thread (wall clock only); fall back to normal
        scheduling and say why."""
        if self.rt_priority > 0 and not self.clock.simulated:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                self.realtime = f"SCHED_FIFO {self.rt_priority}"
            except (OSError, AttributeError) as e:
                self.realtime = f"SCHED_OTHER (SCHED_FIFO {self.rt_priority} refused: {e})"
        return self.realtime

    def start(self, first_deadline_ns: int | None = None) -> None:
        """Anchor the grid: tick 0 is due now (or at ``first_deadline_ns``, loop time)."""
        self._t0_ns = self.clock.monotonic_ns() if first_deadline_ns is None else first_deadline_ns
        self.tick = -1

    def wait(self) -> int:
        """Block until the next deadline; return the tick index (lateness in ``last_late_ns``)."""
        if self._t0_ns is None:
            self.start()
        self.tick += 1
        deadline = self._t0_ns + self.tick * self.period_ns
        now = self.clock.monotonic_ns()
        if now > deadline + self.period_ns:
            missed = (now - deadline) // self.period_ns
            self.tick += missed
            self.overruns += missed
            deadline += missed * self.period_ns
        self.clock.sleep_until_monotonic_ns(deadline, self.spin_ns)
        self.last_late_ns = self.clock.monotonic_ns() - deadline
        self._late_ns[self._n % len(self._late_ns)] = self.last_late_ns
        self._n += 1
        return self.tick

    def catch_up(self) -> int:
        """Skip the ticks missed since ``wait`` returned (a stall inside the tick: the process
        preempted in a hardware read); the tick index is that of the latest deadline passed.
        Without it, setpoints that arrived during the stall read as coming from the future
        (measured: a fresh setpoint refused as 69 ms ahead of a UR driver's tick). Counted in
        ``overruns``."""
        if self._t0_ns is None:
            return self.tick
        missed = (self.clock.monotonic_ns() - self._t0_ns) // self.period_ns - self.tick
        if missed > 0:
            self.tick += missed
            self.overruns += missed
        return self.tick

    def scheduled_monotonic_ns(self) -> int:
        return self._t0_ns + self.tick * self.period_ns

    def scheduled_ns(self) -> int:
        """Scheduled time of the current tick in the bus time base, ns."""
        t = self.scheduled_monotonic_ns()
        if self.clock.simulated:
            return t
        return t + (self.clock.now_ns() - self.clock.monotonic_ns())

    def stats(self) -> dict[str, Any]:
        late_us = self._late_ns[: min(self._n, len(self._late_ns))] / 1e3
        if late_us.size == 0:
            return {"ticks": 0, "overruns": self.overruns, "clock": self.realtime}
        p50, p99, p999 = np.percentile(late_us, [50, 99, 99.9])
        return {"ticks": self.tick + 1, "overruns": self.overruns, "clock": self.realtime,
                "late_p50_us": float(p50), "late_p99_us": float(p99), "late_p999_us": float(p999),
                "late_max_us": float(late_us.max()), "period_us": self.period_ns / 1e3}
