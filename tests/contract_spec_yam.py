"""Driver contract specs for the yam adapter on its fake hardware (see tests/test_driver_contract.py).

In-process: the driver and seven simulated Damiao motors (:mod:`drivers.fakes.damiao_bus`) share
a python-can ``virtual`` channel named per test. As a process: the simulated motors run in a
child process on ``udp_multicast`` (python-can's virtual bus does not cross processes), group
and port unique per test, and the driver process joins the same group.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from agrt.config import load_robot
from drivers.fakes.damiao_bus import DamiaoBus, yam_motors
from drivers.sim_log import load_sim_log, read_jsonl
from drivers.yam_arm import YamArmDriver

REPO = Path(__file__).resolve().parents[1]
ARM = "manip"
_n = itertools.count()
_fakes: dict[int, DamiaoBus] = {}


def _home7() -> list[float]:
    return [float(x) for x in load_robot("yam").q_home_rad] + [0.0]  # joints at home, gripper closed


def make(robot, bus, log_path: Path, params: dict) -> YamArmDriver:
    channel = f"yam-{os.getpid()}-{next(_n)}"
    sim = DamiaoBus(channel, yam_motors(_home7()))
    try:
        # The simulated motors answer from a thread of the test process (GIL, two loaded cores):
        # a feedback timeout of 0.25 s instead of 0.05 s keeps a test-process stall from reading as a dead motor.
        drv = YamArmDriver(robot, ARM, bus, {"interface": "virtual", "channel": channel,
                                             "feedback_timeout_s": 0.25, **params}, log_path=log_path)
    except BaseException:
        sim.close()
        raise
    _fakes[id(drv)] = sim
    return drv


def teardown(driver: YamArmDriver) -> None:
    sim = _fakes.pop(id(driver), None)
    if sim is not None:
        sim.close()


def commands(driver: YamArmDriver, log_path: Path) -> dict:
    driver.flush_log()
    return load_sim_log(log_path)


def _udp_group_and_port() -> tuple[str, int]:
    k = next(_n)
    return f"239.74.{os.getpid() % 250}.{k % 250 + 1}", 40000 + (os.getpid() * 37 + k) % 20000


@contextmanager
def process(bus, log_path: Path) -> Iterator[list[str]]:
    group, port = _udp_group_and_port()
    fake = subprocess.Popen([sys.executable, "-m", "drivers.fakes.damiao_bus", "--interface", "udp_multicast",
                             "--channel", group, "--port", str(port), "--q0-rad=" + ",".join(map(str, _home7()))],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = fake.stdout.readline()  # the fake prints one line once its bus is open
        if "motors on" not in line:
            raise RuntimeError(f"simulated Damiao bus did not start: {line}{fake.stdout.read()}")
        yield ["drivers.yam_arm", "--rig", "ur5_yam", "--arm", ARM, "--robot", "yam", "--interface",
               "udp_multicast", "--channel", group, "--udp-port", str(port), "--log", str(log_path),
               "--rig-id", bus.rig_id, "--base-port", str(bus.base_port), "--exit-when-parent-dies"]
    finally:
        fake.terminate()
        try:
            fake.wait(5)
        except subprocess.TimeoutExpired:
            fake.kill()
            fake.wait()


def check_process_log(log_path: Path) -> None:
    lines = read_jsonl(log_path)
    assert lines[0]["type"] == "header" and lines[-1]["type"] == "summary"


def _specs() -> list:
    from test_driver_contract import DriverSpec  # the contract module imports this one

    kw = {"q_meas_tol_rad": 0.003} if "q_meas_tol_rad" in DriverSpec.__dataclass_fields__ else {}
    return [DriverSpec("yam_can-yam", "yam", make, commands, process, teardown=teardown,
                       check_process_log=check_process_log, **kw)]


SPECS: list = _specs()
