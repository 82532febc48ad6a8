"""Version shim over the Flexiv RDK Python API (``flexivrdk`` 1.9 / 2.0 / 2.1; facts/drivers.md §1).

``load_rdk`` imports the SDK (lazily: only the Flexiv driver needs it) and tells which API
generation it speaks; ``RdkLink`` hides the differences a joint-position driver meets: the
serial-number constructor, ``Enable``/``ServoOn``, flat vs per-group ``SendJointPosition`` and
``states()``, flat vs per-group limits in ``info()``, and the gripper's optional group argument.
flexivrdk 2.1 refuses Rizon robots (its ProductModel lists only Enlight/MICO), so a Rizon
serial on 2.1 is refused here, before the SDK is asked.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
import sys
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from agrt.errors import DriverError

log = logging.getLogger("drivers.flexiv_arm")

INSTALL_HINT = ("flexivrdk wheels exist for CPython 3.10 and 3.12 only (none for 3.11); for a Rizon use "
                "flexivrdk 2.0.0 or 1.9.4.1 (2.1 does not support Rizon robots): on Python 3.10/3.12 run "
                "`pip install 'flexivrdk==2.0.0'` (or `pip install -e '.[flexiv]'`)")
SUPPORTED = ("1.9", "2.0", "2.1")


@dataclass(frozen=True)
class Rdk:
    """The imported SDK: module, version string, API generation ("1.9" | "2.0" | "2.1")."""

    mod: ModuleType
    version: str
    generation: str
    is_fake: bool


def load_rdk() -> Rdk:
    """Import ``flexivrdk`` and classify its API; DriverError when missing or unsupported."""
    try:
        mod = importlib.import_module("flexivrdk")
    except ImportError as e:
        py = f"{sys.version_info.major}.{sys.version_info.minor}"
        raise DriverError(f"flexiv driver: cannot import flexivrdk on Python {py} ({sys.executable}): {e}. "
                          f"{INSTALL_HINT}") from None
    version = getattr(mod, "__version__", None)
    if version is None:
        try:
            version = importlib.metadata.version("flexivrdk")
        except importlib.metadata.PackageNotFoundError:
            version = "unknown"
    # The API shape decides (facts §1.1): ServoOn only in 2.1, per-group commands from 2.0.
    if hasattr(mod.Robot, "ServoOn"):
        gen = "2.1"
    elif hasattr(mod, "NrtJointPositionCmd"):
        gen = "2.0"
    else:
        gen = "1.9"
    mm = _major_minor(version)
    if mm is not None and mm >= (2, 2):
        raise DriverError(f"flexiv driver: flexivrdk {version} is newer than this driver knows "
                          f"(supported: {', '.join(SUPPORTED)}; Rizon robots: 1.9 or 2.0)")
    if mm is not None and mm < (1, 9):
        raise DriverError(f"flexiv driver: flexivrdk {version} is older than 1.9 (supported: 1.9.x, 2.0.x). "
                          f"{INSTALL_HINT}")
    if mm is not None and ".".join(map(str, mm)) != gen:
        log.warning("flexivrdk %s has the API shape of %s; using the %s calls", version, gen, gen)
    return Rdk(mod, version, gen, bool(getattr(mod, "IS_FAKE", False)))


def _major_minor(version: str) -> tuple[int, int] | None:
    try:
        major, minor = version.split(".")[:2]
        return int(major), int(minor)
    except ValueError:
        return None


def check_supported(rdk: Rdk, serial: str) -> None:
    """Refuse the combinations that cannot work, naming the version and what to install."""
    if rdk.generation == "2.1" and serial.lower().startswith("rizon"):
        raise DriverError(f"flexiv driver: flexivrdk {rdk.version} does not support Rizon robots (robot "
                          f"'{serial}': 2.1 rejects the Rizon product model). Install flexivrdk 2.0.0 or "
                          f"1.9.4.1 instead: `pip install 'flexivrdk==2.0.0'` on Python 3.10/3.12")


def _floats(x) -> np.ndarray:
    return np.asarray(list(x), dtype=float)


class RdkLink:
    """One connected ``flexivrdk.Robot`` (+ optional Gripper) behind version-independent calls."""

    def __init__(self, rdk: Rdk, serial: str, whitelist: list[str]):
        self.rdk, self.serial = rdk, serial
        m = rdk.mod
        try:
            if rdk.generation == "2.1":
                self.robot = m.Robot(serial, verbose=False)
            else:
                self.robot = m.Robot(serial, list(whitelist), False)
        except ValueError as e:
            raise DriverError(f"flexiv driver: serial number '{serial}' rejected by flexivrdk {rdk.version}: {e} "
                              "(expected the robot's serial, e.g. Rizon4-123456)") from None
        except RuntimeError as e:
            raise DriverError(f"flexiv driver: cannot connect to robot '{serial}' with flexivrdk {rdk.version}: "
                              f"{e}. Check the serial number (on the robot's label / in Elements), the network, "
                              "that the robot is powered and its software matches this RDK version") from None
        st = self.robot.states()
        if rdk.generation == "1.9":
            self.group = None
        elif len(st) != 1:
            raise DriverError(f"flexiv driver: robot '{serial}' has joint groups {list(st)}; this driver "
                              "controls a single arm")
        else:
            self.group = next(iter(st))
        self.NRT_JOINT_POSITION = m.Mode.NRT_JOINT_POSITION
        self.gripper = None

    # ------------------------------------------------------------------ robot
    def enable(self) -> None:
        (self.robot.ServoOn if self.rdk.generation == "2.1" else self.robot.Enable)()

    def states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
        """(q_rad, dq_rad_s, tau_nm, robot timestamp)."""
        st = self.robot.states()
        if self.group is not None:
            st = st[self.group]
        return _floats(st.q), _floats(st.dq), _floats(st.tau), tuple(st.timestamp)

    def send(self, q_rad, dq_rad_s, v_max_rad_s, a_max_rad_s2) -> None:
        args = [list(map(float, x)) for x in (q_rad, dq_rad_s, v_max_rad_s, a_max_rad_s2)]
        if self.group is None:
            self.robot.SendJointPosition(*args)
        else:
            self.robot.SendJointPosition({self.group: self.rdk.mod.NrtJointPositionCmd(*args)})

    def limits(self) -> dict[str, np.ndarray]:
        """Software limits and DoF the robot reports (``info()``): flat (<=2.0) or per group (2.1)."""
        info = self.robot.info()
        out = {}
        for k in ("q_min", "q_max", "dq_max", "DoF"):
            v = getattr(info, k)
            out[k] = v[self.group] if isinstance(v, dict) else v
        return {k: (int(v) if k == "DoF" else _floats(v)) for k, v in out.items()}

    def status_name(self) -> str:
        s = self.robot.operational_status()
        return getattr(s, "name", str(s))

    def mode_name(self) -> str:
        m = self.robot.mode()
        return getattr(m, "name", str(m))

    # ------------------------------------------------------------------ gripper
    def _g(self, method: str, *args):
        fn = getattr(self.gripper, method)
        return fn(self.group, *args) if self.rdk.generation == "2.1" else fn(*args)

    def gripper_enable(self, name: str) -> tuple[float, float]:
        """Enable the named gripper; (min_width_m, max_width_m) from its params."""
        self.gripper = self.rdk.mod.Gripper(self.robot)
        self._g("Enable", name)
        p = self.gripper.params()
        p = p[self.group] if isinstance(p, dict) else p
        return float(p.min_width), float(p.max_width)

    def gripper_move(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        self._g("Move", float(width_m), float(speed_m_s), float(force_n))

    def gripper_stop(self) -> None:
        self._g("Stop")

    def gripper_width(self) -> float:
        st = self.gripper.states()
        st = st[self.group] if isinstance(st, dict) else st
        return float(st.width)
