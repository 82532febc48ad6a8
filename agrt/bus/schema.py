"""Field specs used to validate decoded messages: type, range, dtype, shape, finiteness."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agrt.bus.codec import decode_array
from agrt.errors import DecodeError


@dataclass(frozen=True)
class Int:
    lo: int | None = None
    hi: int | None = None

    def check(self, v: Any, name: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise DecodeError(f"field '{name}': expected int, got {type(v).__name__}")
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise DecodeError(f"field '{name}': {v} outside [{self.lo}, {self.hi}]")
        return v


@dataclass(frozen=True)
class Float:
    lo: float | None = None
    hi: float | None = None
    optional: bool = False  # None allowed (e.g. no gripper command)

    def check(self, v: Any, name: str) -> float | None:
        if v is None and self.optional:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise DecodeError(f"field '{name}': expected float, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise DecodeError(f"field '{name}': non-finite value {v}")
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise DecodeError(f"field '{name}': {v} outside [{self.lo}, {self.hi}]")
        return v


@dataclass(frozen=True)
class Str:
    choices: tuple[str, ...] | None = None
    max_len: int = 4096

    def check(self, v: Any, name: str) -> str:
        if not isinstance(v, str) or len(v) > self.max_len:
            raise DecodeError(f"field '{name}': expected a string of at most {self.max_len} chars")
        if self.choices is not None and v not in self.choices:
            raise DecodeError(f"field '{name}': {v!r} not one of {list(self.choices)}")
        return v


@dataclass(frozen=True)
class Bool:
    def check(self, v: Any, name: str) -> bool:
        if not isinstance(v, bool):
            raise DecodeError(f"field '{name}': expected bool, got {type(v).__name__}")
        return v


@dataclass(frozen=True)
class StrList:
    max_items: int = 256

    def check(self, v: Any, name: str) -> list[str]:
        if not isinstance(v, list) or len(v) > self.max_items or not all(isinstance(x, str) for x in v):
            raise DecodeError(f"field '{name}': expected a list of at most {self.max_items} strings")
        return list(v)


@dataclass(frozen=True)
class FloatMap:
    """str -> finite float (e.g. latencies in ms)."""

    def check(self, v: Any, name: str) -> dict[str, float]:
        if not isinstance(v, dict):
            raise DecodeError(f"field '{name}': expected a map")
        out = {}
        for k, x in v.items():
            out[Str().check(k, f"{name}.key")] = Float().check(x, f"{name}.{k}")
        return out


@dataclass(frozen=True)
class Arr:
    """A numpy array. ``kind``: 'f' float, 'i' signed int, 'u' unsigned; ``shape`` entries are
    ints, None (any) or a name that must agree with other fields of the same name."""

    kind: str
    shape: tuple
    allow_nan: bool = False
    optional: bool = False  # None allowed

    def check(self, v: Any, name: str, dims: dict[str, int]) -> np.ndarray | None:
        if v is None and self.optional:
            return None
        a = decode_array(v, name)
        if a.dtype.kind != self.kind:
            raise DecodeError(f"field '{name}': dtype {a.dtype.str} is not of kind '{self.kind}'")
        if a.ndim != len(self.shape):
            raise DecodeError(f"field '{name}': expected {len(self.shape)} dims, got shape {a.shape}")
        for i, (want, got) in enumerate(zip(self.shape, a.shape)):
            if isinstance(want, int) and want != got:
                raise DecodeError(f"field '{name}': dim {i} must be {want}, got shape {a.shape}")
            if isinstance(want, str):
                if dims.setdefault(want, got) != got:
                    raise DecodeError(
                        f"field '{name}': dim {i} is {got} but '{want}' is {dims[want]} elsewhere"
                    )
        # A NaN or inf anywhere makes the sum non-finite; only then (or on overflow of a
        # finite sum) is the elementwise check run: a 500 Hz state is decoded by 3 processes.
        if self.kind == "f" and not (a.size and math.isfinite(a.sum()) and not self.allow_nan):
            bad = ~np.isfinite(a) if not self.allow_nan else np.isinf(a)
            if np.any(bad):
                idx = tuple(int(x) for x in np.argwhere(bad)[0])
                raise DecodeError(f"field '{name}': non-finite value at index {idx}")
        return a


def check_fields(body: dict[str, Any], spec: dict[str, Any], where: str) -> dict[str, Any]:
    """Validate ``body`` against ``spec``: every spec field present, no unknown fields."""
    extra = set(body) - set(spec) - {"v", "type"}
    if extra:
        raise DecodeError(f"{where}: unknown field(s) {sorted(extra)}")
    dims: dict[str, int] = {}
    out = {}
    for name, s in spec.items():
        if name not in body:
            raise DecodeError(f"{where}: missing field '{name}'")
        full = f"{where}.{name}"
        out[name] = s.check(body[name], full, dims) if isinstance(s, Arr) else s.check(body[name], full)
    return out
