"""The servo loop's building blocks (DESIGN §5): contract parameters, the per-tick command,
the fixed-rate loop, the jerk-limited stop ramp, and ``serve`` for a driver process.

``RateLoop`` (:mod:`agrt.timing.rate`) ticks on the installed clock's deadlines (sleep-then-spin
and SCHED_FIFO on the wall clock); ``StopRamp`` (:mod:`agrt.timing.stop`) decelerates within the
acceleration and jerk limits and rests. Both are shared with the streamer.
:class:`drivers.base.DriverBase` ties them to the hardware hooks; all names here are also
importable from ``drivers.base``.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from agrt import timing
from agrt.signals import set_on_signals
from agrt.timing.rate import RateLoop  # noqa: F401  (re-exported)
from agrt.timing.stop import StopRamp  # noqa: F401  (re-exported)
from agrt.errors import DriverError

if TYPE_CHECKING:
    from drivers.base import DriverBase

log = logging.getLogger("drivers.base")  # one logger for the driver contract, whatever the module


@dataclass(frozen=True)
class DriverParams:
    """Contract parameters (robot file ``driver.params`` or process flags); units in names."""

    setpoint_timeout_s: float = 0.1  # newest valid setpoint older than this: watchdog trip
    extrapolate_max_s: float = 0.03  # a setpoint is sampled at most this long after its t_ns
    state_rate_hz: float = 0.0  # 0: publish state at the native rate
    realtime_priority: int = 0  # SCHED_FIFO priority of the loop thread; 0: do not ask
    spin_s: float = 0.00015  # busy-wait before each tick (time.sleep overshoots ~80 us, p99 110 us)
    limit_tol_rad: float = 0.01  # a setpoint beyond a position limit by more: fault
    jump_tol_rad: float = 0.02  # a setpoint this far beyond one tick's reach: rejected
    vel_tol: float = 0.02  # relative slack of the per-tick position-step (velocity) clamp

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "setpoint_timeout_s": (0.005, 10.0), "extrapolate_max_s": (0.0, 1.0),
        "state_rate_hz": (0.0, 2000.0), "realtime_priority": (0, 99), "spin_s": (0.0, 0.005),
        "limit_tol_rad": (0.0, 0.2), "jump_tol_rad": (0.0, 0.5), "vel_tol": (0.0, 1.0),
    }

    @classmethod
    def split(cls, params: dict[str, Any], where: str) -> tuple["DriverParams", dict[str, Any]]:
        """(contract params, the rest for the hardware adapter); range errors name ``where``."""
        names = {f.name for f in fields(cls)}
        mine = {k: v for k, v in params.items() if k in names and v is not None}
        for k, v in mine.items():
            lo, hi = cls.RANGES[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise DriverError(f"{where}: driver param '{k}' = {v!r} outside [{lo}, {hi}]")
        return cls(**mine), {k: v for k, v in params.items() if k not in names}


@dataclass(frozen=True)
class Command:
    """What the driver writes in one tick; joint order of the robot config."""

    q_rad: np.ndarray  # (n,)
    dq_rad_s: np.ndarray  # (n,)
    ddq_rad_s2: np.ndarray  # (n,)
    gripper_m: float | None
    seq: int = -1  # setpoint it came from; -1 when the driver generated it
    plan_id: int = -1
    source: str = "hold"  # setpoint | ramp | hold
    clamped: bool = False
    tick: int = 0  # index on the loop's schedule
    t_ns: int = 0  # scheduled time of the tick (bus time base)
    t_setpoint_ns: int = 0  # t_ns of the setpoint sampled (t_ns - t_setpoint_ns: extrapolated); 0 if none


def process_parser(name: str, description: str, sim_time: bool = False):
    """Arguments every driver process takes (its own are added by the driver): --rig --arm
    --robot --setpoint-timeout-s --extrapolate-max-s --state-rate-hz --auto-enable
    --exit-when-parent-dies --rig-id --base-port -v (the contract params: ``contract_params``)."""
    import argparse

    ap = argparse.ArgumentParser(prog=f"python -m drivers.{name}", description=description)
    ap.add_argument("--rig", required=True, help="rig name or path (configs/rigs/*.yaml)")
    ap.add_argument("--arm", required=True, choices=("manip", "neck"), help="arm role on the bus")
    ap.add_argument("--robot", help="robot name or YAML path instead of the rig's robot for this arm")
    ap.add_argument("--setpoint-timeout-s", type=float, help="watchdog timeout (default 0.1 s)")
    ap.add_argument("--extrapolate-max-s", type=float,
                    help="a setpoint is sampled at most this long after its t_ns (default: the robot file's, "
                         "else 0.03 s)")
    ap.add_argument("--state-rate-hz", type=float, help="state publishing rate (default: native rate)")
    ap.add_argument("--auto-enable", action="store_true", help="enable right after start")
    ap.add_argument("--exit-when-parent-dies", action="store_true", help="stop when the parent process exits")
    if sim_time:  # simulators only: hardware runs on the wall clock
        ap.add_argument("--sim-time", action="store_true",
                        help="run on the simulated clock (lockstep with drivers.sim_clock; participant = --arm)")
    ap.add_argument("--rig-id", help="override bus.rig_id (tests)")
    ap.add_argument("--base-port", type=int, help="override bus.base_port (tests)")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def contract_params(args) -> dict[str, float]:
    """The contract params given as flags of ``process_parser`` (the rest: robot file, defaults)."""
    given = {"setpoint_timeout_s": args.setpoint_timeout_s, "extrapolate_max_s": args.extrapolate_max_s,
             "state_rate_hz": args.state_rate_hz}
    return {k: v for k, v in given.items() if v is not None}


def robot_and_bus(args):
    """(RobotConfig, BusConfig) of a driver process: the rig's robot for ``--arm`` (or
    ``--robot``) and the rig's bus with ``--rig-id``/``--base-port`` applied."""
    from agrt.config import load_rig, load_robot
    from agrt.config.rig import BusConfig

    rig = load_rig(args.rig)
    robot = load_robot(args.robot or rig.arms[args.arm].robot)
    over = {k: v for k, v in (("rig_id", args.rig_id), ("base_port", args.base_port)) if v is not None}
    return robot, BusConfig(**{**rig.bus.model_dump(), **over})


