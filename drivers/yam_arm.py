"""I2RT YAM arm behind the driver contract: Damiao motors in MIT mode over python-can (DESIGN §5).

Every tick sends one MIT command to every motor on the bus (six joints and, where the chain
has one, the gripper motor): the base's checked command as the position target, its velocity
as feed-forward, the chain's kp/kd and ``t_ff = 0`` (no gravity compensation yet). Each frame
is answered with a feedback frame; ``hw_read`` uses the newest one per motor.

Motor phases: ``off`` (motors disabled: the loop polls each with the idempotent disable frame,
which the firmware answers with feedback, so state stays fresh without energising anything),
``enabling``/``disabling`` (the control worker talks to the motors), ``on`` (fed every tick).
The firmware drops a motor into damping after 400 ms without a command, so while ``on`` the
driver sends a hold command from ``hw_read`` whenever ``hw_write`` has not sent one for
``KEEPALIVE_TICKS`` periods (the window between enabling and the base's first tick). On
disable and close the driver holds, ramps kp to 0 over ``disable_ramp_s`` keeping kd
(damping), then disables the motors.

Faults (``report_fault``, readable): a motor silent for ``feedback_timeout_s`` after a request,
a firmware status other than enabled while ``on`` (any error status while ``off``), a MOSFET or
rotor temperature at ``temp_limit_c``. ``temp_warn_c`` logs a warning; ``temperatures_c()``
returns the newest readings. Joint positions: motor positions (direction +1) plus a ±2π offset
fixed at connect for readings beyond ±π (as i2rt does).

    python -m drivers.yam_arm --rig R --arm neck [--channel can0] [--interface socketcan] \
        [--auto-enable] [--exit-when-parent-dies]
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from agrt import timing
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import DriverError
from drivers import damiao as dm
from drivers.base import DriverBase
from drivers.servo import contract_params, process_parser, robot_and_bus, run_process
from drivers.damiao_chain import MotorChain
from drivers.registry import register
from drivers.sim_log import JsonlWriter

log = logging.getLogger("drivers.yam_arm")
KEEPALIVE_TICKS = 2  # hw_read sends a hold command if hw_write sent none for this many periods
REENABLE_MOVED_RAD = 0.02  # clear_fault refuses to re-energise a motor that moved more while off


def _floats(x) -> list[float]:
    return [float(v) for v in x]


@register("yam_can")
class YamArmDriver(DriverBase):
    """YAM on a CAN bus; ``log_path`` (optional) receives the sim_log-layout command log."""

    HW_PARAMS = {
        "interface": "socketcan", "channel": "can0", "udp_port": None,  # udp_port: udp_multicast only
        "motors": None,  # [[name, can_id, type, kp, kd], ...]; default: the YAM chain (facts §3.1)
        "feedback_timeout_s": 0.05,  # a request unanswered this long: fault
        "connect_timeout_s": 0.3,  # per motor, for its first feedback / enable acknowledgement
        # agrt's choices (Damiao publishes no thresholds we could verify): warn, then fault.
        "temp_warn_c": 60.0, "temp_limit_c": 75.0,
        "disable_ramp_s": 0.3,
        "gripper_closed_rad": 0.0, "gripper_stroke_rad": 6.57,  # motor rad at closed; closed -> open
    }

    def __init__(self, robot: RobotConfig, arm: str, bus: BusConfig, params: dict[str, Any] | None = None,
                 *, log_path: str | Path | None = None):
        super().__init__(robot, arm, bus, params)
        self.where = f"yam_can driver '{arm}' ({robot.name})"
        self.chain_cfg = self._chain_from_params()
        n_extra = len(self.chain_cfg) - self.dof
        if n_extra not in (0, 1):
            raise DriverError(f"{self.where}: {len(self.chain_cfg)} motors for {self.dof} joints; allowed: "
                              f"{self.dof} (no gripper motor) or {self.dof + 1} (last one is the gripper)")
        if self.has_gripper and n_extra == 0:
            raise DriverError(f"{self.where}: the robot config has a gripper but the motor chain has no gripper "
                              f"motor; add it as motor {self.dof + 1}")
        hp = self.hw_params
        for k in ("feedback_timeout_s", "connect_timeout_s", "disable_ramp_s", "gripper_stroke_rad"):
            if isinstance(hp[k], bool) or not isinstance(hp[k], (int, float)) or not 0 < hp[k] <= 10:
                raise DriverError(f"{self.where}: param '{k}' = {hp[k]!r} outside (0, 10]")
        if not 0 < hp["temp_warn_c"] <= hp["temp_limit_c"] <= 120:
            raise DriverError(f"{self.where}: needs 0 < temp_warn_c <= temp_limit_c <= 120 degC, got "
                              f"{hp['temp_warn_c']!r}, {hp['temp_limit_c']!r}")
        self.kp = np.array([m.kp for m in self.chain_cfg])
        self.kd = np.array([m.kd for m in self.chain_cfg])
        self.log_path = Path(log_path) if log_path else None
        self._log: JsonlWriter | None = None
        self.chain: MotorChain | None = None
        self.phase = "off"
        self._phase_lock = threading.Lock()  # a poll or keepalive never races a phase change
        self._offset_rad = np.zeros(self.dof)  # joint = motor + offset
        self._hold_motor_rad = np.zeros(len(self.chain_cfg))  # last target sent, motor frame
        self._t_sent_s = 0.0
        self._reported: set[str] = set()
        self._t_warned: dict[int, float] = {}
        self._last: tuple = (np.zeros(self.dof), np.zeros(self.dof), 0)

    def _chain_from_params(self) -> list[dm.ChainMotor]:
        rows = self.hw_params["motors"]
        if rows is None:
            return list(dm.YAM_CHAIN[: self.dof + 1])
        out = []
        for r in rows:
            try:
                name, cid, tn, kp, kd = r
                m = dm.ChainMotor(str(name), int(cid), str(tn), float(kp), float(kd))
            except (TypeError, ValueError):
                raise DriverError(f"{self.where}: param 'motors' rows must be [name, can_id, type, kp, kd], "
                                  f"got {r!r}") from None
            dm.motor_type(m.type_name)
            if not (0 < m.can_id < 0x10 and dm.KP_RANGE[0] <= m.kp <= dm.KP_RANGE[1]
                    and dm.KD_RANGE[0] <= m.kd <= dm.KD_RANGE[1]):
                raise DriverError(f"{self.where}: motor {r!r}: can_id must be 1..15, kp in {dm.KP_RANGE}, "
                                  f"kd in {dm.KD_RANGE}")
            out.append(m)
        return out

    # ------------------------------------------------------------------ hooks
    def hw_connect(self) -> None:
        hp = self.hw_params
        self.chain = chain = MotorChain(self.chain_cfg, hp["interface"], hp["channel"], port=hp["udp_port"],
                                        where=self.where)
        try:
            self._probe_motors()
        except BaseException:
            chain.close()
            self.chain = None
            raise
        p = np.array([r.fb.p_rad for r in chain.readings()])
        jp = p[: self.dof]
        self._offset_rad = np.where(jp > math.pi, -2 * math.pi, np.where(jp < -math.pi, 2 * math.pi, 0.0))
        self._hold_motor_rad = p.copy()
        if self.log_path is not None:
            self._open_log()

    def _probe_motors(self) -> None:
        """Poll every motor with the disable frame until it answers; clear a stale timeout status."""
        chain, t0 = self.chain, timing.wall_monotonic_s()
        idx = list(range(len(self.chain_cfg)))
        chain.send_special(dm.DISABLE)
        missing = chain.wait_for(lambda i, fb: True, idx, self.hw_params["connect_timeout_s"], t0,
                                 lambda m: chain.send_special(dm.DISABLE, m))
        if missing:
            raise DriverError(f"{self.where}: no feedback from {', '.join(chain.label(i) for i in missing)} "
                              f"within {self.hw_params['connect_timeout_s'] * 1e3:.0f} ms on "
                              f"{self.hw_params['interface']} {self.hw_params['channel']!r}; check power, "
                              f"wiring and CAN ids (expected feedback on id + 0x10)")
        # A previous session that ended without disabling leaves "communication lost": benign at connect.
        timed_out = [i for i, r in enumerate(chain.readings()) if r.fb.status == dm.STATUS_TIMEOUT]
        if timed_out:
            t1 = timing.wall_monotonic_s()
            chain.send_special(dm.CLEAR_ERROR, timed_out)
            chain.wait_for(lambda i, fb: fb.status != dm.STATUS_TIMEOUT, timed_out,
                           self.hw_params["connect_timeout_s"], t1, lambda m: chain.send_special(dm.CLEAR_ERROR, m))

    def hw_read(self):
        chain = self.chain
        now = timing.wall_monotonic_s()
        with self._phase_lock:
            if self.phase == "off":
                chain.send_special(dm.DISABLE)  # idempotent poll: keeps the motors off, gets feedback
            elif self.phase == "on" and now - self._t_sent_s > KEEPALIVE_TICKS * self.period_s:
                self._send_hold(self.kp)
        readings = chain.readings()
        self._check(readings, now)
        p = np.array([r.fb.p_rad for r in readings])
        v = np.array([r.fb.v_rad_s for r in readings])
        t = np.array([r.fb.t_nm for r in readings])
        n = self.dof
        q, dq = p[:n] + self._offset_rad, v[:n]
        self._last = (q, dq, timing.now_ns())
        if self._log is not None:
            self._log.maybe_flush()
        return q, dq, t[:n], (self._gripper_width(p[n]) if self.has_gripper else None)

    def hw_write(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        n = self.dof
        target = self._hold_motor_rad.copy()
        target[:n] = q_rad - self._offset_rad
        vel = np.zeros(len(target))
        vel[:n] = dq_rad_s
        if self.has_gripper and gripper_m is not None:
            target[n] = self._gripper_motor_rad(gripper_m, target[n])
        self._send(target, vel, self.kp)
        if self._log is not None:
            self._log_cmd(q_rad, dq_rad_s, ddq_rad_s2, gripper_m)

    def hw_enable(self) -> None:
        chain = self.chain
        with self._phase_lock:
            self.phase = "enabling"
        try:
            t0 = timing.wall_monotonic_s()
            idx = list(range(len(self.chain_cfg)))
            chain.send_special(dm.ENABLE)
            bad = chain.wait_for(lambda i, fb: fb.status == dm.STATUS_ENABLED, idx,
                                 self.hw_params["connect_timeout_s"], t0, lambda m: chain.send_special(dm.ENABLE, m))
            if bad:
                raise DriverError(f"{self.where}: cannot enable {self._status_list(bad)}; motors disabled again")
            # Hold where each motor is now, before the firmware's zero command lets the arm sag.
            self._hold_motor_rad = np.array([r.fb.p_rad for r in chain.readings()])
            self._send_hold(self.kp)
        except BaseException:
            chain.send_special(dm.DISABLE)
            self.phase = "off"
            raise
        self._reported.clear()
        self.phase = "on"

    def hw_disable(self) -> None:
        if self.chain is None or self.phase == "off":
            return
        with self._phase_lock:
            self.phase = "disabling"
        try:
            n_steps = max(1, int(round(self.hw_params["disable_ramp_s"] / self.period_s)))
            for k in range(n_steps, -1, -1):  # hold, kp ramps to 0, kd stays: the arm settles damped
                t = timing.wall_monotonic_s()
                self._send_hold(self.kp * (k / n_steps))
                timing.wall_sleep_s(max(0.0, self.period_s - (timing.wall_monotonic_s() - t)))
        finally:
            t0 = timing.wall_monotonic_s()
            self.chain.send_special(dm.DISABLE)
            self.phase = "off"
            left = self.chain.wait_for(lambda i, fb: fb.status != dm.STATUS_ENABLED, range(len(self.chain_cfg)),
                                       0.1, t0, lambda m: self.chain.send_special(dm.DISABLE, m))
            if left:
                log.error("%s: %s did not acknowledge disable", self.where, self._status_list(left))

    def hw_clear_fault(self) -> None:
        chain = self.chain
        readings = chain.readings()
        errs = [i for i, r in enumerate(readings) if r.fb.status not in (dm.STATUS_DISABLED, dm.STATUS_ENABLED)]
        if self.phase == "on":
            moved = [i for i in errs if abs(readings[i].fb.p_rad - self._hold_motor_rad[i]) > REENABLE_MOVED_RAD]
            if moved:
                raise DriverError(f"{self.where}: {', '.join(chain.label(i) for i in moved)} moved more than "
                                  f"{REENABLE_MOVED_RAD} rad from its hold target while off; disable and enable "
                                  "to resume from the measured position")
        if errs:
            t0 = timing.wall_monotonic_s()
            for _ in range(3):  # as i2rt does
                chain.send_special(dm.CLEAR_ERROR, errs)
            chain.wait_for(lambda i, fb: fb.status in (dm.STATUS_DISABLED, dm.STATUS_ENABLED), errs,
                           self.hw_params["connect_timeout_s"], t0)
            if self.phase == "on":
                t1 = timing.wall_monotonic_s()
                chain.send_special(dm.ENABLE, errs)
                self._send_hold(self.kp)
                bad = chain.wait_for(lambda i, fb: fb.status == dm.STATUS_ENABLED, errs,
                                     self.hw_params["connect_timeout_s"], t1)
                if bad:
                    raise DriverError(f"{self.where}: clear_fault could not re-enable {self._status_list(bad)}")
        self._reported.clear()

    def hw_close(self) -> None:
        try:
            if self.chain is not None:
                if self.phase != "off":
                    self.hw_disable()
                self.chain.close()
        finally:
            if self._log is not None:
                self._log.write({"type": "summary", "t_ns": timing.now_ns(), "loop": self.loop_stats(),
                                 "clamps": self.clamps, "rejected": self.rejected, "superseded": self.superseded,
                                 "watchdog_trips": self.watchdog_trips, "last_applied_seq": self.last_applied_seq})
                self._log.close()

    def on_event(self, text: str) -> None:
        if self._log is not None:
            self._log.write({"type": "event", "t_ns": timing.now_ns(), "text": text})

    # ------------------------------------------------------------------ public extras
    def temperatures_c(self) -> dict[str, tuple[int, int]]:
        """``{motor name: (MOSFET degC, rotor degC)}`` from the newest feedback."""
        return {m.name: (r.fb.t_mos_c, r.fb.t_rotor_c) for m, r in zip(self.chain_cfg, self.chain.readings())}

    def flush_log(self) -> None:
        if self._log is not None:
            self._log.flush()

    # ------------------------------------------------------------------ internals
    def _send(self, target_rad: np.ndarray, vel_rad_s: np.ndarray, kp: np.ndarray) -> None:
        cmds = [dm.nearest_code_command(float(p), float(v), float(a), float(b), 0.0, mt)
                for p, v, a, b, mt in zip(target_rad, vel_rad_s, kp, self.kd, self.chain.types)]
        self.chain.send_mit(cmds)
        self._hold_motor_rad, self._t_sent_s = np.asarray(target_rad, dtype=float), timing.wall_monotonic_s()

    def _send_hold(self, kp: np.ndarray) -> None:
        self._send(self._hold_motor_rad, np.zeros(len(self.chain_cfg)), kp)

    def _check(self, readings, now: float) -> None:
        """Latch a fault for a silent motor, a firmware error status or over-temperature."""
        hp = self.hw_params
        if self.chain.rx_error:
            self._fault("rx", f"{self.where}: {self.chain.rx_error}")
        for i, r in enumerate(readings):
            what = self.chain.label(i)
            if r.t_unanswered_s is not None and now - r.t_unanswered_s > hp["feedback_timeout_s"]:
                self._fault(f"stale{i}", f"{self.where}: {what} sent no feedback for "
                                         f"{(now - r.t_unanswered_s) * 1e3:.0f} ms (timeout "
                                         f"{hp['feedback_timeout_s'] * 1e3:.0f} ms); check its power and cable")
            st = r.fb.status
            if (self.phase == "on" and st != dm.STATUS_ENABLED) or st not in (dm.STATUS_DISABLED, dm.STATUS_ENABLED):
                if self.phase in ("on", "off"):
                    self._fault(f"status{i}", f"{self.where}: {what} reports {r.fb.status_text}"
                                              f"{' while it should be enabled' if self.phase == 'on' else ''}")
            t_max = max(r.fb.t_mos_c, r.fb.t_rotor_c)
            if t_max >= hp["temp_limit_c"]:
                self._fault(f"temp{i}", f"{self.where}: {what} over temperature: MOSFET {r.fb.t_mos_c} degC, rotor "
                                        f"{r.fb.t_rotor_c} degC (limit {hp['temp_limit_c']} degC)")
            elif t_max >= hp["temp_warn_c"] and now - self._t_warned.get(i, -1e9) > 10.0:
                self._t_warned[i] = now
                log.warning("%s: %s is hot: MOSFET %d degC, rotor %d degC (warning at %s, fault at %s degC)",
                            self.where, what, r.fb.t_mos_c, r.fb.t_rotor_c, hp["temp_warn_c"], hp["temp_limit_c"])

    def _fault(self, key: str, text: str) -> None:
        if key not in self._reported:  # once per cause until clear_fault/enable
            self._reported.add(key)
            self.report_fault(text)

    def _status_list(self, idx) -> str:
        r = self.chain.readings()
        return ", ".join(f"{self.chain.label(i)} (status {r[i].fb.status_text if r[i].fb else 'none'})" for i in idx)

    def _gripper_width(self, p_motor_rad: float) -> float:
        hp, w = self.hw_params, self.robot.gripper.open_width_m
        frac = (p_motor_rad - hp["gripper_closed_rad"]) / hp["gripper_stroke_rad"]
        return float(np.clip(frac, 0.0, 1.0) * w)

    def _gripper_motor_rad(self, width_m: float, prev_rad: float) -> float:
        """Width -> motor target, moving at most the gripper's max speed per period."""
        hp, g = self.hw_params, self.robot.gripper
        goal = hp["gripper_closed_rad"] + width_m / g.open_width_m * hp["gripper_stroke_rad"]
        step = g.max_speed_m_s / g.open_width_m * hp["gripper_stroke_rad"] * self.period_s
        return float(prev_rad + np.clip(goal - prev_rad, -step, step))

    def _open_log(self) -> None:
        r = self.robot
        self._log = JsonlWriter(self.log_path)
        self._log.write({"type": "header", "arm": self.arm, "robot": r.name, "driver_kind": self.kind,
                         "joint_names": r.joint_names, "period_s": self.period_s,
                         "q_min_rad": _floats(self.q_min_rad), "q_max_rad": _floats(self.q_max_rad),
                         "v_max_rad_s": _floats(self.v_max_rad_s), "a_max_rad_s2": _floats(self.a_max_rad_s2),
                         "t0_ns": timing.now_ns(), "channel": self.hw_params["channel"]})

    def _log_cmd(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        c, (q_meas, dq_meas, t_meas_ns) = self.cmd, self._last
        self._log.write({
            "type": "cmd", "t_ns": c.t_ns, "tick": c.tick, "seq": c.seq, "plan_id": c.plan_id, "src": c.source,
            "t_sp_ns": c.t_setpoint_ns, "q_cmd": _floats(q_rad), "dq_cmd": _floats(dq_rad_s),
            "ddq_cmd": _floats(ddq_rad_s2), "gripper_cmd": gripper_m, "t_meas_ns": t_meas_ns,
            "q_meas": _floats(q_meas), "dq_meas": _floats(dq_meas), "gripper_meas": None, "mode": self.mode,
            "clamped": c.clamped})


# ---------------------------------------------------------------------- process entry
DEFAULT_RT_PRIORITY = 40  # as the simulator: the CAN loop stands in for an RT controller


def _parser() -> argparse.ArgumentParser:
    ap = process_parser("yam_arm", __doc__.split("\n\n")[0])
    ap.add_argument("--interface", help="python-can interface (default socketcan; udp_multicast for the fake)")
    ap.add_argument("--channel", help="CAN channel (default can0; udp_multicast: group address)")
    ap.add_argument("--udp-port", type=int, help="udp_multicast port (simulated motors)")
    ap.add_argument("--log", type=Path, help="JSONL log of applied commands (drivers.sim_log layout)")
    ap.add_argument("--feedback-timeout-s", type=float,
                    help="a motor request unanswered this long latches a fault (default 0.05 s; the simulated "
                         "bus in another process on a loaded host needs ~0.25)")
    ap.add_argument("--rt-priority", type=int, help=f"SCHED_FIFO priority of the servo thread (default "
                                                    f"{DEFAULT_RT_PRIORITY}; 0: off)")
    return ap


def build(args: argparse.Namespace) -> YamArmDriver:
    robot, bus = robot_and_bus(args)
    rt = args.rt_priority if args.rt_priority is not None else DEFAULT_RT_PRIORITY
    params = {**contract_params(args), "realtime_priority": rt, "interface": args.interface,
              "channel": args.channel, "udp_port": args.udp_port, "feedback_timeout_s": args.feedback_timeout_s}
    return YamArmDriver(robot, args.arm, bus, {k: v for k, v in params.items() if v is not None}, log_path=args.log)


def main(argv: list[str] | None = None) -> int:
    return run_process("yam_arm", _parser().parse_args(argv), build)


if __name__ == "__main__":
    sys.exit(main())
