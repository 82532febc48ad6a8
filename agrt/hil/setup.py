"""From ``agrt hil`` arguments to what will run, including the safety gate for real arms.

- Default: the simulator driver on an isolated bus (own rig id, free ports), so a sim run can
  never reach a real driver that listens on the rig's bus.
- A hardware driver kind or ``--attach`` without ``--real`` is refused unless ``--fake``
  declares that the driver talks to a fake controller.
- ``--real`` needs ``--i-understand-this-moves-the-robot``, a hardware driver kind, and clamps
  ``--speed-scale`` to ``REAL_MAX_SPEED_SCALE``. What will move is printed before anything starts.
"""

from __future__ import annotations

import argparse
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

from agrt.config import load_robot
from agrt.config.load import REPO_ROOT
from agrt.config.rig import RIGS_DIR, BusConfig, RigConfig, load_rig
from agrt.config.robot import RobotConfig
from agrt.errors import ConfigError
from agrt.hil.motion import MAX_AMPLITUDE_RAD
from agrt.hil.result import SCENARIO_NAMES, THRESHOLDS, parse_overrides

REAL_MAX_SPEED_SCALE = 0.25
CONFIRM_FLAG = "--i-understand-this-moves-the-robot"


def add_parser(sub) -> None:
    p = sub.add_parser("hil", help="hardware-in-the-loop scenarios against one arm driver (docs/hil.md)")
    p.add_argument("--robot", required=True, help="ur5 | flexiv_rizon4 | yam")
    p.add_argument("--rig", help="rig file or name (default: the robot's rig)")
    p.add_argument("--driver", help="driver kind to start (default sim; with --real the robot config's)")
    p.add_argument("--driver-arg", action="append", metavar="ARG",
                   help="extra argument for the driver process, repeatable (e.g. --driver-arg=--host=...)")
    p.add_argument("--attach", action="store_true", help="use a driver that is already running on the bus")
    p.add_argument("--fake", action="store_true", help="declare that a hardware driver talks to a fake controller")
    p.add_argument("--scenario", action="append", choices=list(SCENARIO_NAMES), help="repeatable; default: all")
    p.add_argument("--out", help="report directory (default runs/hil-<time>-<robot>)")
    p.add_argument("--real", action="store_true", help="a real arm: needs " + CONFIRM_FLAG)
    p.add_argument(CONFIRM_FLAG, dest="confirm", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--speed-scale", type=float, default=0.1, help="fraction of the limits (default 0.1; real <= 0.25)")
    p.add_argument("--amplitude-rad", type=float, default=0.1, help="joint excursion (default and max 0.1 rad)")
    p.add_argument("--threshold", action="append", metavar="NAME=VALUE",
                   help="override a threshold; names: " + ", ".join(THRESHOLDS))
    p.add_argument("--timing-tol-s", type=float, default=0.005, help="scheduling slack on timing thresholds")
    p.add_argument("--rig-id", help="bus rig id override")
    p.add_argument("--base-port", type=int, help="bus base port override")
    p.set_defaults(func=_run_cli)


def _run_cli(a) -> int:
    a.scenario = a.scenario or list(SCENARIO_NAMES)
    setup = resolve(a)  # ConfigError -> exit 2, nothing started
    for line in setup.banner:
        print(f"agrt hil: {line}", flush=True)
    from agrt.hil.runner import run  # zenoh, cv2 and the scenarios only once the gate is passed

    return run(setup)


@dataclass
class HilSetup:
    robot: RobotConfig
    rig: RigConfig
    rig_path: Path
    arm: str  # bus role: manip | neck
    driver_kind: str
    driver_args: list[str]
    attach: bool
    real: bool
    bus: BusConfig
    scenarios: list[str]
    out_dir: Path
    speed_scale: float
    amplitude_rad: float
    timing_tol_s: float
    overrides: dict[str, float]
    banner: list[str] = field(default_factory=list)


def _rig_for(robot: str, rig_arg: str | None) -> Path:
    if rig_arg:
        p = Path(rig_arg)
        return p if p.suffix in (".yaml", ".yml") else RIGS_DIR / f"{rig_arg}.yaml"
    own = RIGS_DIR / f"{robot}_yam.yaml"
    if own.is_file():
        return own
    for p in sorted(RIGS_DIR.glob("*.yaml")):  # the perception arm appears in every rig
        if load_rig(p).perception.robot == robot:
            return p
    raise ConfigError(f"no rig in {RIGS_DIR} uses robot '{robot}'; pass --rig")


def _arm_of(rig: RigConfig, robot: str, rig_path: Path) -> str:
    for role, placement in rig.arms.items():
        if placement.robot == robot:
            return role
    raise ConfigError(f"{rig_path}: robot '{robot}' is neither the manipulator ({rig.manipulator.robot}) "
                      f"nor the perception arm ({rig.perception.robot})")


def free_base_port(n: int = 8) -> int:
    """A block of ``n`` free loopback ports (the role ports of an isolated bus)."""
    start = 30000 + (os.getpid() * 37) % 20000
    for base in range(start, start + 4000, 10):
        try:
            for p in range(base, base + n):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
    raise ConfigError("no block of 8 free loopback ports found for the harness's bus")


def _driver_kind(a, robot: RobotConfig) -> str:
    if a.real:
        kind = a.driver or robot.driver.kind
        if kind == "sim":
            raise ConfigError(f"--real: robot '{robot.name}' names driver kind 'sim' in its config; "
                              "pass --driver <hardware kind> (e.g. ur_rtde, flexiv, yam_can)")
        if not a.confirm:
            raise ConfigError(f"--real moves the {robot.name} with driver '{kind}': add {CONFIRM_FLAG} "
                              "after checking that the workspace is clear and the e-stop is in reach")
        return kind
    kind = a.driver or "sim"
    if (kind != "sim" or a.attach) and not a.fake:
        what = "--attach" if a.attach else f"driver '{kind}'"
        raise ConfigError(f"{what} may reach real hardware: use --real {CONFIRM_FLAG} for a real arm, "
                          "or --fake when the driver talks to a fake controller")
    return kind


def resolve(a) -> HilSetup:
    """Validate ``agrt hil`` arguments; ConfigError (exit 2) names what is wrong."""
    robot = load_robot(a.robot)
    rig_path = _rig_for(robot.name, a.rig)
    rig = load_rig(rig_path)
    arm = _arm_of(rig, robot.name, rig_path)
    kind = _driver_kind(a, robot)
    if not 0 < a.speed_scale <= 1.0:
        raise ConfigError(f"--speed-scale {a.speed_scale}: allowed (0, 1] (fraction of the velocity limits)")
    if not 0 < a.amplitude_rad <= MAX_AMPLITUDE_RAD:
        raise ConfigError(f"--amplitude-rad {a.amplitude_rad}: allowed (0, {MAX_AMPLITUDE_RAD}]")
    speed, banner = a.speed_scale, []
    if a.real and speed > REAL_MAX_SPEED_SCALE:
        banner.append(f"--speed-scale {speed} clamped to {REAL_MAX_SPEED_SCALE} for a real arm")
        speed = REAL_MAX_SPEED_SCALE
    over = {k: v for k, v in (("rig_id", a.rig_id), ("base_port", a.base_port)) if v is not None}
    if kind == "sim" and not a.attach and not over:  # isolated: never the rig's real bus
        over = {"rig_id": f"hil{os.getpid()}", "base_port": free_base_port()}
    bus = BusConfig(**{**rig.bus.model_dump(), **over})
    out = Path(a.out) if a.out else REPO_ROOT / "runs" / f"hil-{time.strftime('%Y%m%d-%H%M%S')}-{robot.name}"
    setup = HilSetup(robot, rig, rig_path, arm, kind, list(a.driver_arg or []), a.attach, a.real, bus,
                     a.scenario or [], out, speed, a.amplitude_rad, a.timing_tol_s, parse_overrides(a.threshold))
    setup.banner = banner + _what_moves(setup)
    return setup


def _what_moves(s: HilSetup) -> list[str]:
    where = "attached to a running driver" if s.attach else f"starting driver '{s.driver_kind}'"
    lines = [f"{'REAL ARM' if s.real else 'simulated/fake arm'}: {s.robot.name} as '{s.arm}' on rig "
             f"'{s.rig.name}' (bus {s.bus.rig_id} @ {s.bus.host}:{s.bus.base_port}), {where}",
             f"moves: every joint up to {s.amplitude_rad:.3f} rad from where it stands, at {s.speed_scale:.2f} "
             f"of its velocity/acceleration limits; scenarios: {', '.join(s.scenarios)}"]
    if "estop" in s.scenarios:
        lines.append(f"estop: puts an e-stop on {s.bus.rig_id}/estop (every driver of the rig latches it; "
                     "the harness clears only its own arm)")
    if "restart" in s.scenarios and not s.attach:
        lines.append("restart: SIGKILLs the driver process while the arm holds, then starts it again")
    return lines
