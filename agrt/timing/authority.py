"""The clock authority of simulated time (part of the simulator: ``python -m drivers.sim_clock``).

It waits until every expected participant has registered and confirmed (by probes) that it
hears every publisher of the keys it subscribes, then advances simulated time in fixed steps:
tick ``s`` opens the window ``[t0 + s*step, t0 + (s+1)*step)`` and carries the cumulative count
of data messages per key stamped before ``s``; the next tick goes out only when every registered
participant has acknowledged ``s``. A participant that dies (liveliness lost without a leave for
``LEAVE_GRACE_S``) is dropped, as a crashed process on a real rig is: the others go on and react
as they would on hardware (the streamer stops the arms, the runtime ends the episode naming it);
ticks then name it in ``gone`` with its last acknowledged step, and subscribers discard what it
sent after that. A participant that is alive but does not acknowledge within ``ack_timeout_s``
of wall time (a hung process) halts the run with a message naming it. When every participant
named in ``end_when_left`` has left (or was dropped), the authority ends the run.
"""

from __future__ import annotations

import collections
import logging
import threading
import time

import zenoh

from agrt.errors import ClockError, DecodeError
from agrt.timing import protocol as P

log = logging.getLogger("agrt.timing.authority")
REPEAT_S = 0.2  # roster re-sent this often until everyone is ready (a late subscriber misses it)
# A leave and the liveliness token's end travel separately: a token gone this long without a
# leave is a dead participant.
LEAVE_GRACE_S = 1.0


