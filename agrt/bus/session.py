"""zenoh sessions with the secure loopback defaults of DESIGN §4, and a small wrapper that
declares entities, decodes typed messages and always closes.

Topology: peer mode, multicast and gossip scouting off. Each process role listens on its own
port (``base_port + ROLE_PORTS[role]``) on ``bus.host`` and connects to every other role's
port, an explicit full mesh (peers retry connecting to endpoints that are not up yet).
Other roles (tests, tools, HIL) listen on an ephemeral port and connect to all role ports.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
from typing import Any, Callable

import zenoh

from agrt import timing
from agrt.bus.keys import Keys
from agrt.config.rig import BusConfig
from agrt.errors import BusError, DecodeError

log = logging.getLogger(__name__)

ROLE_PORTS = {"runtime": 0, "streamer": 1, "manip": 2, "neck": 3, "camera": 4, "clock": 5}
# On simulated time a query waits for the other process's step to end, not for hardware: the
# timeout only detects a dead peer and must outlast a loaded machine's slowest step.
SIM_QUERY_TIMEOUT_S = 30.0


def session_config(bus: BusConfig, role: str) -> zenoh.Config:
    own = ROLE_PORTS.get(role)
    listen_port = bus.base_port + own if own is not None else 0
    if bus.host not in ("127.0.0.1", "localhost", "::1") and not bus.host.startswith("127."):
        # Multi-host needs TLS + access control; refuse to open a plain listener elsewhere.
        raise BusError(
            f"bus.host {bus.host!r}: only loopback is allowed without a TLS/ACL config; "
            "multi-host deployments must provide one (docs/protocol.md)"
        )
    connect = [
        f"tcp/{bus.host}:{bus.base_port + off}" for r, off in ROLE_PORTS.items() if r != role
    ]
    d = {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/{bus.host}:{listen_port}"]},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "timestamping": {"enabled": {"router": True, "peer": True, "client": True}},
        # 1 s lease: a frozen peer is dropped in ~0.75 s instead of ~9.5 s (facts/apis.md §4).
        "transport": {"link": {"tx": {"lease": 1000, "keep_alive": 4}}},
    }
    return zenoh.Config.from_json5(json.dumps(d))


class Bus:
    """One zenoh session plus everything declared on it; ``close()`` is idempotent.

    Callbacks run on zenoh's network threads (``indirect=False``): keep them short and
    never block; hand work to a queue or event loop (see :mod:`agrt.bus.aio`).

    On a simulated clock (:mod:`agrt.timing.sim`) publishers stamp and count every message and
    subscribers receive them at the start of the next window, in a fixed order, on the
    stepping thread; queryable handlers run between windows.
    """

    def __init__(self, bus: BusConfig, role: str):
        self.cfg = bus
        self.role = role
        self.keys = Keys(bus.rig_id)
        try:
            self.session = zenoh.open(session_config(bus, role))
        except zenoh.ZError as e:
            raise BusError(f"cannot open zenoh session for role '{role}' on port "
                           f"{bus.base_port + ROLE_PORTS.get(role, 0)}: {e}") from None
        self._entities: list[Any] = []
        self._lock = threading.Lock()
        self._closed = False
        self.decode_errors = 0
        self.last_decode_error = ""
        self.clock = timing.current()
        if self.clock.simulated:
            self.clock.attach(self.session, bus.rig_id)

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _keep(self, ent):
        with self._lock:
            self._entities.append(ent)
        return ent

    def publisher(self, key: str, *, realtime: bool = False, block: bool = False):
        kw = {"priority": zenoh.Priority.REAL_TIME if realtime else zenoh.Priority.DATA, "express": realtime,
              "congestion_control": zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP}
        if self.clock.simulated:
            return self._keep(self.clock.publisher(self.session, key, **kw))
        return self._keep(self.session.declare_publisher(key, **kw))

    def subscribe_raw(self, key: str, on_sample: Callable[[Any], None]):
        if self.clock.simulated:
            return self._keep(self.clock.subscribe(self.session, key, on_sample))
        return self._keep(
            self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
        )

    def subscribe(self, key: str, msg_cls, on_msg: Callable[[Any], None]):
        """Decode each sample as ``msg_cls``; bad messages are counted and skipped, never raised."""

        def cb(sample):
            msg = self._decode(key, msg_cls, sample)
            if msg is not None:
                on_msg(msg)

        return self.subscribe_raw(key, cb)

    def subscribe_polled(self, key: str, msg_cls, capacity: int = 64) -> Callable[[], list]:
        """Samples of ``key`` kept in zenoh's ring buffer (the oldest dropped beyond ``capacity``)
        until the returned ``poll()`` decodes and returns them, in order, on the caller's thread.
        For realtime loops: no Python callback thread, which the OS may deschedule while it holds
        the GIL, stands between the network and the loop. Bad messages are counted and skipped."""
        next_sample = self.poll_raw(key, capacity)

        def poll() -> list:
            out = []
            while (sample := next_sample()) is not None:
                msg = self._decode(key, msg_cls, sample)
                if msg is not None:
                    out.append(msg)
            return out

        return poll

    def poll_raw(self, key: str, capacity: int = 64) -> Callable[[], Any]:
        """``next_sample()`` -> the oldest sample of ``key`` not yet taken, or None; at most
        ``capacity`` kept (the oldest dropped). zenoh's ring buffer on a wall clock; on a
        simulated clock a ring filled at each window's delivery."""
        if not self.clock.simulated:
            sub = self._keep(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity)))
            return sub.try_recv
        ring: collections.deque = collections.deque(maxlen=capacity)
        self.subscribe_raw(key, ring.append)

        def next_sample():
            return ring.popleft() if ring else None

        return next_sample

    def _decode(self, key: str, msg_cls, sample):
        """``sample`` decoded as ``msg_cls``, or None (counted and logged) if it is malformed."""
        try:
            return msg_cls.decode(sample.payload.to_bytes())
        except DecodeError as e:
            self._count_decode_error(f"{key}: {e}")
            return None

    def _count_decode_error(self, text: str) -> None:
        self.decode_errors += 1
        self.last_decode_error = text
        if self.decode_errors <= 10 or self.decode_errors % 1000 == 0:
            log.warning("rejected message (%d so far): %s", self.decode_errors, text)

    def queryable(self, key: str, handler: Callable[[bytes], bytes]):
        """Serve ``key``: ``handler(request_payload) -> reply_payload`` (runs on a zenoh thread,
        between simulation steps on a simulated clock)."""

        def cb(query):
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                with self.clock.exclusive():
                    reply = handler(payload)
            except Exception as e:  # a handler bug must not kill the driver's queryable
                log.exception("queryable %s failed", key)
                query.reply_err(f"{type(e).__name__}: {e}".encode())
                return
            query.reply(query.key_expr, reply)

        return self._keep(self.session.declare_queryable(key, zenoh.handlers.Callback(cb, indirect=False)))

    def query(self, key: str, payload: bytes = b"", timeout_s: float = 2.0) -> bytes:
        """One request/reply; BusError if nobody answers in time or the reply is an error."""
        if self.clock.simulated:
            timeout_s = max(timeout_s, SIM_QUERY_TIMEOUT_S)
        for reply in self.session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise BusError(f"query {key}: error reply: {reply.err.payload.to_bytes().decode(errors='replace')}")
        raise BusError(f"query {key}: no reply within {timeout_s} s (is the process running?)")

    def alive_token(self, key: str):
        return self._keep(self.session.liveliness().declare_token(key))

    def watch_alive(self, key: str, on_change: Callable[[str, bool], None]):
        """``on_change(key, alive)`` on every liveliness change; history=True reports current tokens."""

        def cb(sample):
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._keep(
            self.session.liveliness().declare_subscriber(
                key, zenoh.handlers.Callback(cb, indirect=False), history=True
            )
        )

    def is_alive(self, key: str, timeout_s: float = 0.5) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(key, timeout=timeout_s))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            ents, self._entities = self._entities, []
        if self.clock.simulated:
            self.clock.leave()
        for e in reversed(ents):
            try:
                e.undeclare()
            except Exception:  # already gone with a closing session
                pass
        try:
            self.session.close()
        except Exception:
            pass
