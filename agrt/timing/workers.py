"""Worker threads of a simulated participant: compute jobs hold the window, threads waiting for
data or simulated time do not (the asyncio participant's executor and ``Clock.wait_for``).

A job counts from its submission (before its thread runs: the event loop must never see the
participant idle in between) to its end. A thread blocked in ``wait_for`` is released by the
stepping thread — at a deterministic point, after a window's delivery — when its predicate
holds or its simulated deadline has passed; a released job counts as busy again at once.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable


@dataclass
class _Waiter:
    cond: threading.Condition
    predicate: Callable[[], bool]
    deadline_ns: int
    is_job: bool
    released: bool = False


class Workers:
    def __init__(self):
        self._lock = threading.Lock()
        self._jobs = self._blocked = 0
        self._waiters: list[_Waiter] = []
        self._local = threading.local()

    def job_started(self) -> None:
        with self._lock:
            self._jobs += 1

    def run_job(self, fn, *args, **kwargs):
        """``fn(*args, **kwargs)`` on a worker thread as a job started by ``job_started``."""
        self._local.job = True
        try:
            return fn(*args, **kwargs)
        finally:
            self._local.job = False
            with self._lock:
                self._jobs -= 1

    def busy(self) -> bool:
        """A job computes (neither finished nor waiting)."""
        with self._lock:
            return self._jobs > self._blocked

    def add_waiter(self, cond: threading.Condition, predicate, deadline_ns: int) -> _Waiter:
        """Register the calling thread (which holds ``cond``) as waiting."""
        w = _Waiter(cond, predicate, deadline_ns, getattr(self._local, "job", False))
        with self._lock:
            self._waiters.append(w)
            self._blocked += w.is_job
        return w

    def next_deadline_ns(self) -> int | None:
        with self._lock:
            return min((w.deadline_ns for w in self._waiters), default=None)

    def release(self, now_ns: int) -> bool:
        """Wake the waiters whose predicate holds or whose deadline passed; True if any woke."""
        with self._lock:
            waiters = list(self._waiters)
        woke = False
        for w in waiters:
            with w.cond:  # lock order cond -> _lock, as in add_waiter
                if w.predicate() or now_ns >= w.deadline_ns:
                    with self._lock:
                        self._waiters.remove(w)
                        self._blocked -= w.is_job
                    w.released = woke = True
                    w.cond.notify_all()
        return woke