class Authority:
    def __init__(self, session: zenoh.Session, rig_id: str, participants: list[str], step_ns: int, *,
                 end_when_left: list[str] | None = None, ack_timeout_s: float = 60.0,
                 start_timeout_s: float = 120.0):
        if step_ns <= 0:
            raise ClockError(f"clock step must be > 0 ns, got {step_ns}")
        self.expected = list(participants)
        self.end_when_left = set(end_when_left or [])
        self.step_ns, self.ack_timeout_s, self.start_timeout_s = step_ns, ack_timeout_s, start_timeout_s
        self._cv = threading.Condition()
        self._pubs: dict[str, list[str]] = {}  # registered participant -> keys it publishes
        self._ready: set[str] = set()
        self._members: set[str] = set()  # registered and not left
        self._left: set[str] = set()
        self._acks: dict[str, int] = {}  # participant -> last step acknowledged
        self._pending: dict[int, collections.Counter] = collections.defaultdict(collections.Counter)
        self._dead: dict[str, float] = {}  # participant -> wall time its token went
        self.dropped: dict[str, dict] = {}  # participant -> {step, t_ns, last_ack} when it was dropped
        self.cum: collections.Counter = collections.Counter()  # key -> data messages stamped < step
        self.step = -1
        self.wait_wall_s: collections.Counter = collections.Counter()  # participant -> time it held the run
        self._ack_wall_s: dict[str, float] = {}
        self._down = session.declare_publisher(P.clock_key(rig_id, P.DOWN),
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        self._subs = [
            session.declare_subscriber(P.clock_key(rig_id, P.UP), zenoh.handlers.Callback(self._on_up, indirect=False)),
            session.liveliness().declare_subscriber(P.clock_key(rig_id, P.ALIVE) + "/*",
                                                    zenoh.handlers.Callback(self._on_alive, indirect=False)),
            session.liveliness().declare_token(f"{P.clock_key(rig_id, P.ALIVE)}/{P.AUTHORITY}"),
        ]

    # -- participant messages (zenoh threads) ----------------------------------------------
    def _on_up(self, sample) -> None:
        try:
            m = P.decode(sample.payload.to_bytes(), P.UP_TYPES)
        except DecodeError as e:
            log.warning("ignored: %s", e)
            return
        name = str(m.get("name"))
        with self._cv:
            if m["type"] == "register" and self.step < 0 and name in self.expected:
                self._pubs[name] = list(m.get("pubs", []))
                self._members.add(name)
            elif m["type"] == "ready" and name in self._members:
                self._ready.add(name)
            elif m["type"] in ("ack", "leave") and name in self._members:
                self._pending[int(m["step"])].update(m.get("sent", {}))
                if m["type"] == "ack":
                    self._acks[name] = int(m["step"])
                    self._ack_wall_s[name] = time.monotonic()
                else:
                    self._members.discard(name)
                    self._left.add(name)
            self._cv.notify_all()

    def _on_alive(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._cv:
                if name in self._members:
                    self._dead[name] = time.monotonic()
                    self._cv.notify_all()

    def _drop_dead(self, s: int) -> None:
        """Drop the members whose token has been gone for LEAVE_GRACE_S without a leave (under _cv)."""
        for name, t_lost in self._dead.items():
            if name in self._members and time.monotonic() - t_lost > LEAVE_GRACE_S:
                self._members.discard(name)
                self._left.add(name)
                self.dropped[name] = {"step": s, "t_ns": P.SIM_EPOCH_NS + s * self.step_ns,
                                      "last_ack": self._acks.get(name, -1)}
                log.warning("participant '%s' died at step %d (t = %.3f s): dropped, the others go on",
                            name, s, s * self.step_ns / 1e9)

    def _put(self, kind: str, **fields) -> None:
        self._down.put(P.encode(kind, **fields))

    def halt(self, reason: str) -> None:
        """Tell every participant the run is over with ``reason`` (e.g. a signal)."""
        self._put("halt", reason=reason)

    # -- the run --------------------------------------------------------------------------
    def run(self) -> dict:
        """Start, step until the end (or a halt: ClockError after telling every participant)."""
        t0 = time.monotonic()
        try:
            self._start()
            t_start = time.monotonic()
            while not self._tick():
                pass
        except ClockError as e:
            self._put("halt", reason=str(e))
            raise
        wall_s = time.monotonic() - t_start
        sim_s = (self.step + 1) * self.step_ns / 1e9
        return {"steps": self.step + 1, "step_ms": self.step_ns / 1e6, "sim_s": sim_s, "wall_s": wall_s,
                "startup_s": t_start - t0, "sim_per_wall": sim_s / wall_s if wall_s > 0 else float("inf"),
                "held_wall_s": {k: round(v, 3) for k, v in self.wait_wall_s.most_common()},
                "dropped": self.dropped}

    def _start(self) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        with self._cv:
            while len(self._ready) < len(self.expected):
                if len(self._pubs) == len(self.expected):
                    self._put("roster", pubs=self._pubs)
                self._cv.wait(REPEAT_S)
                if time.monotonic() > deadline:
                    missing = sorted(set(self.expected) - set(self._pubs))
                    unready = sorted(set(self._pubs) - self._ready)
                    raise ClockError(f"clock: not started within {self.start_timeout_s:.0f} s: not registered "
                                     f"{missing}, registered but not hearing every publisher {unready}")
            self.step = 0
        log.info("clock started: %s, step %.1f ms", sorted(self.expected), self.step_ns / 1e6)
        self._put("tick", step=0, t_ns=P.SIM_EPOCH_NS, t_end_ns=P.SIM_EPOCH_NS + self.step_ns, cum={})

    def _tick(self) -> bool:
        """Wait for every member's ack of the current step, then open the next; True at the end."""
        s, t_sent = self.step, time.monotonic()
        with self._cv:
            while True:
                self._drop_dead(s)
                late = [n for n in self._members if self._acks.get(n, -1) < s]
                if not late:
                    break
                if time.monotonic() - t_sent > self.ack_timeout_s:
                    raise ClockError(f"clock halted at step {s} (t = {s * self.step_ns / 1e9:.3f} s): participant(s) "
                                     f"{sorted(late)} did not acknowledge within {self.ack_timeout_s:.0f} s")
                self._cv.wait(0.25 if self._dead else 1.0)
            self.cum.update(self._pending.pop(s, {}))
            if self._members:  # the last to acknowledge held the run this step
                last = max(self._members, key=lambda n: self._ack_wall_s.get(n, 0.0))
                self.wait_wall_s[last] += max(0.0, self._ack_wall_s.get(last, t_sent) - t_sent)
            if self.end_when_left and self.end_when_left <= self._left or not self._members:
                self._put("end", step=s, t_ns=P.SIM_EPOCH_NS + s * self.step_ns, reason="participants left")
                return True
            self.step = s + 1
        t_ns = P.SIM_EPOCH_NS + (s + 1) * self.step_ns
        gone = {n: d["last_ack"] for n, d in self.dropped.items()}
        self._put("tick", step=s + 1, t_ns=t_ns, t_end_ns=t_ns + self.step_ns, cum=dict(self.cum), gone=gone)
        return False

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may be closing
                pass
        try:
            self._down.undeclare()
        except Exception:
            pass
