"""The one clock interface every timed part of agrt reads (DESIGN §8, docs/runtime.md).

Two implementations: :class:`WallClock` (hardware, HIL, the realtime rehearsal) and
:class:`agrt.timing.sim.SimClock` (lockstep simulated time). A process installs one clock at
start (:func:`install`); code reads it with :func:`current` or the module functions
(:func:`now_ns`, :func:`sleep_s`, ...). Nothing outside ``agrt/timing`` calls ``time.*`` or
``asyncio.sleep`` for timing (``tests/test_timing_source.py`` checks the tree).

Two time bases: ``now_ns`` is the bus time base (every stamp on the bus: CLOCK_REALTIME on a
wall clock, so hosts synchronised by chrony/PTP agree; simulated time in lockstep) and
``monotonic_ns`` the local loop time (deadlines, timeouts); on a simulated clock both are the
same. ``perf_s``/``cpu_s`` measure compute for latency accounting, never schedule anything.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import threading
import time
from typing import Callable

NS_PER_S = 1_000_000_000


class Clock(abc.ABC):
    """Time and sleeping for one process. Units in names; all ``*_ns`` are integers."""

    simulated: bool = False

    @abc.abstractmethod
    def now_ns(self) -> int:
        """Bus time base, ns."""

    @abc.abstractmethod
    def monotonic_ns(self) -> int:
        """Local loop time, ns (never goes back)."""

    @abc.abstractmethod
    def sleep_until_monotonic_ns(self, t_ns: int, spin_ns: int = 0) -> None:
        """Block the calling (stepping) thread until ``monotonic_ns() >= t_ns``; a wall clock
        sleeps to ``t_ns - spin_ns`` and busy-waits the rest."""

    def sleep_s(self, dt_s: float) -> None:
        self.sleep_until_monotonic_ns(self.monotonic_ns() + max(0, int(dt_s * NS_PER_S)))

    def sleep_until_ns(self, t_ns: int) -> None:
        """Sleep until the bus time ``now_ns()`` reaches ``t_ns``."""
        self.sleep_s((t_ns - self.now_ns()) / NS_PER_S)

    @abc.abstractmethod
    def wait_for(self, cond: threading.Condition, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """``cond.wait_for(predicate, timeout_s)`` (caller holds ``cond``) with the timeout on
        this clock; a simulated clock treats the waiting thread as idle until it is woken."""

    async def asleep(self, dt_s: float) -> None:
        """Sleep in the running event loop (whose time is this clock's on a simulated clock)."""
        await asyncio.sleep(max(0.0, dt_s))

    async def await_timeout(self, aw, timeout_s: float | None):
        """``asyncio.wait_for`` on the event loop's clock."""
        return await asyncio.wait_for(aw, timeout_s)

    def exclusive(self):
        """Context for work that must not overlap a simulation step (control requests, query
        handlers); a no-op on a wall clock."""
        return contextlib.nullcontext()

    def new_event_loop(self) -> asyncio.AbstractEventLoop:
        return asyncio.new_event_loop()

    def describe(self) -> str:
        return "wall clock"


class WallClock(Clock):
    """Real time: CLOCK_REALTIME stamps, CLOCK_MONOTONIC deadlines, sleep-then-spin."""

    def now_ns(self) -> int:
        return time.time_ns()

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_monotonic_ns(self, t_ns: int, spin_ns: int = 0) -> None:
        # time.sleep overshoots ~80 us (p99 110 us here): sleep short of the deadline, spin the rest.
        left_ns = t_ns - spin_ns - time.monotonic_ns()
        if left_ns > 0:
            time.sleep(left_ns / NS_PER_S)
        while time.monotonic_ns() < t_ns:
            pass

    def wait_for(self, cond: threading.Condition, predicate: Callable[[], bool], timeout_s: float) -> bool:
        return cond.wait_for(predicate, max(0.0, timeout_s))

    def wall_minus_monotonic_ns(self) -> int:
        return time.time_ns() - time.monotonic_ns()


_current: Clock = WallClock()
_lock = threading.Lock()


def install(clock: Clock) -> Clock:
    """Make ``clock`` the process's clock (once at start, before any timed part runs)."""
    global _current
    with _lock:
        _current = clock
    return clock


def current() -> Clock:
    return _current


def now_ns() -> int:
    """Bus time base of the installed clock, ns."""
    return _current.now_ns()


def monotonic_ns() -> int:
    return _current.monotonic_ns()


def monotonic_s() -> float:
    return _current.monotonic_ns() / NS_PER_S


def sleep_s(dt_s: float) -> None:
    _current.sleep_s(dt_s)


async def asleep(dt_s: float) -> None:
    await _current.asleep(dt_s)


def perf_s() -> float:
    """Wall seconds for measuring compute (latency accounting, benchmarks); schedules nothing."""
    return time.perf_counter()


def cpu_s() -> float:
    """CPU seconds of this process (all threads)."""
    return time.process_time()


def wall_ns() -> int:
    """Wall-clock time whatever clock is installed: names of run directories, log lines."""
    return time.time_ns()


def wall_monotonic_s() -> float:
    """Wall time for guards that must hold on any clock (a hung peer, a process start)."""
    return time.monotonic()


def wall_sleep_s(dt_s: float) -> None:
    """Real sleep for the hardware boundary (fakes, device polling), never for simulated work."""
    time.sleep(max(0.0, dt_s))
