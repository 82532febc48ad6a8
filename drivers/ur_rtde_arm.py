"""UR arm driver on the real ur_rtde 1.6.5 clients (DESIGN §5, facts/drivers.md §2).

The DriverBase loop ticks at the robot's native rate (500 Hz e-Series, 125 Hz CB3); every
enabled tick streams one ``servoJ(q, 0, 0, dt, lookahead_time_s, gain)`` — the base's own
clock paces it, so ``initPeriod``/``waitPeriod`` are not used (they would sleep twice). Holds
are servoJ at the held position (the UR keeps servoing to it). Measurement comes from an
``RTDEReceiveInterface`` on the same frequency: actual q, qd and joint currents (A) as effort.

Fail closed: a safety mode other than NORMAL/REDUCED, a robot mode other than RUNNING, the
control script not PLAYING while it should run, or RTDE data older than ``stale_data_s``
latches a fault naming the cause; from then no servoJ is sent until ``clear_fault``, which
unlocks a protective stop through the dashboard (the UR refuses during its first 5 s),
re-uploads the script and re-anchors the held command on the measured position. An e-stop
must be released on the robot first. ``disable`` and close send servoStop + stopScript.

    python -m drivers.ur_rtde_arm --rig ur5_yam --arm manip --host 192.168.1.10 [--auto-enable]
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import threading
from collections import deque
from typing import Any

import numpy as np

from agrt import timing
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import DriverError
from drivers.base import Command, DriverBase
from drivers.servo import contract_params, process_parser, robot_and_bus, run_process
from drivers.registry import register
from drivers.robotiq_socket import RobotiqSocket

log = logging.getLogger("drivers.ur_rtde_arm")
RTDE_PORT, DASHBOARD_PORT = 30004, 29999  # fixed in ur_rtde 1.6.5
RX_VARIABLES = ["timestamp", "actual_q", "actual_qd", "actual_current", "robot_mode", "safety_mode",
                "safety_status_bits", "runtime_state"]
SAFETY = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
          6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
          10: "VALIDATE_JOINT_ID", 11: "UNDEFINED", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
          13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
ROBOT = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF", 4: "POWER_ON",
         5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
RUNTIME = {0: "STOPPING", 1: "STOPPED", 2: "PLAYING", 3: "PAUSING", 4: "PAUSED", 5: "RESUMING"}
ESTOP_MODES, PROTECTIVE_STOP, RUNNING, PLAYING = (6, 7), 3, 7, 2
RANGES = {"lookahead_time_s": (0.03, 0.2), "gain": (100, 2000), "connect_timeout_s": (0.05, 30.0),
          "stale_data_s": (0.004, 1.0), "gripper_poll_s": (0.002, 0.5)}


def _mode_text(table: dict, n: int) -> str:
    return f"{table.get(n, 'unknown')} ({n})"


@register("ur_rtde")
class URRtdeDriver(DriverBase):
    """UR5/UR e-Series (or CB3 at 125 Hz) over RTDE; Robotiq 2F-85 over the URCap socket."""

    HW_PARAMS = {"host": None, "frequency_hz": None, "lookahead_time_s": 0.1, "gain": 300,
                 "connect_timeout_s": 2.0, "stale_data_s": 0.05, "gripper_port": 63352,
                 "gripper_speed": 255, "gripper_force": 150, "gripper_poll_s": 0.01}

    def __init__(self, robot: RobotConfig, arm: str, bus: BusConfig, params: dict[str, Any] | None = None):
        super().__init__(robot, arm, bus, params)
        hp = self.hw_params
        self.where = where = f"ur_rtde driver '{arm}' ({robot.name})"
        if not isinstance(hp["host"], str) or not hp["host"]:
            raise DriverError(f"{where}: param 'host' (controller address) is required, got {hp['host']!r}")
        for k, (lo, hi) in RANGES.items():
            v = hp[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise DriverError(f"{where}: param '{k}' = {v!r} outside [{lo}, {hi}]")
        f = hp["frequency_hz"]
        if f is not None and f != robot.native_rate_hz:
            raise DriverError(f"{where}: param 'frequency_hz' = {f!r} differs from native_rate_hz "
                              f"{robot.native_rate_hz} (the loop rate); allowed: 125 (CB3) or 500 (e-Series), "
                              "equal to native_rate_hz")
        self.host, self.frequency_hz = hp["host"], float(robot.native_rate_hz)
        if self.dof != 6:
            raise DriverError(f"{where}: a UR arm has 6 joints, robot '{robot.name}' has {self.dof}")
        self._rx = self._ctl = self._dash = self._gripper = None
        self._io = threading.Lock()  # one thread at a time in the control interface
        self._script_expected = False
        self._hw_fault: str | None = None
        self._rx_stamp, self._t_stamp = -1.0, timing.wall_monotonic_s()
        self._t_read = self._t_stamp
        self.sent: deque = deque(maxlen=200_000)  # (monotonic s, Command, mode, gripper_meas) per servoJ sent

    # ------------------------------------------------------------------ connect
    def _probe(self, port: int, what: str) -> None:
        t = float(self.hw_params["connect_timeout_s"])
        try:
            socket.create_connection((self.host, port), timeout=t).close()
        except OSError as e:
            raise DriverError(f"{self.where}: cannot reach the UR {what} at {self.host}:{port} within {t} s "
                              f"({e}); check the address, the network and that the controller is on") from None

    def hw_connect(self) -> None:
        import dashboard_client
        import rtde_control
        import rtde_receive

        # ur_rtde blocks (holding the GIL) on an unreachable address: probe with a timeout first.
        self._probe(DASHBOARD_PORT, "dashboard server")
        self._probe(RTDE_PORT, "RTDE interface")
        try:
            self._rx = rtde_receive.RTDEReceiveInterface(self.host, self.frequency_hz, RX_VARIABLES)
            self._check_start_conditions()
            self._dash = dashboard_client.DashboardClient(self.host)
            self._dash.connect(int(self.hw_params["connect_timeout_s"] * 1000))
            self._stop_leftover_script()
            self._ctl = rtde_control.RTDEControlInterface(self.host, self.frequency_hz)
            self._script_expected = True  # the constructor uploaded the control script and saw it run
            if self.has_gripper:
                hp = self.hw_params
                self._gripper = RobotiqSocket(self.host, int(hp["gripper_port"]), float(hp["connect_timeout_s"]),
                                              float(hp["gripper_poll_s"]), hp["gripper_speed"], hp["gripper_force"])
                self._gripper.start()
        except Exception as e:
            self._disconnect_all()
            if isinstance(e, DriverError):
                raise
            raise DriverError(f"{self.where}: connecting to the UR at {self.host} failed: "
                              f"{type(e).__name__}: {e}") from None

    def _stop_leftover_script(self, timeout_s: float = 2.0) -> None:
        """A driver that died (SIGKILL, crash) leaves its control script PLAYING, holding the arm.
        ur_rtde's constructor would kill it with stopScript and a dashboard ``stop`` back to back
        and throw when the script already ended in between (the controller then answers "Failed
        to execute: stop"); so end it here through the dashboard and wait until it is STOPPED."""
        if self._rx.getRuntimeState() != PLAYING:
            return
        log.warning("%s: a control script is still running on %s (a previous driver died?); stopping it",
                    self.where, self.host)
        try:
            self._dash.stop()
        except RuntimeError as e:  # it ended by itself meanwhile: fine, checked below
            log.info("%s: dashboard stop: %s", self.where, e)
        self._wait(lambda: self._rx.getRuntimeState() != PLAYING, timeout_s,
                   f"{self.where}: the leftover control script on {self.host} did not stop within {timeout_s} s "
                   "(dashboard 'stop'); stop the program on the pendant")

    def _check_start_conditions(self) -> None:
        rx = self._rx
        robot, safety = rx.getRobotMode(), rx.getSafetyMode()
        if safety not in (1, 2):
            hint = ("release the e-stop and reset on the pendant" if safety in ESTOP_MODES
                    else "clear it on the pendant or the dashboard ('unlock protective stop')")
            raise DriverError(f"{self.where}: UR at {self.host} is in safety mode {_mode_text(SAFETY, safety)} "
                              f"at start; nothing was commanded. Allowed: NORMAL or REDUCED; {hint}")
        if robot != RUNNING:
            raise DriverError(f"{self.where}: UR at {self.host} is in robot mode {_mode_text(ROBOT, robot)} at "
                              "start; nothing was commanded. Allowed: RUNNING (power on and release the brakes)")

    # ------------------------------------------------------------------ hooks
    def hw_read(self):
        rx = self._rx
        runtime = rx.getRuntimeState()  # before safety: a stop is then reported as its cause
        safety, robot = rx.getSafetyMode(), rx.getRobotMode()
        q, dq, cur = rx.getActualQ(), rx.getActualQd(), rx.getActualCurrent()
        stamp = rx.getTimestamp()
        t = timing.wall_monotonic_s()
        # A stall of this process (not of the link) must not read as stale data: after a gap
        # in our own reads, the data gets a fresh allowance.
        if stamp != self._rx_stamp or t - self._t_read > 0.5 * self.hw_params["stale_data_s"]:
            self._rx_stamp, self._t_stamp = stamp, t
        self._t_read = t
        if self._hw_fault is None:
            why = self._hardware_fault(runtime, safety, robot, t - self._t_stamp)
            if why:
                self._hw_fault = why
                self.report_fault(why)
        grip = None
        if self._gripper is not None:
            if self._gripper.error and self._hw_fault is None:
                self._hw_fault = self._gripper.error
                self.report_fault(self._gripper.error)
            grip = self._gripper.width_m
        return np.asarray(q, float), np.asarray(dq, float), np.asarray(cur, float), grip

    def _hardware_fault(self, runtime: int, safety: int, robot: int, age_s: float) -> str:
        at = f"UR at {self.host}"
        if safety not in (1, 2):
            todo = ("release the e-stop on the robot, then clear_fault" if safety in ESTOP_MODES
                    else "clear_fault unlocks a protective stop (the UR allows it 5 s after it happened)")
            return f"{at}: safety mode {_mode_text(SAFETY, safety)}; motion stopped by the controller; {todo}"
        if robot != RUNNING:
            return f"{at}: robot mode {_mode_text(ROBOT, robot)} (RUNNING required); power and brakes off?"
        if self._script_expected and runtime != PLAYING:
            return (f"{at}: control script not running (runtime state {_mode_text(RUNTIME, runtime)}): stopped on "
                    "the pendant/dashboard or by the controller; clear_fault re-uploads it")
        if age_s > self.hw_params["stale_data_s"] or not self._rx.isConnected():
            return (f"{at}: no new RTDE data for {age_s * 1e3:.0f} ms (limit "
                    f"{self.hw_params['stale_data_s'] * 1e3:.0f} ms); connection lost?")
        return ""

    def hw_write(self, q_rad, dq_rad_s, ddq_rad_s2, gripper_m) -> None:
        if self._hw_fault is not None or not self._script_expected:
            return  # the controller stopped the arm; nothing to stream until clear_fault/enable
        hp = self.hw_params
        with self._io:
            ok = self._ctl.servoJ(q_rad.tolist(), 0.0, 0.0, self.period_s, hp["lookahead_time_s"], hp["gain"])
        if not ok:
            self._hw_fault = why = self._refusal_cause()
            self.report_fault(why)
            return
        self.sent.append((timing.wall_monotonic_s(), self.cmd, self.mode, self._meas[3]))
        if self._gripper is not None and gripper_m is not None:
            self._gripper.command_width(gripper_m)

    def _refusal_cause(self, wait_s: float = 0.006) -> str:
        """Why servoJ was refused: ur_rtde's control connection may see a stop a packet before
        our receive connection does, so give the latter up to ``wait_s`` (fault path only)."""
        deadline = timing.wall_monotonic_s() + wait_s
        while True:
            rx = self._rx
            why = self._hardware_fault(rx.getRuntimeState(), rx.getSafetyMode(), rx.getRobotMode(), 0.0)
            if why or timing.wall_monotonic_s() > deadline:
                return why or f"UR at {self.host}: servoJ refused (control script not ready for commands)"
            timing.wall_sleep_s(0.001)

    def hw_enable(self) -> None:
        self._ensure_script()
        if self._gripper is not None:
            self._gripper.activate()

    def _ensure_script(self, timeout_s: float = 3.0) -> None:
        with self._io:
            if not self._ctl.isProgramRunning():
                self._ctl.reuploadScript()
        deadline = timing.wall_monotonic_s() + timeout_s
        while not (self._ctl.isProgramRunning() and self._rx.getRuntimeState() == PLAYING):
            if timing.wall_monotonic_s() > deadline:
                raise DriverError(f"{self.where}: the UR at {self.host} did not run the control script within "
                                  f"{timeout_s} s (robot mode {_mode_text(ROBOT, self._rx.getRobotMode())}, "
                                  f"safety mode {_mode_text(SAFETY, self._rx.getSafetyMode())})")
            timing.wall_sleep_s(0.005)
        self._script_expected = True

    def hw_disable(self) -> None:
        self._stop_script()

    def _stop_script(self) -> None:
        self._script_expected = False  # first: the loop must not read the stop as a fault
        with self._io:
            if self._ctl is not None and self._ctl.isProgramRunning():
                self._ctl.servoStop()
                self._ctl.stopScript()

    def hw_clear_fault(self) -> None:
        rx, at = self._rx, f"UR at {self.host}"
        safety = rx.getSafetyMode()
        if safety in ESTOP_MODES:
            raise DriverError(f"{at}: still in {_mode_text(SAFETY, safety)}; release the e-stop on the robot first")
        if safety == PROTECTIVE_STOP:
            try:  # raises with the dashboard's answer when refused (e.g. within 5 s of the stop)
                self._dash.unlockProtectiveStop()
                self._dash.closeSafetyPopup()
            except RuntimeError as e:
                raise DriverError(f"{at}: protective stop not unlocked: {e}") from None
            self._wait(lambda: rx.getSafetyMode() in (1, 2), 1.0, f"{at}: still protective-stopped after unlock")
        if rx.getSafetyMode() not in (1, 2) or rx.getRobotMode() != RUNNING:
            raise DriverError(f"{at}: cannot clear: safety mode {_mode_text(SAFETY, rx.getSafetyMode())}, robot mode "
                              f"{_mode_text(ROBOT, rx.getRobotMode())}; NORMAL and RUNNING required")
        if self._script_expected or self._enabled:
            self._ensure_script()
        q = np.asarray(rx.getActualQ(), float)
        with self._lock:  # the arm stopped where the controller stopped it: hold there, not at the old command
            z = np.zeros(self.dof)
            self.cmd = Command(np.clip(q, self.q_min_rad, self.q_max_rad), z, z, self._gripper_cmd, tick=self.loop.tick)
            self._ramp.cancel()
            self._hw_fault = None

    @staticmethod
    def _wait(pred, timeout_s: float, error: str) -> None:
        deadline = timing.wall_monotonic_s() + timeout_s
        while not pred():
            if timing.wall_monotonic_s() > deadline:
                raise DriverError(error)
            timing.wall_sleep_s(0.005)

    def hw_close(self) -> None:
        try:
            if self._script_expected:
                self._stop_script()
        except Exception as e:  # closing anyway; the controller's own servo timeout stops it
            log.error("%s: servoStop/stopScript on close failed: %s", self.where, e)
        finally:
            self._disconnect_all()

    def _disconnect_all(self) -> None:
        """Close every link; in parallel, since each ur_rtde disconnect sleeps ~0.5 s."""
        objs = [(n, getattr(self, n)) for n in ("_gripper", "_ctl", "_rx", "_dash") if getattr(self, n) is not None]
        self._gripper = self._ctl = self._rx = self._dash = None

        def close(name: str, obj) -> None:
            try:
                obj.close() if name == "_gripper" else obj.disconnect()
            except Exception as e:
                log.warning("%s: closing %s failed: %s", self.where, name[1:], e)

        threads = [threading.Thread(target=close, args=no, daemon=True) for no in objs]
        for t in threads:
            t.start()
        for t in threads:
            t.join(5.0)


def _parser() -> argparse.ArgumentParser:
    ap = process_parser("ur_rtde_arm", __doc__.split("\n\n")[0])
    ap.add_argument("--host", help="UR controller address (default: the robot file's driver.params.host)")
    ap.add_argument("--stale-data-s", type=float,
                    help="RTDE data older than this latches a fault (default 0.05 s; the Python fake on a "
                         "loaded host needs ~0.3)")
    ap.add_argument("--rt-priority", type=int, help="SCHED_FIFO priority of the servo thread (0: off)")
    return ap


def build(args: argparse.Namespace) -> URRtdeDriver:
    robot, bus = robot_and_bus(args)
    params = {"host": args.host, **contract_params(args),
              "realtime_priority": args.rt_priority,
              "stale_data_s": args.stale_data_s}
    return URRtdeDriver(robot, args.arm, bus, {k: v for k, v in params.items() if v is not None})


def main(argv: list[str] | None = None) -> int:
    return run_process("ur_rtde_arm", _parser().parse_args(argv), build)


if __name__ == "__main__":
    sys.exit(main())
