"""Flexiv Rizon 4 driver on the Flexiv RDK (``flexivrdk`` 1.9 / 2.0; facts/drivers.md §1).

NRT joint-position streaming: every tick of the contract loop (the robot file's
``native_rate_hz``, at most 100 Hz, the RDK's NRT limit) sends ``SendJointPosition`` with the
checked command (q, dq as the target velocity) and the robot config's velocity/acceleration
limits as the bounds of the robot's own online motion generator.

Sequence: ``hw_connect`` connects by serial number (param ``robot_sn``), checks DoF and that
the config's limits lie inside the robot's software limits, enables the gripper, and clears a
fault if one is present (reported, not fatal, if it does not clear). ``hw_enable`` runs
``Enable``, waits for ``operational()`` (``enable_timeout_s``) and switches to
``NRT_JOINT_POSITION``. Every read checks connection, e-stop, fault, operational state, mode
and state freshness and reports the first problem with ``report_fault``; the robot has then
stopped itself, so nothing more is sent until ``clear_fault`` (which clears the robot's fault
and re-enables it, holding where it stopped). A watchdog thread calls ``Stop`` when no command
reached a moving robot for ``stall_stop_s`` (a stalled loop must not leave it running on its
last target velocity). ``Stop`` also ends every disable and exit.

    python -m drivers.flexiv_arm --rig flexiv_rizon4_yam --arm manip --serial Rizon4-123456 \
        [--gripper-name Flexiv-GN01] [--auto-enable] [--exit-when-parent-dies]
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from typing import Any

import numpy as np

from agrt import timing
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import DriverError
from drivers.base import Command, DriverBase
from drivers.servo import contract_params, process_parser, robot_and_bus, run_process
from drivers.flexiv_rdk import RdkLink, check_supported, load_rdk
from drivers.registry import register

log = logging.getLogger("drivers.flexiv_arm")
NRT_MAX_RATE_HZ = 100.0  # the RDK examples accept 1..100 Hz for NRT joint position
LIMIT_TOL = 1e-6


@register("flexiv")
class FlexivArmDriver(DriverBase):
    """Flexiv arm (7 joints) through ``flexivrdk``; the SDK is imported in ``hw_connect``."""

    HW_PARAMS = {"robot_sn": None, "network_interface_whitelist": [], "gripper_name": None,
                 "gripper_force_n": 20.0, "enable_timeout_s": 10.0, "clear_fault_timeout_s": 30,
                 "stall_stop_s": 0.1, "state_timeout_s": 0.1}

    def __init__(self, robot: RobotConfig, arm: str, bus: BusConfig, params: dict[str, Any] | None = None):
        super().__init__(robot, arm, bus, params)
        hp, where = self.hw_params, f"flexiv driver '{arm}' ({robot.name})"
        if not 1.0 <= robot.native_rate_hz <= NRT_MAX_RATE_HZ:
            raise DriverError(f"{where}: native_rate_hz = {robot.native_rate_hz}; NRT joint position "
                              f"streaming allows 1..{NRT_MAX_RATE_HZ:.0f} Hz")
        if not isinstance(hp["robot_sn"], str) or not hp["robot_sn"]:
            raise DriverError(f"{where}: param 'robot_sn' (the robot's serial number, e.g. Rizon4-123456) is "
                              "required: driver.params.robot_sn or --serial")
        if self.has_gripper and not hp["gripper_name"]:
            raise DriverError(f"{where}: param 'gripper_name' is required for gripper kind "
                              f"'{robot.gripper.kind}' (the name in Elements -> Settings -> Device)")
        for k, lo, hi in (("gripper_force_n", 0.1, 500.0), ("enable_timeout_s", 0.1, 120.0),
                          ("clear_fault_timeout_s", 1, 60), ("stall_stop_s", 0.02, 1.0),
                          ("state_timeout_s", 0.02, 1.0)):
            v = hp[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise DriverError(f"{where}: param '{k}' = {v!r} outside [{lo}, {hi}]")
        self.serial = hp["robot_sn"]
        self._link: RdkLink | None = None
        self._streaming = False  # robot enabled by us, in NRT_JOINT_POSITION, not stopped since
        self._want_enabled = False
        self._last_send = (timing.wall_monotonic_s(), False)  # (monotonic s, target velocity non-zero)
        self._grip_sent: float | None = None
        self._grip_range = (0.0, robot.gripper.open_width_m)
        self._stamp: tuple[tuple | None, float] = (None, timing.wall_monotonic_s())
        self._wd_stop = threading.Event()
        self._wd_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ hooks
    def hw_connect(self) -> None:
        rdk = load_rdk()
        check_supported(rdk, self.serial)
        if rdk.is_fake:
            log.warning("*** flexiv driver '%s' runs on the FAKE flexivrdk %s (%s): no real robot ***",
                        self.arm, rdk.version, rdk.mod.__file__)
        self._link = link = RdkLink(rdk, self.serial, list(self.hw_params["network_interface_whitelist"]))
        log.info("flexiv driver '%s': connected to %s with flexivrdk %s", self.arm, self.serial, rdk.version)
        self._check_limits(link.limits())
        if self.has_gripper:
            name = self.hw_params["gripper_name"]
            try:
                self._grip_range = link.gripper_enable(name)
            except RuntimeError as e:
                raise DriverError(f"flexiv driver: gripper '{name}' on robot '{self.serial}': {e}") from None
        self._clear_fault_at_connect()
        self._wd_thread = threading.Thread(target=self._stall_watch, name=f"{self.arm}-stall", daemon=True)
        self._wd_thread.start()

    def hw_read(self):
        q, dq, tau, stamp = self._link.states()
        now = timing.wall_monotonic_s()
        if stamp != self._stamp[0]:
            self._stamp = (stamp, now)
        reason = self._hw_fault_reason()
        if not reason and now - self._stamp[1] > self.hw_params["state_timeout_s"]:
            reason = (f"robot '{self.serial}' states not updated for {(now - self._stamp[1]) * 1e3:.0f} ms "
                      f"(limit {self.hw_params['state_timeout_s'] * 1e3:.0f} ms)")
        if reason:
            self._streaming = False  # the robot stopped itself (or is not ours): send nothing more
            self.report_fault(reason)
        grip = self._link.gripper_width() if self.has_gripper else None
        return q, dq, tau, grip

    def hw_write(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        if not self._streaming:
            return  # hardware fault/e-stop/stall: already reported, the robot holds by itself
        try:
            self._link.send(q_rad, dq_rad_s, self.v_max_rad_s, self.a_max_rad_s2)
        except Exception:
            reason = self._hw_fault_reason()
            if reason:  # the readable cause rather than the SDK's refusal
                self._streaming = False
                self.report_fault(reason)
            raise
        self._last_send = (timing.wall_monotonic_s(), bool(np.any(dq_rad_s)))
        if gripper_m is not None and (self._grip_sent is None or abs(gripper_m - self._grip_sent) > 1e-4):
            width = float(np.clip(gripper_m, *self._grip_range))
            self._link.gripper_move(width, self.robot.gripper.max_speed_m_s, self.hw_params["gripper_force_n"])
            self._grip_sent = gripper_m

    def hw_enable(self) -> None:
        link, r = self._link, self._link.robot
        try:
            link.enable()
        except RuntimeError as e:
            raise DriverError(f"Enable on robot '{self.serial}' failed: {e} (status {link.status_name()})") from None
        timeout_s = float(self.hw_params["enable_timeout_s"])
        deadline = timing.wall_monotonic_s() + timeout_s
        while not r.operational():
            if timing.wall_monotonic_s() > deadline:
                raise DriverError(f"robot '{self.serial}' not operational {timeout_s:.1f} s after Enable (status "
                                  f"{link.status_name()}); it needs the e-stop released, no fault, brakes "
                                  "released and Auto (Remote) mode")
            timing.wall_sleep_s(0.01)
        r.SwitchMode(link.NRT_JOINT_POSITION)
        self._grip_sent = None
        self._last_send = (timing.wall_monotonic_s(), False)
        self._streaming = self._want_enabled = True

    def hw_disable(self) -> None:
        self._want_enabled = False
        self._stop_robot("disable")

    def hw_clear_fault(self) -> None:
        link, r = self._link, self._link.robot
        if not r.estop_released():
            raise DriverError(f"e-stop on robot '{self.serial}' is still engaged; release it, then clear_fault")
        if r.fault():
            t = int(self.hw_params["clear_fault_timeout_s"])
            if not r.ClearFault(t):
                raise DriverError(f"fault on robot '{self.serial}' not cleared within {t} s (status "
                                  f"{link.status_name()}); a critical fault may need a restart of the robot")
            log.info("flexiv driver '%s': robot fault cleared", self.arm)
        self._stamp = (None, timing.wall_monotonic_s())
        if self._want_enabled and not (self._streaming and r.operational() and r.mode() == link.NRT_JOINT_POSITION):
            self._streaming = False
            self.hw_enable()
            q = link.states()[0]
            z = np.zeros(self.dof)
            with self._lock:  # as DriverBase's enable: hold where the robot stopped, not where the ramp ended
                self._ramp.cancel()
                self.cmd = Command(np.clip(q, self.q_min_rad, self.q_max_rad), z, z, self.cmd.gripper_m,
                                   tick=self.loop.tick)

    def hw_close(self) -> None:
        self._wd_stop.set()
        if self._wd_thread is not None:
            self._wd_thread.join(1.0)
        if self._link is not None:
            if self._streaming:
                self._stop_robot("exit")
            self._link = None

    # ------------------------------------------------------------------ checks
    def _check_limits(self, lim: dict) -> None:
        """DoF and config limits inside the robot's software limits (else the robot faults first)."""
        if lim["DoF"] != self.dof:
            raise DriverError(f"flexiv driver: robot '{self.serial}' has {lim['DoF']} joints; robot config "
                              f"'{self.robot.name}' has {self.dof}")
        names = self.robot.joint_names
        for j in range(self.dof):
            if (self.q_min_rad[j] < lim["q_min"][j] - LIMIT_TOL or self.q_max_rad[j] > lim["q_max"][j] + LIMIT_TOL
                    or self.v_max_rad_s[j] > lim["dq_max"][j] + LIMIT_TOL):
                raise DriverError(
                    f"flexiv driver: joint '{names[j]}' of config '{self.robot.name}' allows "
                    f"[{self.q_min_rad[j]:.4f}, {self.q_max_rad[j]:.4f}] rad at {self.v_max_rad_s[j]:.3f} rad/s; "
                    f"robot '{self.serial}' allows only [{lim['q_min'][j]:.4f}, {lim['q_max'][j]:.4f}] rad at "
                    f"{lim['dq_max'][j]:.3f} rad/s: tighten the config")

    def _clear_fault_at_connect(self) -> None:
        r = self._link.robot
        if not r.estop_released() or not r.fault():
            return  # an engaged e-stop is reported by the first read
        t = int(self.hw_params["clear_fault_timeout_s"])
        log.warning("flexiv driver '%s': robot '%s' in fault (%s) at connect; clearing", self.arm, self.serial,
                    self._link.status_name())
        if r.ClearFault(t):
            log.info("flexiv driver '%s': fault cleared", self.arm)
        else:
            self.report_fault(f"robot '{self.serial}' was in fault at connect and ClearFault did not clear it "
                              f"within {t} s (status {self._link.status_name()}); fix the cause, then clear_fault")

    def _hw_fault_reason(self) -> str:
        """Why the robot cannot (or may no longer) be commanded; "" when it can."""
        link, r = self._link, self._link.robot
        if not r.connected():
            return f"lost the connection to robot '{self.serial}'"
        if not r.estop_released():
            return f"e-stop engaged on robot '{self.serial}' (status {link.status_name()}); release it, then clear_fault"
        if r.fault():
            return f"robot '{self.serial}' reports a fault (status {link.status_name()}); clear_fault to retry"
        if self._streaming and not r.operational():
            return f"robot '{self.serial}' is no longer operational (status {link.status_name()})"
        if self._streaming and r.mode() != link.NRT_JOINT_POSITION:
            return (f"robot '{self.serial}' left NRT_JOINT_POSITION (now {link.mode_name()}): another client "
                    "or the pendant took over")
        return ""

    def _stall_watch(self) -> None:
        while not self._wd_stop.wait(0.01):
            t_sent, moving = self._last_send
            age_s = timing.wall_monotonic_s() - t_sent
            if self._streaming and moving and age_s > self.hw_params["stall_stop_s"]:
                self._streaming = False
                self.report_fault(f"no command reached robot '{self.serial}' for {age_s * 1e3:.0f} ms while it "
                                  f"moved (limit {self.hw_params['stall_stop_s'] * 1e3:.0f} ms): loop or link "
                                  "stalled; robot stopped with Stop()")
                self._stop_robot("stall")

    def _stop_robot(self, why: str) -> None:
        self._streaming = False
        try:
            self._link.robot.Stop()  # blocks until at rest, then IDLE
        except Exception as e:  # a lost link: nothing more can be sent anyway
            log.error("flexiv driver '%s': Stop (%s) failed: %s: %s", self.arm, why, type(e).__name__, e)


def _parser() -> argparse.ArgumentParser:
    ap = process_parser("flexiv_arm", __doc__.split("\n\n")[0])
    ap.add_argument("--serial", help="robot serial number, e.g. Rizon4-123456 (else driver.params.robot_sn)")
    ap.add_argument("--gripper-name", help="gripper name as in Elements (else driver.params.gripper_name)")
    ap.add_argument("--stall-stop-s", type=float,
                    help="no command sent this long while moving: Stop() and fault (default 0.1 s; the fake "
                         "on a loaded host needs ~0.3)")
    ap.add_argument("--rt-priority", type=int, help="SCHED_FIFO priority of the servo thread (0: off)")
    return ap


def build(args: argparse.Namespace) -> FlexivArmDriver:
    robot, bus = robot_and_bus(args)
    params = {"robot_sn": args.serial, "gripper_name": args.gripper_name,
              **contract_params(args), "realtime_priority": args.rt_priority,
              "stall_stop_s": args.stall_stop_s}
    return FlexivArmDriver(robot, args.arm, bus, {k: v for k, v in params.items() if v is not None})


def main(argv: list[str] | None = None) -> int:
    return run_process("flexiv_arm", _parser().parse_args(argv), build)


if __name__ == "__main__":
    sys.exit(main())
