"""The subscriber side of lockstep: every sample a participant receives waits here until the
window it is due in, and goes to its callback then, in a fixed order (the barrier).

A sample stamped with step ``s`` is due at the start of window ``s + 1``. A tick carries, per
key, how many messages were stamped before its step (``cum``); the inbox waits until each
subscription holds exactly that many (minus what was stamped before it was declared), then
releases them ordered by (step, sender, sequence), followed by samples without a stamp (from a
process outside the simulation, delivered at the next window, uncounted). Probes (empty
samples with the probe flag, before the clock starts) only record who was heard.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import zenoh

from agrt.errors import ClockError
from agrt.timing import protocol as P


@dataclass
class Subscription:
    key: str
    callback: Callable[[Any], None]
    s0: int  # step during which it was declared (-1: before the clock started)
    baseline: int | None = 0  # messages on matching keys stamped <= s0 (None: learn at the next tick)
    delivered: int = 0
    held: list = field(default_factory=list)  # (Stamp, sample), not yet delivered
    external: list = field(default_factory=list)  # samples without a stamp
    probes: set = field(default_factory=set)  # senders heard by probe
    matches: dict = field(default_factory=dict)  # key -> intersects self.key

    def matching(self, key: str) -> bool:
        m = self.matches.get(key)
        if m is None:
            m = self.matches[key] = zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(self.key))
        return m


class Inbox:
    def __init__(self, name: str):
        self.name = name
        self._cv = threading.Condition()
        self._subs: list[Subscription] = []
        self._gone: dict[str, int] = {}  # dropped sender -> its last acknowledged step

    def add(self, key: str, callback: Callable[[Any], None], step: int) -> Subscription:
        """A subscription declared during ``step`` (-1: before the clock started)."""
        with self._cv:
            sub = Subscription(key, callback, step, 0 if step < 0 else None)
            self._subs.append(sub)
        return sub

    def on_data(self, sub: Subscription, sample) -> None:
        """zenoh's callback thread: keep the sample until it is due."""
        att = sample.attachment
        stamp = P.Stamp.unpack(att.to_bytes() if att is not None else None)
        with self._cv:
            if stamp is None:
                sub.external.append(sample)
            elif stamp.probe:
                sub.probes.add(stamp.sender)
            elif stamp.step > sub.s0 and stamp.step <= self._gone.get(stamp.sender, stamp.step):
                sub.held.append((stamp, sample))
            else:
                return
            self._cv.notify_all()

    def heard_everyone(self, roster: dict) -> bool:
        """Every publisher (by the roster: name -> keys) of every subscribed key was heard."""
        with self._cv:
            for sub in self._subs:
                want = {p for p, keys in roster.items() if any(sub.matching(k) for k in keys)}
                if not want <= sub.probes:
                    return False
        return True

    def wait_due(self, step: int, cum: dict, timeout_s: float, check: Callable[[], None],
                 gone: dict | None = None) -> list:
        """(subscription, sample) due at the start of window ``step``, in delivery order, once all
        have arrived; ``check()`` raises to give up (a halted run); ClockError after ``timeout_s``.
        ``gone``: dropped senders and their last acknowledged step (later messages are discarded:
        no ack counted them)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            if gone:
                self._forget(gone)
            while (short := self._shortfall(step, cum)) is not None:
                check()
                if time.monotonic() > deadline:
                    key, want, got = short
                    raise ClockError(f"participant '{self.name}' at step {step}: expected {want} message(s) on "
                                     f"'{key}' stamped before this step, got {got} within {timeout_s:.0f} s")
                self._cv.wait(0.5)
            due, ext = [], []
            for sub in self._subs:
                keep = []
                for st, sample in sub.held:
                    (due if st.step < step else keep).append((st, sub, sample))
                sub.held = [(st, s) for st, _, s in keep]
                ext += [(sub, s) for s in sub.external]
                sub.external = []
        due.sort(key=lambda x: x[0].order())
        return [(sub, s) for _, sub, s in due] + ext

    def _forget(self, gone: dict) -> None:
        self._gone.update(gone)
        for sub in self._subs:
            sub.held = [(st, x) for st, x in sub.held if st.step <= self._gone.get(st.sender, st.step)]

    def _shortfall(self, step: int, cum: dict):
        """(key, expected, got) of the first subscription still waiting, else None (under _cv)."""
        for sub in self._subs:
            total = sum(n for k, n in cum.items() if sub.matching(k))
            if sub.baseline is None:
                sub.baseline = total  # declared during step s0; this tick counts up to s0
            want = total - sub.baseline
            got = sub.delivered + sum(1 for st, _ in sub.held if st.step < step)
            if got > want:
                raise ClockError(f"participant '{self.name}' at step {step}: {got} message(s) on "
                                 f"'{sub.key}' but the senders reported {want}")
            if got < want:
                return sub.key, want, got
        return None

    @staticmethod
    def deliver(items: list) -> None:
        """Run the callbacks (on the stepping thread), counting the stamped samples."""
        for sub, sample in items:
            if sample.attachment is not None:
                sub.delivered += 1
            sub.callback(sample)
