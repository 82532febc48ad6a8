"""Joint-state history of an arm, interpolated at a camera's exposure time (DESIGN §1)."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from agrt.errors import PerceptionError


class JointStateHistory:
    """Ring buffer of (t_ns, q_rad) samples, thread-safe (filled from a bus callback).

    ``at(t_ns)`` interpolates linearly between the two samples around ``t_ns``. A time older
    than the buffer or newer than the last sample by more than ``max_extrapolation_s`` is an
    error: a pose we cannot know must never be guessed.
    """

    def __init__(self, capacity: int = 2048, max_extrapolation_s: float = 0.02):
        self._t_ns: deque[int] = deque(maxlen=capacity)
        self._q: deque[np.ndarray] = deque(maxlen=capacity)
        self._lock = threading.Lock()
        self.max_extrapolation_ns = int(max_extrapolation_s * 1e9)

    def append(self, t_ns: int, q_rad: np.ndarray) -> None:
        with self._lock:
            if self._t_ns and t_ns <= self._t_ns[-1]:
                return  # out of order or duplicate: keep the history monotonic
            self._t_ns.append(int(t_ns))
            self._q.append(np.array(q_rad, dtype=float))

    def __len__(self) -> int:
        return len(self._t_ns)

    def latest(self) -> tuple[int, np.ndarray] | None:
        with self._lock:
            if not self._t_ns:
                return None
            return self._t_ns[-1], self._q[-1].copy()

    def samples_between(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """Samples with t0_ns < t <= t1_ns, oldest first: (t_ns (K,), [q_rad (n,)] * K)."""
        with self._lock:
            pairs = [(t, q) for t, q in zip(self._t_ns, self._q) if t0_ns < t <= t1_ns]
        return np.array([t for t, _ in pairs], dtype=np.int64), [q.copy() for _, q in pairs]

    def at(self, t_ns: int) -> np.ndarray:
        with self._lock:
            if not self._t_ns:
                raise PerceptionError("no joint state received yet; cannot pose the camera")
            ts = np.fromiter(self._t_ns, dtype=np.int64, count=len(self._t_ns))
            i = int(np.searchsorted(ts, t_ns))
            if i == 0:
                if ts[0] - t_ns > self.max_extrapolation_ns:
                    raise PerceptionError(
                        f"frame time is {(ts[0] - t_ns) / 1e6:.1f} ms older than the joint-state "
                        "history; cannot interpolate the camera pose"
                    )
                return self._q[0].copy()
            if i == len(ts):
                lag = t_ns - ts[-1]
                if lag > self.max_extrapolation_ns:
                    raise PerceptionError(
                        f"newest joint state is {lag / 1e6:.1f} ms older than the frame "
                        f"(allowed {self.max_extrapolation_ns / 1e6:.1f} ms): state stream stale"
                    )
                return self._q[-1].copy()
            t0, t1 = ts[i - 1], ts[i]
            s = (t_ns - t0) / (t1 - t0)
            return (1.0 - s) * self._q[i - 1] + s * self._q[i]
