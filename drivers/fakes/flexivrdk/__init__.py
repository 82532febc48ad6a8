"""FAKE ``flexivrdk`` (Flexiv RDK Python API) for tests and dry runs: no robot moves.

Importable as ``flexivrdk`` only when ``drivers/fakes`` is on ``sys.path``/``PYTHONPATH``.
``IS_FAKE = True`` marks it; drivers must say loudly when they run on it. The version is
chosen at import by ``AGRT_FAKE_FLEXIVRDK_VERSION`` = ``1.9`` | ``2.0`` (default) | ``2.1`` (or
the full ``1.9.4.1`` / ``2.0.0`` / ``2.1.0``); re-import to switch. ``fake`` is the simulated
world: ``fake.add_robot(serial, q0_rad)`` returns a :class:`SimRobot` (fault / e-stop
injection, the recorder ``sent``/``calls``); ``AGRT_FAKE_FLEXIVRDK_ROBOT`` (+ ``_Q0``,
``_RECORD``) adds one at import for driver processes.
"""

from __future__ import annotations

import importlib.machinery
import os
import sys
import warnings
from pathlib import Path

from ._sim import SimGripper, SimRobot, World  # noqa: F401
from ._api import build

IS_FAKE = True
VERSIONS = {"1.9": "1.9.4.1", "2.0": "2.0.0", "2.1": "2.1.0"}

_asked = os.environ.get("AGRT_FAKE_FLEXIVRDK_VERSION", "2.0")
__version__ = VERSIONS.get(_asked, _asked)
if __version__ not in VERSIONS.values():
    raise ImportError(f"fake flexivrdk: AGRT_FAKE_FLEXIVRDK_VERSION = {_asked!r}; allowed: "
                      f"{sorted(VERSIONS) + sorted(VERSIONS.values())}")

fake = World()
globals().update(build(__version__, fake))
fake.from_env()


def _shadowed_install() -> str | None:
    """Path of a real flexivrdk elsewhere on sys.path that this fake hides, if any."""
    here = str(Path(__file__).resolve().parents[1])
    others = [p for p in sys.path if p and Path(p).resolve().as_posix() != Path(here).as_posix()]
    spec = importlib.machinery.PathFinder.find_spec("flexivrdk", others)
    return spec.origin if spec is not None else None


_real = _shadowed_install()
if _real:
    warnings.warn(f"the FAKE flexivrdk ({__file__}) shadows a real install at {_real}", RuntimeWarning,
                  stacklevel=2)
