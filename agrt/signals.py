"""Signals that set a threading.Event without deadlocking.

A handler that calls ``Event.set()`` runs in the main thread between two bytecodes; if the
main thread was inside that Event's own ``set``/``wait`` (holding its lock), the handler
blocks on the lock forever. Seen: a streamer that got SIGTERM twice (parent-death signal and
the test's) hung in ``Event.set`` for minutes, unkillable by SIGTERM. Here the handler only
sets a flag; a daemon thread sets the Event within ``POLL_S``.
"""

from __future__ import annotations

import signal
import threading

from agrt import timing

POLL_S = 0.01


def set_on_signals(event: threading.Event, signals=(signal.SIGTERM, signal.SIGINT)) -> dict:
    """Make each of ``signals`` set ``event`` (from a helper thread). Returns the previous
    handlers ({signum: handler}) for restoring. Call from the main thread."""
    hit = [False]

    def handler(signum, frame) -> None:  # no locks, no allocation-heavy work
        hit[0] = True

    def relay() -> None:
        while not hit[0] and not event.is_set():
            timing.wall_sleep_s(POLL_S)  # real time on any clock: a signal must reach the Event
        event.set()

    threading.Thread(target=relay, name="signal-relay", daemon=True).start()
    return {s: signal.signal(s, handler) for s in signals}
