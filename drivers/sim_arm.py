"""Kinematic arm simulator behind the driver contract (DESIGN §8), runnable as a process.

The simulated arm follows each written command within its own limits: every period it
moves toward the commanded position (``tracking: exact`` reaches it within the velocity
limit, never past it; ``first_order`` with time constant ``tau_s`` and the acceleration
limit too), positions clipped to the joint range. The gripper width moves toward the
command at the configured maximum speed. While disabled the arm stands still.

Every applied command and the state measured in that tick go to a JSONL log
(``--log``, format in :mod:`drivers.sim_log`), flushed at least every 0.2 s.

    python -m drivers.sim_arm --rig configs/rigs/ur5_yam.yaml --arm manip --log runs/x/manip.jsonl \
        [--setpoint-timeout-s 0.1] [--auto-enable] [--exit-when-parent-dies]
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agrt.timing import now_ns
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import DriverError
from drivers.base import DriverBase
from drivers.servo import contract_params, process_parser, robot_and_bus, run_process
from drivers.registry import register
from drivers.sim_log import JsonlWriter

log = logging.getLogger("drivers.sim_arm")
TRACKING = ("exact", "first_order")
# Below the streamer's default (50): the simulator stands in for an RT controller. Measured on
# a loaded 2-vCPU VM, 500 Hz: SCHED_OTHER p99.9 6 ms / max 78 ms; SCHED_FIFO p99.9 0.14 ms.
DEFAULT_RT_PRIORITY = 40


def _floats(x) -> list[float]:
    return [float(v) for v in x]


@register("sim")
class SimArmDriver(DriverBase):
    """Kinematic simulator; ``log_path`` (optional) receives the JSONL log."""

    HW_PARAMS = {"initial_q_rad": None, "tracking": "exact", "tau_s": 0.02}

    def __init__(self, robot: RobotConfig, arm: str, bus: BusConfig, params: dict[str, Any] | None = None,
                 *, log_path: str | Path | None = None):
        super().__init__(robot, arm, bus, params)
        hp = self.hw_params
        where = f"sim driver '{arm}' ({robot.name})"
        if hp["tracking"] not in TRACKING:
            raise DriverError(f"{where}: param 'tracking' = {hp['tracking']!r}; allowed: {list(TRACKING)}")
        if not 0 < float(hp["tau_s"]) <= 1.0:
            raise DriverError(f"{where}: param 'tau_s' = {hp['tau_s']!r} outside (0, 1] s")
        q0 = robot.q_home_rad if hp["initial_q_rad"] is None else np.asarray(hp["initial_q_rad"], dtype=float)
        if q0.shape != (self.dof,) or not np.all(np.isfinite(q0)):
            raise DriverError(f"{where}: param 'initial_q_rad' needs {self.dof} finite values, got {q0.tolist()}")
        self._q0 = q0
        self.log_path = Path(log_path) if log_path else None
        self._log: JsonlWriter | None = None
        self._hw_enabled = False

    # ------------------------------------------------------------------ hooks
    def hw_connect(self) -> None:
        self._q, self._dq = self._q0.copy(), np.zeros(self.dof)
        self._t_adv: float | None = None
        g = self.robot.gripper
        self._grip = g.open_width_m if self.has_gripper else None
        self._grip_target = self._grip
        self._t_read_ns = now_ns()
        if self.log_path is not None:
            self._log = JsonlWriter(self.log_path)
            r = self.robot
            self._log.write({"type": "header", "arm": self.arm, "robot": r.name, "driver_kind": self.kind,
                             "joint_names": r.joint_names, "period_s": self.period_s,
                             "q_min_rad": _floats(self.q_min_rad), "q_max_rad": _floats(self.q_max_rad),
                             "v_max_rad_s": _floats(self.v_max_rad_s), "a_max_rad_s2": _floats(self.a_max_rad_s2),
                             "t0_ns": self._t_read_ns})

    def hw_read(self):
        self._t_read_ns = now_ns()
        if self._log is not None:
            self._log.maybe_flush()
        return self._q.copy(), self._dq.copy(), np.zeros(self.dof), self._grip

    def hw_write(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        q_meas, dq_meas, grip_meas = self._q, self._dq, self._grip
        self._advance(q_rad, gripper_m)
        if self._log is not None:
            c = self.cmd
            self._log.write({
                "type": "cmd", "t_ns": c.t_ns, "tick": c.tick, "seq": c.seq, "plan_id": c.plan_id, "src": c.source,
                "t_sp_ns": c.t_setpoint_ns,
                "q_cmd": _floats(q_rad), "dq_cmd": _floats(dq_rad_s), "ddq_cmd": _floats(ddq_rad_s2),
                "gripper_cmd": gripper_m, "t_meas_ns": self._t_read_ns, "q_meas": _floats(q_meas),
                "dq_meas": _floats(dq_meas), "gripper_meas": grip_meas, "mode": self.mode, "clamped": c.clamped})

    def hw_enable(self) -> None:
        self._hw_enabled = True

    def hw_disable(self) -> None:
        self._hw_enabled = False
        self._dq = np.zeros(self.dof)  # brakes

    def hw_close(self) -> None:
        if self._log is not None:
            self._log.write({"type": "summary", "t_ns": now_ns(), "loop": self.loop_stats(),
                             "clamps": self.clamps, "rejected": self.rejected, "superseded": self.superseded,
                             "watchdog_trips": self.watchdog_trips, "last_applied_seq": self.last_applied_seq})
            self._log.close()

    def on_event(self, text: str) -> None:
        if self._log is not None:
            self._log.write({"type": "event", "t_ns": now_ns(), "text": text})

    def flush_log(self) -> None:
        if self._log is not None:
            self._log.flush()

    # ------------------------------------------------------------------ the simulated arm
    def _advance(self, q_cmd: np.ndarray, gripper_m: float | None) -> None:
        """One period of motion toward ``q_cmd`` within the velocity limits.

        ``exact``: moves to the command if it lies within ``v_max * elapsed`` (the streamer's
        commands respect the limits, so this is exact tracking), else by that much, never past
        it: no overshoot when a tick is late or two setpoints arrive in one tick. The command
        stream's own acceleration is checked from the log (``sim_log.check_limits``).
        ``first_order``: additionally lags with time constant ``tau_s`` and clips acceleration
        (braking early enough not to overshoot a resting target).
        """
        P = self.period_s
        t = self.cmd.t_ns / 1e9  # the tick's scheduled time: jitter in waking does not move the arm
        elapsed = P if self._t_adv is None else min(max(t - self._t_adv, 0.5 * P), 3.0 * P)
        self._t_adv = t
        if self.hw_params["tracking"] == "exact":
            step = self.v_max_rad_s * elapsed
            q1 = np.clip(self._q + np.clip(q_cmd - self._q, -step, step), self.q_min_rad, self.q_max_rad)
        else:
            tau = max(P, float(self.hw_params["tau_s"]))
            e = q_cmd - self._q  # first-order approach, capped by the braking curve v^2 = 2 a |e|
            v = np.sign(e) * np.minimum(np.abs(e) / tau, np.sqrt(2.0 * self.a_max_rad_s2 * np.abs(e)))
            v = np.clip(v, -self.v_max_rad_s, self.v_max_rad_s)
            dv = self.a_max_rad_s2 * elapsed
            v = np.clip(v, self._dq - dv, self._dq + dv)
            q1 = np.clip(self._q + v * elapsed, self.q_min_rad, self.q_max_rad)
        self._q, self._dq = q1, (q1 - self._q) / elapsed
        if self.has_gripper:
            if gripper_m is not None:
                self._grip_target = gripper_m
            step = self.robot.gripper.max_speed_m_s * P
            self._grip = float(self._grip + np.clip(self._grip_target - self._grip, -step, step))


def _parser() -> argparse.ArgumentParser:
    ap = process_parser("sim_arm", __doc__.split("\n\n")[0], sim_time=True)
    ap.add_argument("--log", type=Path, help="JSONL log of applied commands and measured states")
    ap.add_argument("--rt-priority", type=int,
                    help="SCHED_FIFO priority of the servo thread, 0: off (default: the robot file's "
                         f"driver.params.realtime_priority, else {DEFAULT_RT_PRIORITY}; falls back to normal "
                         "scheduling where not permitted)")
    ap.add_argument("--spin-s", type=float, default=0.0,
                    help="busy-wait before each tick, s (default 0: the simulator steps on scheduled time)")
    return ap


def build(args: argparse.Namespace) -> SimArmDriver:
    robot, bus = robot_and_bus(args)
    rt = args.rt_priority if args.rt_priority is not None else robot.driver.params.get(
        "realtime_priority", DEFAULT_RT_PRIORITY)
    # No busy-spin before a tick by default: the simulated arm steps on the scheduled tick time,
    # so sleep jitter does not change what it does, and three spinning 500 Hz loops (two arms
    # and the streamer) took half a core of a 2-core machine from the camera and runtime.
    params = {**contract_params(args), "realtime_priority": rt, "spin_s": args.spin_s}
    return SimArmDriver(robot, args.arm, bus, {k: v for k, v in params.items() if v is not None},
                        log_path=args.log)


def main(argv: list[str] | None = None) -> int:
    return run_process("sim_arm", _parser().parse_args(argv), build)


if __name__ == "__main__":
    sys.exit(main())
