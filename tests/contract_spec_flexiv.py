"""Driver contract specs for the flexiv adapter on its fake hardware (see tests/test_driver_contract.py).

The real ``drivers.flexiv_arm`` runs on the fake ``flexivrdk`` (drivers/fakes/flexivrdk, put on
``sys.path`` here and on ``PYTHONPATH`` for driver processes). The applied commands are what the
fake robot received (``SendJointPosition`` targets, with the state it measured at that moment),
joined with the driver's metadata of the same write (tick, seq, source, clamp).
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from drivers.flexiv_arm import FlexivArmDriver

REPO = Path(__file__).resolve().parents[1]
FAKES = REPO / "drivers" / "fakes"
ARM = "manip"
SERIAL = "Rizon4-123456"
GRIPPER = "Flexiv-GN01"


def load_fake(version: str = "2.0"):
    """Import the fake flexivrdk afresh for ``version`` (the API shape is fixed at import)."""
    if str(FAKES) not in sys.path:
        sys.path.insert(0, str(FAKES))
    for name in [m for m in sys.modules if m == "flexivrdk" or m.startswith("flexivrdk.")]:
        del sys.modules[name]
    old = os.environ.get("AGRT_FAKE_FLEXIVRDK_VERSION")
    os.environ["AGRT_FAKE_FLEXIVRDK_VERSION"] = version
    try:
        mod = importlib.import_module("flexivrdk")
    finally:
        if old is None:
            os.environ.pop("AGRT_FAKE_FLEXIVRDK_VERSION")
        else:
            os.environ["AGRT_FAKE_FLEXIVRDK_VERSION"] = old
    if not getattr(mod, "IS_FAKE", False):
        raise RuntimeError(f"imported a real flexivrdk from {mod.__file__}, not the fake")
    return mod


class RecordingFlexivDriver(FlexivArmDriver):
    """The real driver; each write's metadata is kept to join it with what the fake received."""

    def __init__(self, *args, sim, **kw):
        super().__init__(*args, **kw)
        self.sim = sim
        self.meta: list[tuple] = []

    def hw_write(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        n0 = len(self.sim.sent)
        super().hw_write(q_rad, dq_rad_s, ddq_rad_s2, gripper_m)
        if len(self.sim.sent) > n0:
            self.meta.append((n0, self.cmd, self.mode))


def make_driver(robot, bus, params: dict | None = None, *, version: str = "2.0", q0_rad=None, **sim_kw):
    """(driver, fake module, SimRobot): a fake robot at ``q0_rad`` (default: home) and the driver."""
    fk = load_fake(version)
    sim = fk.fake.add_robot(SERIAL, robot.q_home_rad if q0_rad is None else q0_rad, **sim_kw)
    sim.gripper.width_m = robot.gripper.open_width_m
    p = {"robot_sn": SERIAL, "gripper_name": GRIPPER, **(params or {})}
    return RecordingFlexivDriver(robot, ARM, bus, p, sim=sim), fk, sim


def _make(robot, bus, _log_path: Path, params: dict) -> FlexivArmDriver:
    return make_driver(robot, bus, params)[0]


def _teardown(driver: FlexivArmDriver) -> None:
    sys.modules["flexivrdk"].fake.reset()


def commands(driver: RecordingFlexivDriver, _log_path: Path | None = None) -> dict:
    """Applied commands in the :func:`drivers.sim_log.load_sim_log` layout."""
    sent, meta, n = driver.sim.sent, list(driver.meta), driver.dof
    rows = [(sent[i], c, mode) for i, c, mode in meta]
    r = driver.robot

    def arr(f, dtype=float, shape=None):
        a = np.array([f(s, c, m) for s, c, m in rows], dtype=dtype)
        return a.reshape(len(rows), n) if shape else a

    nan = float("nan")
    return {
        "header": {"arm": driver.arm, "robot": r.name, "driver_kind": driver.kind, "joint_names": r.joint_names,
                   "period_s": driver.period_s, "q_min_rad": r.q_min_rad.tolist(), "q_max_rad": r.q_max_rad.tolist(),
                   "v_max_rad_s": r.v_max_rad_s.tolist(), "a_max_rad_s2": r.a_max_rad_s2.tolist()},
        "events": [], "summary": None,
        "t_ns": arr(lambda s, c, m: c.t_ns, np.int64), "tick": arr(lambda s, c, m: c.tick, np.int64),
        "seq": arr(lambda s, c, m: c.seq, np.int64), "plan_id": arr(lambda s, c, m: c.plan_id, np.int64),
        "t_sp_ns": arr(lambda s, c, m: c.t_setpoint_ns, np.int64), "t_meas_ns": arr(lambda s, c, m: s["t_ns"], np.int64),
        "q_cmd": arr(lambda s, c, m: s["q_d"], shape=True), "dq_cmd": arr(lambda s, c, m: s["dq_d"], shape=True),
        "ddq_cmd": arr(lambda s, c, m: c.ddq_rad_s2, shape=True),
        "q_meas": arr(lambda s, c, m: s["q"], shape=True), "dq_meas": arr(lambda s, c, m: s["dq"], shape=True),
        "gripper_cmd": arr(lambda s, c, m: nan if s["gripper_target"] is None else s["gripper_target"]),
        "gripper_meas": arr(lambda s, c, m: s["gripper_width"]),
        "src": np.array([c.source for _, c, _ in rows], dtype=str),
        "mode": np.array([m for _, _, m in rows], dtype=str),
        "clamped": np.array([c.clamped for _, c, _ in rows], dtype=bool),
    }


@contextmanager
def process(bus, record_path: Path) -> Iterator[list[str]]:
    """Environment that makes a driver process import the fake with one robot at home."""
    from agrt.config import load_robot

    home = load_robot("flexiv_rizon4").q_home_rad
    env = {"PYTHONPATH": os.pathsep.join([str(FAKES), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
           "AGRT_FAKE_FLEXIVRDK_VERSION": "2.0", "AGRT_FAKE_FLEXIVRDK_ROBOT": SERIAL,
           "AGRT_FAKE_FLEXIVRDK_Q0": ",".join(repr(float(v)) for v in home),
           "AGRT_FAKE_FLEXIVRDK_RECORD": str(record_path)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield ["drivers.flexiv_arm", "--rig", "flexiv_rizon4_yam", "--arm", ARM, "--serial", SERIAL,
               "--gripper-name", GRIPPER, "--rig-id", bus.rig_id, "--base-port", str(bus.base_port),
               "--exit-when-parent-dies"]
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def check_process_log(record_path: Path) -> None:
    """A cleanly exited, auto-enabled driver: Enable, NRT mode, commands streamed, Stop last."""
    calls = [json.loads(line) for line in record_path.read_text().splitlines()]
    names = [c["call"] for c in calls]
    assert "Enable" in names and "SwitchMode" in names, names
    assert names[-1] == "Stop" and calls[-1]["n_sent"] > 0, calls[-3:]


def _specs() -> list:
    from test_driver_contract import DriverSpec  # the contract module imports this one

    # The robot's own motion generator (acceleration-bounded like the stream it follows) settles the
    # last ~0.1 mrad some tens of ms after the driver's stop ramp ends.
    kw = {"q_meas_tol_rad": 5e-4} if "q_meas_tol_rad" in DriverSpec.__dataclass_fields__ else {}
    return [DriverSpec("flexiv-rizon4", "flexiv_rizon4", _make, commands, process, teardown=_teardown,
                       check_process_log=check_process_log, **kw)]


SPECS: list = _specs()
