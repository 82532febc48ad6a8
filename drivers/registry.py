"""Driver kind -> driver class: one table, filled by ``@register("<kind>")`` (no if/elif).

A robot config names its driver with ``driver.kind``; ``get_driver_class(kind)`` returns the
class. Driver modules register on import; ``KNOWN_MODULES`` lists where to find each kind so
a lookup imports only the module it needs (hardware SDKs stay unimported otherwise).
"""

from __future__ import annotations

import importlib
from typing import Callable

from agrt.errors import DriverError

_REGISTRY: dict[str, type] = {}

# kind -> module that registers it (imported on first lookup).
KNOWN_MODULES: dict[str, str] = {
    "sim": "drivers.sim_arm",
    "ur_rtde": "drivers.ur_rtde_arm",
    "flexiv": "drivers.flexiv_arm",
    "yam_can": "drivers.yam_arm",
}


def register(kind: str) -> Callable[[type], type]:
    """Class decorator: make ``cls`` the driver for ``kind``; a second class for it is an error."""

    def deco(cls: type) -> type:
        other = _REGISTRY.get(kind)
        same = other is not None and other.__qualname__ == cls.__qualname__ and "__main__" in (
            other.__module__, cls.__module__)  # `python -m drivers.x` plus `import drivers.x`
        if other is not None and other is not cls and not same:
            raise DriverError(
                f"driver kind '{kind}' is already registered to {other.__module__}.{other.__name__}; "
                f"cannot register {cls.__module__}.{cls.__name__}"
            )
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls

    return deco


def known_kinds() -> list[str]:
    return sorted(set(_REGISTRY) | set(KNOWN_MODULES))


def get_driver_class(kind: str) -> type:
    """The class registered for ``kind``; DriverError listing the known kinds otherwise."""
    if kind not in _REGISTRY and kind in KNOWN_MODULES:
        try:
            importlib.import_module(KNOWN_MODULES[kind])
        except ImportError as e:
            raise DriverError(f"driver kind '{kind}': cannot import {KNOWN_MODULES[kind]}: {e}") from None
    cls = _REGISTRY.get(kind)
    if cls is None:
        raise DriverError(f"unknown driver kind '{kind}'; known kinds: {known_kinds()}")
    return cls
