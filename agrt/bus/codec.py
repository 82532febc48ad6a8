"""Wire encoding: msgpack maps with an explicit numpy codec. Never pickle.

Every message is a msgpack map ``{"v": PROTOCOL_VERSION, "type": <name>, ...fields}``.
An array field is a map ``{"dtype": "<f8", "shape": [d0, ...], "data": <bin, C order>}``;
only little-endian dtypes from ``ALLOWED_DTYPES`` are accepted. See docs/protocol.md.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from agrt.errors import DecodeError

PROTOCOL_VERSION = 3  # 2: arm_state.q_cmd_rad; 3: streamer_status.stop_reason
ALLOWED_DTYPES = {"<f4", "<f8", "<i4", "<i8", "|u1", "<u2"}
MAX_ARRAY_BYTES = 64 * 1024 * 1024


def encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
    a = a.astype(dt, copy=False)
    if dt.str not in ALLOWED_DTYPES:
        raise DecodeError(f"cannot encode dtype {dt.str}; allowed: {sorted(ALLOWED_DTYPES)}")
    return {"dtype": dt.str, "shape": list(a.shape), "data": a.tobytes()}


def decode_array(obj: Any, field: str) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"dtype", "shape", "data"}:
        raise DecodeError(f"field '{field}': expected an array map with dtype/shape/data")
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if dtype not in ALLOWED_DTYPES:
        raise DecodeError(f"field '{field}': dtype {dtype!r} not allowed; allowed: {sorted(ALLOWED_DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise DecodeError(f"field '{field}': shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(data, (bytes, bytearray)):
        raise DecodeError(f"field '{field}': data must be binary")
    dt = np.dtype(dtype)
    n = math.prod(shape)  # python ints: no overflow; np.prod costs ~20 us a call
    if n * dt.itemsize != len(data) or len(data) > MAX_ARRAY_BYTES:
        raise DecodeError(
            f"field '{field}': {len(data)} bytes do not match shape {shape} of {dtype} "
            f"({n * dt.itemsize} bytes expected, at most {MAX_ARRAY_BYTES})"
        )
    return np.frombuffer(data, dtype=dt).reshape(shape)


def pack(msg_type: str, fields: dict[str, Any]) -> bytes:
    """Encode a message; numpy arrays anywhere in ``fields`` use the array codec."""
    body = {"v": PROTOCOL_VERSION, "type": msg_type}
    body.update(fields)
    return msgpack.packb(body, default=_default, use_bin_type=True)


def _default(o):
    if isinstance(o, np.ndarray):
        return encode_array(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"cannot encode {type(o).__name__} on the bus")


def unpack(payload: bytes, expected_type: str | None = None) -> dict[str, Any]:
    """Decode the envelope and check version and type. Field validation is the caller's."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=MAX_ARRAY_BYTES)
    except Exception as e:  # msgpack raises several unrelated types
        raise DecodeError(f"payload is not valid msgpack ({type(e).__name__}: {e})") from None
    if not isinstance(body, dict):
        raise DecodeError(f"message must be a map, got {type(body).__name__}")
    v = body.get("v")
    if v != PROTOCOL_VERSION:
        raise DecodeError(f"protocol version {v!r} not supported; this build speaks {PROTOCOL_VERSION}")
    t = body.get("type")
    if expected_type is not None and t != expected_type:
        raise DecodeError(f"expected message type '{expected_type}', got {t!r}")
    return body
