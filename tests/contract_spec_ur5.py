"""Driver contract specs for the ur5 adapter on its fake hardware (see tests/test_driver_contract.py).

``drivers.ur_rtde_arm`` runs on the real ur_rtde clients against ``drivers.fakes.ur_controller``
(its own process, on a free 127.x.y.z: ur_rtde's ports are fixed). The applied commands are
what the fake received: every servoJ the fake recorded is joined, in order, with the driver's
record of the servoJ it sent (one servoJ per written tick); ``q_cmd`` is the fake's received
target and ``q_meas``/``dq_meas`` the fake arm's state when it arrived. Timing and source
fields (tick, seq, src, dq/ddq, gripper) come from the driver's record, which servoJ cannot carry.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from drivers.fakes.ur_process import FakeURProcess
from drivers.ur_rtde_arm import URRtdeDriver

ARM = "manip"
# The fake is Python on a shared 2-core machine: its 500 Hz stream pauses for tens of ms under
# load (measured up to ~60 ms), where a real controller's does not; the driver's default is 50 ms.
FAKE_STALE_S = 0.3


def make(robot: RobotConfig, bus: BusConfig, log_path: Path, params: dict) -> URRtdeDriver:
    fake = FakeURProcess(robot.q_home_rad)
    try:
        driver = URRtdeDriver(robot, ARM, bus, {"host": fake.host, "stale_data_s": FAKE_STALE_S, **params})
    except BaseException:
        fake.close()
        raise
    driver.test_fake = fake
    return driver


def teardown(driver: URRtdeDriver) -> None:
    driver.test_fake.close()


def commands(driver: URRtdeDriver, log_path: Path) -> dict:
    """The servoJ stream the fake controller received, in the load_sim_log layout."""
    sent = list(driver.sent)  # first: the fake has received at least these (or soon will)
    n = len(sent)
    deadline = time.monotonic() + 0.5
    while len((rx := driver.test_fake.servoj())["t_s"]) < n:
        if time.monotonic() > deadline:
            raise AssertionError(f"fake received {len(rx['t_s'])} servoJ, driver sent {n}")
        time.sleep(0.01)
    cmds = [c for _, c, _, _ in sent[:n]]
    q_cmd = rx["q_rad"][:n]
    if n and not np.array_equal(q_cmd, np.array([c.q_rad for c in cmds])):
        i = int(np.argmax(np.any(q_cmd != np.array([c.q_rad for c in cmds]), axis=1)))
        raise AssertionError(f"servoJ {i}: fake received {q_cmd[i]}, driver sent {cmds[i].q_rad}")
    offset_ns = time.time_ns() - time.monotonic_ns()  # both processes use CLOCK_MONOTONIC
    r = driver.robot
    z = np.zeros((0, r.dof))
    return {
        "header": {"arm": driver.arm, "robot": r.name, "driver_kind": driver.kind, "joint_names": r.joint_names,
                   "period_s": driver.period_s},
        "events": [], "summary": None,
        "t_ns": np.array([c.t_ns for c in cmds], dtype=np.int64),
        "tick": np.array([c.tick for c in cmds], dtype=np.int64),
        "seq": np.array([c.seq for c in cmds], dtype=np.int64),
        "plan_id": np.array([c.plan_id for c in cmds], dtype=np.int64),
        "t_sp_ns": np.array([c.t_setpoint_ns for c in cmds], dtype=np.int64),
        "t_meas_ns": (rx["t_s"][:n] * 1e9 + offset_ns).astype(np.int64),
        "q_cmd": q_cmd if n else z, "dq_cmd": np.array([c.dq_rad_s for c in cmds]).reshape(n, r.dof),
        "ddq_cmd": np.array([c.ddq_rad_s2 for c in cmds]).reshape(n, r.dof),
        "q_meas": rx["q_actual_rad"][:n] if n else z, "dq_meas": rx["qd_actual_rad"][:n] if n else z,
        "gripper_cmd": np.array([np.nan if c.gripper_m is None else c.gripper_m for c in cmds], dtype=float),
        "gripper_meas": np.array([np.nan if g is None else g for _, _, _, g in sent[:n]], dtype=float),
        "src": np.array([c.source for c in cmds], dtype=str),
        "mode": np.array([m for _, _, m, _ in sent[:n]], dtype=str),
        "clamped": np.array([c.clamped for c in cmds], dtype=bool),
    }


@contextmanager
def process(bus: BusConfig, log_path: Path) -> Iterator[list[str]]:
    from agrt.config import load_robot

    with FakeURProcess(load_robot("ur5").q_home_rad) as fake:
        yield ["drivers.ur_rtde_arm", "--rig", "ur5_yam", "--arm", ARM, "--robot", "ur5", "--host", fake.host,
               "--rig-id", bus.rig_id, "--base-port", str(bus.base_port), "--exit-when-parent-dies"]


# Imported by test_driver_contract while it loads (DriverSpec is defined by then).
from test_driver_contract import DriverSpec  # noqa: E402

SPECS: list = [DriverSpec("ur_rtde-ur5", "ur5", make, commands, process, teardown=teardown)]
