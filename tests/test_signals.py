"""agrt.signals: a signal landing while the main thread holds the Event's lock."""

from __future__ import annotations

import signal
import threading

from agrt.signals import set_on_signals


def test_a_signal_inside_event_set_does_not_deadlock():
    ev = threading.Event()
    old = set_on_signals(ev, (signal.SIGUSR1,))
    try:
        handler = signal.getsignal(signal.SIGUSR1)
        done = threading.Event()

        def land_inside_set():  # what the interpreter does when the signal hits Event.set
            with ev._cond:
                handler(signal.SIGUSR1, None)
            done.set()

        t = threading.Thread(target=land_inside_set, daemon=True)
        t.start()
        assert done.wait(2.0), "handler blocked on the Event's lock"
        assert ev.wait(2.0), "event not set after the signal"
    finally:
        signal.signal(signal.SIGUSR1, old[signal.SIGUSR1])


def test_a_real_signal_sets_the_event():
    ev = threading.Event()
    old = set_on_signals(ev, (signal.SIGUSR1,))
    try:
        signal.raise_signal(signal.SIGUSR1)
        signal.raise_signal(signal.SIGUSR1)  # a second one while the first is relayed
        assert ev.wait(2.0)
    finally:
        signal.signal(signal.SIGUSR1, old[signal.SIGUSR1])
