"""Wire format of the lockstep clock (docs/protocol.md, "Simulated time").

Two keys per rig: participants put on ``agrt/<rig>/clock/up`` (register, ready, ack, leave),
the authority puts on ``agrt/<rig>/clock/down`` (roster, tick, halt, end). Each message is a
msgpack map ``{"v": 1, "type": ..., ...}``. Every data message a participant publishes in
simulated time carries a 17+ byte attachment ``<qqB`` (stamp, sequence, probe flag) followed by
the participant's name: the stamp is the step whose ack reports it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import msgpack

from agrt.errors import DecodeError

CLOCK_PROTOCOL_VERSION = 1
UP, DOWN, ALIVE = "clock/up", "clock/down", "clock/alive"
AUTHORITY = "_authority"  # liveliness name of the authority under ALIVE (not a participant name)
SIM_EPOCH_NS = 1_800_000_000_000_000_000  # simulated time 0 (2027-01-15T08:00Z): fixed, positive
_ATT = struct.Struct("<qqB")
UP_TYPES = ("register", "ready", "ack", "leave")
DOWN_TYPES = ("roster", "tick", "halt", "end")


def clock_key(rig_id: str, which: str) -> str:
    return f"agrt/{rig_id}/{which}"


def encode(kind: str, **fields) -> bytes:
    return msgpack.packb({"v": CLOCK_PROTOCOL_VERSION, "type": kind, **fields}, use_bin_type=True)


def decode(payload: bytes, allowed: tuple[str, ...]) -> dict:
    """The message as a dict; DecodeError naming what was wrong."""
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:  # msgpack raises several types for garbage
        raise DecodeError(f"clock message: not msgpack ({type(e).__name__})") from None
    if not isinstance(m, dict) or m.get("v") != CLOCK_PROTOCOL_VERSION:
        raise DecodeError(f"clock message: version {m.get('v') if isinstance(m, dict) else None!r}, "
                          f"expected {CLOCK_PROTOCOL_VERSION}")
    if m.get("type") not in allowed:
        raise DecodeError(f"clock message: type {m.get('type')!r}, allowed {list(allowed)}")
    return m


@dataclass(frozen=True)
class Stamp:
    """Where a data message belongs in lockstep: the step that reports it, per-sender order."""

    step: int
    seq: int
    sender: str
    probe: bool = False

    def pack(self) -> bytes:
        return _ATT.pack(self.step, self.seq, int(self.probe)) + self.sender.encode()

    @classmethod
    def unpack(cls, data: bytes | None) -> "Stamp | None":
        """None for a message without a stamp (published outside simulated time)."""
        if data is None or len(data) < _ATT.size:
            return None
        step, seq, probe = _ATT.unpack_from(data)
        return cls(step, seq, data[_ATT.size:].decode(errors="replace"), bool(probe))

    def order(self) -> tuple[int, str, int]:
        return self.step, self.sender, self.seq
