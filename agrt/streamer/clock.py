"""Realtime scheduling and lateness statistics of the setpoint streamer (DESIGN §2, facts/apis.md §5).

The streamer's fixed-rate loop itself is :class:`agrt.timing.rate.RateLoop` (absolute deadlines
on the installed clock; on the wall clock a sleep until shortly before each deadline and a
busy-spin for the rest). Run it in its own process, in a thread that called :func:`try_realtime`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

import numpy as np

from agrt.errors import ConfigError

_MCL_CURRENT = 1
_MCL_FUTURE = 2


def _mlockall() -> str:
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return "mlockall unavailable (no libc)"
    libc = ctypes.CDLL(libc_name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return f"mlockall refused: {os.strerror(err)}"
    return "memory locked"


def _set_affinity(cpus: set[int]) -> str:
    try:
        os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError, ValueError) as e:
        return f"affinity refused: {e}"
    return f"cpus {sorted(os.sched_getaffinity(0))}"


def try_realtime(priority: int = 50, cpus: set[int] | None = None,
                 lock_memory: bool = False) -> str:
    """Ask for SCHED_FIFO ``priority`` for the calling thread (Linux schedules threads, so call
    it from the loop's own thread), optionally pin it to ``cpus`` and ``mlockall``.

    Never raises for a refusal: returns what it got, e.g. ``"SCHED_FIFO 50"`` or
    ``"SCHED_OTHER (SCHED_FIFO refused: [Errno 1] Operation not permitted)"``. An out-of-range
    priority is a configuration error and raises ConfigError.
    """
    parts = [_set_fifo(priority)]
    if cpus is not None:
        parts.append(_set_affinity(set(cpus)))
    if lock_memory:
        parts.append(_mlockall())
    return ", ".join(parts)


def _set_fifo(priority: int) -> str:
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER (SCHED_FIFO unsupported on this platform)"
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ConfigError(f"SCHED_FIFO priority must be in [{lo}, {hi}], got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as e:
        return f"SCHED_OTHER (SCHED_FIFO refused: {e})"
    return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"


def drop_realtime() -> None:
    """Return the calling thread to SCHED_OTHER (for tools that measure both)."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class LatenessStats:
    """Ring buffer of the last ``capacity`` tick latenesses (ns) plus an overrun count."""

    def __init__(self, capacity: int = 10_000) -> None:
        if capacity < 1:
            raise ConfigError(f"LatenessStats capacity must be >= 1, got {capacity}")
        self._buf_ns = np.zeros(capacity, dtype=np.int64)  # (capacity,)
        self._i = 0
        self.count = 0  # total samples ever added
        self.overruns = 0

    def add(self, lateness_ns: int, overruns: int = 0) -> None:
        self._buf_ns[self._i] = lateness_ns
        self._i = (self._i + 1) % self._buf_ns.shape[0]
        self.count += 1
        self.overruns += overruns

    def values_us(self) -> np.ndarray:
        """The stored latenesses (M,) in µs, oldest first."""
        n = min(self.count, self._buf_ns.shape[0])
        if self.count > self._buf_ns.shape[0]:
            ordered = np.concatenate([self._buf_ns[self._i :], self._buf_ns[: self._i]])
        else:
            ordered = self._buf_ns[:n]
        return ordered / 1e3

    def summary(self) -> dict[str, float]:
        """p50/p99/p99.9/max lateness in µs over the buffer, sample count and overruns."""
        v = self.values_us()
        if v.size == 0:
            nan = float("nan")
            return {"n": 0, "p50_us": nan, "p99_us": nan, "p999_us": nan, "max_us": nan,
                    "overruns": self.overruns}
        p50, p99, p999 = np.percentile(v, [50.0, 99.0, 99.9])
        return {"n": int(v.size), "p50_us": float(p50), "p99_us": float(p99),
                "p999_us": float(p999), "max_us": float(v.max()), "overruns": self.overruns}
