"""Simulated time for one participant process (DESIGN §8, docs/runtime.md "Simulated time").

The authority (:mod:`agrt.timing.authority`) opens windows ``[t_s, t_s+1)`` of simulated time.
In each window the participant's one stepping thread does the work due in it (its local time
moves to each deadline it sleeps to), then acknowledges; time goes on only when every
participant has. Data messages are stamped with the step that reports them and delivered to
the subscribers at the start of the next window, all at once, in a fixed order (step, sender,
sequence): what a process sees never depends on how fast the others ran. Every ack carries
the count of messages per key, every tick the cumulative counts, so a subscriber waits at the
window's start until it holds exactly the messages due (the barrier).

Registration is lazy: the first time the stepping thread sleeps, after the process declared
its publishers and subscribers. Before the first tick every participant probes each key it
publishes until every subscriber heard every publisher (zenoh propagates declarations
asynchronously; a message sent before that would be lost and the barrier would wait forever).

Work that must not overlap a step (a driver's control request, a query handler) runs under
:meth:`SimClock.exclusive`, between the ack of one window and the start of the next. A query
is made from a worker thread of the asyncio participant, which counts as busy until it returns,
so the window stays open while another process answers it.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from typing import Any, Callable

import zenoh

from agrt.errors import ClockEnded, ClockError, DecodeError
from agrt.timing import protocol as P
from agrt.timing.clock import NS_PER_S, Clock
from agrt.timing.inbox import Inbox
from agrt.timing.workers import Workers

REPEAT_S = 0.2  # register / ready re-sent this often (wall) until the authority answers
PROBE_S = 0.02


class SimPublisher:
    """A zenoh publisher whose puts are stamped and counted (same ``put`` as zenoh's)."""

    def __init__(self, clock: "SimClock", pub, key: str):
        self._clock, self._pub, self.key = clock, pub, key

    def put(self, payload: bytes) -> None:
        self._clock._put(self, payload)

    def undeclare(self) -> None:
        self._pub.undeclare()


class SimClock(Clock):
    simulated = True

    def __init__(self, name: str, *, barrier_timeout_s: float = 60.0, start_timeout_s: float = 180.0):
        self.name = name
        self.barrier_timeout_s, self.start_timeout_s = barrier_timeout_s, start_timeout_s
        self._now_ns = P.SIM_EPOCH_NS
        self._window_end_ns = P.SIM_EPOCH_NS  # no window open before the first tick
        self._step = -1
        self._open = 0  # stamp of what is published now: the step whose ack reports it
        self._seq = 0
        self._sent: collections.Counter = collections.Counter()
        self._cv = threading.Condition()
        self._step_lock = threading.Lock()
        self._step_owner: int | None = None
        self._stepper: int | None = None  # ident of the stepping thread, once known
        self._inbox = Inbox(name)
        self._pub_keys: set[str] = set()
        self._outbox: list[tuple[SimPublisher, bytes, P.Stamp]] = []  # published, not yet sent
        self._down: dict[int, dict] = {}
        self._roster: dict | None = None
        self._halt: str | None = None
        self._end: dict | None = None
        self._left = False
        self.workers = Workers()
        self._wake: Callable[[], None] | None = None  # wakes the asyncio loop's selector
        self._session = None
        self._entities: list = []
        self.start_guard: Callable[[], str | None] | None = None  # why waiting for the clock is futile

    # -- wiring -----------------------------------------------------------------------------
    def attach(self, session: zenoh.Session, rig_id: str) -> None:
        """Use ``session`` (the process's bus) for the clock channel; once per process."""
        if self._session is not None:
            if self._session is not session:
                raise ClockError(f"participant '{self.name}': one bus session per simulated process")
            return
        self._session, self._rig_id = session, rig_id
        self._up = session.declare_publisher(P.clock_key(rig_id, P.UP), congestion_control=zenoh.CongestionControl.BLOCK)
        self._entities += [
            self._up,
            session.declare_subscriber(P.clock_key(rig_id, P.DOWN), zenoh.handlers.Callback(self._on_down, indirect=False)),
            session.liveliness().declare_token(f"{P.clock_key(rig_id, P.ALIVE)}/{self.name}"),
            session.liveliness().declare_subscriber(f"{P.clock_key(rig_id, P.ALIVE)}/{P.AUTHORITY}",
                                                    zenoh.handlers.Callback(self._on_authority, indirect=False)),
        ]

    def publisher(self, session: zenoh.Session, key: str, **kw) -> SimPublisher:
        kw["congestion_control"] = zenoh.CongestionControl.BLOCK  # nothing may be dropped in lockstep
        # Express (no batching) costs ~50 us a put here against ~4 us: no latency to win in lockstep.
        kw["express"], kw["priority"] = False, zenoh.Priority.DATA
        with self._cv:
            self._pub_keys.add(key)
        return SimPublisher(self, session.declare_publisher(key, **kw), key)

    def subscribe(self, session: zenoh.Session, key: str, callback: Callable[[Any], None]):
        sub = self._inbox.add(key, callback, self._step)
        on_data = self._inbox.on_data
        return session.declare_subscriber(key, zenoh.handlers.Callback(lambda s: on_data(sub, s), indirect=False))

    def _on_down(self, sample) -> None:
        try:
            m = P.decode(sample.payload.to_bytes(), P.DOWN_TYPES)
        except DecodeError:
            return
        with self._cv:
            kind = m["type"]
            if kind == "tick":
                self._down[int(m["step"])] = m
            elif kind == "roster":
                self._roster = m["pubs"]
            elif kind == "halt":
                self._halt = str(m.get("reason", "halted"))
            elif kind == "end":
                self._end = m
            self._cv.notify_all()
        if self._wake is not None and kind in ("halt", "end"):
            self._wake()

    def _on_authority(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._cv:
                self._halt = self._halt or "the clock authority (drivers.sim_clock) disappeared"
                self._cv.notify_all()
            if self._wake is not None:
                self._wake()

    def _put(self, pub: SimPublisher, payload: bytes) -> None:
        with self._cv:
            if self._left:  # no ack will report it: it cannot belong to the simulation
                return
            self._seq += 1
            self._sent[pub.key] += 1
            # Sent together just before the ack: one wake-up of zenoh's sender per window instead of
            # one per message (~100 us each on a loaded 2-core machine); nobody reads them sooner.
            self._outbox.append((pub, payload, P.Stamp(self._open, self._seq, self.name)))

    # -- time -------------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self._now_ns

    def monotonic_ns(self) -> int:
        return self._now_ns

    def sleep_until_monotonic_ns(self, t_ns: int, spin_ns: int = 0) -> None:
        self._stepper = threading.get_ident()
        while t_ns >= self._window_end_ns:
            self._advance()
        self._now_ns = max(self._now_ns, t_ns)

    def describe(self) -> str:
        return f"simulated clock (participant '{self.name}')"

    def new_event_loop(self):
        from agrt.timing.aio import SimEventLoop

        return SimEventLoop(self)

    def exclusive(self):
        if self._step_owner == threading.get_ident() or self._left:
            return contextlib.nullcontext()
        return self._step_lock

    def _raise_if_over(self) -> None:
        if self._step < 0 and self.start_guard is not None:
            why = self.start_guard()
            if why:
                raise ClockError(f"participant '{self.name}': simulated clock not started: {why}")
        if self._halt is not None:
            raise ClockError(f"participant '{self.name}': {self._halt}")
        if self._end is not None:
            raise ClockEnded(f"participant '{self.name}': the simulation ended at step {self._end['step']}")

    # -- one window -------------------------------------------------------------------------
    def _advance(self) -> None:
        """Acknowledge the current window, wait for the next, deliver what is due in it."""
        if self._step < 0:
            self._register()
            tick = self._wait_tick(0, self.start_timeout_s)
        else:
            with self._cv:
                sent, step = dict(self._sent), self._step
                self._sent.clear()
                self._open = step + 1
                outbox, self._outbox = self._outbox, []
            self._send(outbox)
            self._up.put(P.encode("ack", name=self.name, step=step, sent=sent))
            self._release_step()
            tick = self._wait_tick(step + 1, None)
        self._step_lock.acquire()
        self._step_owner = threading.get_ident()
        with self._cv:
            self._step = int(tick["step"])
            self._down.pop(self._step, None)
            self._window_end_ns = int(tick["t_end_ns"])
        self._now_ns = max(self._now_ns, int(tick["t_ns"]))
        self._inbox.deliver(self._inbox.wait_due(self._step, tick["cum"], self.barrier_timeout_s,
                                                 self._raise_if_over, tick.get("gone")))
        self._release_waiters()

    @staticmethod
    def _send(outbox: list) -> None:
        for pub, payload, stamp in outbox:
            pub._pub.put(payload, attachment=stamp.pack())

    def _release_step(self) -> None:
        if self._step_owner is not None:
            self._step_owner = None
            self._step_lock.release()

    def _wait_tick(self, step: int, timeout_s: float | None) -> dict:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cv:
            while step not in self._down:
                self._raise_if_over()
                if deadline is not None and time.monotonic() > deadline:
                    raise ClockError(f"participant '{self.name}': no tick {step} from the clock authority within "
                                     f"{timeout_s:.0f} s (is drivers.sim_clock running for every participant?)")
                self._cv.wait(1.0)
            return self._down[step]

    def _register(self) -> None:
        """Register, probe every published key until every subscriber heard every publisher."""
        deadline, t_sent = time.monotonic() + self.start_timeout_s, 0.0
        ready = False
        while True:
            with self._cv:
                if 0 in self._down:
                    return
                self._raise_if_over()
                roster, keys = self._roster, sorted(self._pub_keys)
            now = time.monotonic()
            if now > deadline:
                raise ClockError(f"participant '{self.name}': the simulated clock did not start within "
                                 f"{self.start_timeout_s:.0f} s (roster {'received' if roster else 'never received'})")
            if roster is None:
                if now - t_sent > REPEAT_S:
                    self._up.put(P.encode("register", name=self.name, pubs=keys))
                    t_sent = now
            else:
                for k in keys:
                    self._session.put(k, b"", attachment=P.Stamp(-1, 0, self.name, probe=True).pack())
                if not ready or now - t_sent > REPEAT_S:
                    ready = self._inbox.heard_everyone(roster)
                    if ready:
                        self._up.put(P.encode("ready", name=self.name))
                        t_sent = now
            with self._cv:
                self._cv.wait(PROBE_S)

    # -- waiting threads and jobs (the asyncio participant) ---------------------------------
    def wait_for(self, cond: threading.Condition, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline_ns = self._now_ns + max(0, int(timeout_s * NS_PER_S))
        if threading.get_ident() == self._stepper and self._wake is None:
            while not predicate():  # the stepping thread itself: step windows until it holds
                if self._now_ns >= deadline_ns:
                    return False
                cond.release()
                try:
                    self.sleep_until_monotonic_ns(min(deadline_ns, self._window_end_ns))
                finally:
                    cond.acquire()
            return True
        if predicate():
            return True
        w = self.workers.add_waiter(cond, predicate, deadline_ns)
        if self._wake is not None:
            self._wake()
        while not w.released:
            cond.wait(1.0)
            if self._halt is not None or self._end is not None:
                self._raise_if_over()
        return predicate()

    def _release_waiters(self) -> bool:
        return self.workers.release(self._now_ns)

    def select(self, selector, timeout_s: float | None):
        """The asyncio participant's selector call: poll while anything is ready or busy; when
        idle, move local time to the next timer inside the window or acknowledge the window."""
        self._stepper = threading.get_ident()
        if timeout_s == 0:
            return selector.select(0)
        self._release_waiters()
        if self.workers.busy():
            return selector.select(1.0)  # a job's end or a new waiter writes the self-pipe
        events = selector.select(0)
        if events:
            return events
        wakes = [w for w in (self.workers.next_deadline_ns(),
                             None if timeout_s is None else self._now_ns + int(timeout_s * NS_PER_S + 0.999))
                 if w is not None]
        t_wake = min(wakes, default=None)
        if t_wake is not None and t_wake < self._window_end_ns:
            self._now_ns = max(self._now_ns, t_wake)
            self._release_waiters()
            return []
        self._advance()
        return selector.select(0)

    # -- leaving ----------------------------------------------------------------------------
    def leave(self) -> None:
        """Tell the authority this participant is gone (with what it sent since its last ack)."""
        with self._cv:
            if self._left or self._session is None:
                return
            self._left = True
            sent, step = dict(self._sent), self._open
            self._sent.clear()
            outbox, self._outbox = self._outbox, []
        self._release_step()
        self._send(outbox)
        if self._step >= 0 and self._end is None and self._halt is None:
            try:
                self._up.put(P.encode("leave", name=self.name, step=step, sent=sent))
            except Exception:  # a closing session
                pass
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                pass
        self._entities = []
