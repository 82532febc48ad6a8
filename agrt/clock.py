"""Time stamps shared across processes and hosts.

All stamps on the bus are ``time.time_ns()`` (CLOCK_REALTIME) so that hosts synchronised by
chrony/PTP agree; local loop timing uses ``time.monotonic_ns()`` / ``perf_counter_ns()``.
"""

from __future__ import annotations

import time

NS_PER_S = 1_000_000_000


def now_ns() -> int:
    """Wall-clock time in ns, the time base of every stamp on the bus."""
    return time.time_ns()


def s_to_ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S
