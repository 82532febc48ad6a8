"""Shared fixtures: unique bus ports per test so parallel zenoh sessions never cross."""

from __future__ import annotations

import itertools
import os
import socket

import pytest

from agrt.config.rig import BusConfig

_counter = itertools.count()


def _ports_free(base: int, n: int = 8) -> bool:
    for p in range(base, base + n):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                return False
    return True


def free_base_port() -> int:
    """A block of 8 free loopback ports, distinct per call within this test process."""
    start = 20000 + (os.getpid() % 200) * 100
    for _ in range(400):
        base = start + (next(_counter) * 10) % 20000
        if _ports_free(base):
            return base
    raise RuntimeError("no free port block found")


@pytest.fixture
def bus_cfg() -> BusConfig:
    n = next(_counter)
    return BusConfig(rig_id=f"t{os.getpid()}_{n}", base_port=free_base_port())