def run_process(name: str, args, build) -> int:
    """The body of every ``python -m drivers.<name>``: logging from ``args.verbose``, the driver
    from ``build(args)`` (exit 2 on bad input, nothing started), ``serve`` with
    ``--auto-enable`` (exit 1 on an error while running)."""
    from agrt.bus.messages import ControlReply, ControlRequest
    from agrt.errors import AgrtError

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    timing.install_from_args(args.arm, getattr(args, "sim_time", False))
    try:
        driver = build(args)
    except AgrtError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2

    def on_started(d: DriverBase) -> None:
        if args.auto_enable:
            rep = ControlReply.decode(d.handle_control(ControlRequest("enable", "--auto-enable").encode()))
            log.info("auto-enable: %s (%s)", rep.message, rep.mode)

    try:
        return serve(driver, exit_when_parent_dies=args.exit_when_parent_dies, on_started=on_started)
    except AgrtError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 1


def serve(driver: DriverBase, *, exit_when_parent_dies: bool = False, poll_s: float = 0.05,
          on_started=None) -> int:
    """Run ``driver`` until SIGTERM/SIGINT, a ``shutdown`` request or the parent's death;
    always closes it (decelerating first if it moves). ``on_started(driver)`` runs once up."""
    stop = threading.Event()
    handlers = set_on_signals(stop)
    parent = os.getppid()
    try:
        driver.start()
        if on_started is not None:
            on_started(driver)
        while not stop.is_set() and not driver.stopped.is_set():
            if exit_when_parent_dies and os.getppid() != parent:
                log.warning("driver %s: parent process %d died; stopping", driver.arm, parent)
                break
            stop.wait(poll_s)
    finally:
        driver.close()
        stop.set()  # ends the signal relay thread
        for s, h in handlers.items():
            signal.signal(s, h)
    if driver.crashed:
        log.error("driver %s: %s", driver.arm, driver.crashed)
        return 1
    return 0
