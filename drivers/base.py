"""Driver side of the arm contract (DESIGN §5): one base class, the hardware behind six hooks.

``DriverBase`` runs a fixed-rate servo loop in its own thread (sleep-then-spin, SCHED_FIFO
when asked and permitted) and does everything the contract needs that is not hardware:
setpoint intake and checks, defence-in-depth clamping, the fail-closed stop, modes, e-stop,
state publishing, the ``info``/``control`` queryables and the liveliness token.

Setpoint semantics (docs/protocol.md): a setpoint is the commanded state (q, dq, ddq) at
``t_ns``. Each tick samples the newest accepted setpoint at the tick's scheduled time,
``q + dq*tau + ddq*tau^2/2`` with ``tau = t_tick - t_ns``, so arrival jitter does not shake
the command. A setpoint is used only until its ``deadline_ns`` (wall clock) and at most
``extrapolate_max_s`` after ``t_ns``; then the driver decelerates within the acceleration and
jerk limits and holds. It never re-applies an expired setpoint.

Modes: ``disabled`` (applies nothing; the hardware holds), ``idle`` (enabled, holding, no
setpoint yet), ``tracking``, ``stopping`` (decelerating), ``holding`` (at rest after a stop),
``fault`` and ``estop`` (latched: decelerate, hold, reject setpoints until ``clear_fault``).

Threads: the loop thread drains the setpoint ring buffer and calls ``hw_read``/``hw_write``
every tick (``hw_write`` only while enabled); the control worker calls ``hw_enable``/
``hw_disable``/``hw_clear_fault`` concurrently with ``hw_read``; zenoh callback threads (e-stop,
queries) only touch the state under ``self._lock``.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
import ruckig
import zenoh

from agrt.bus.messages import ARM_MODES, ArmState, ControlReply, ControlRequest, DriverInfo, EStop, Setpoint
from agrt.bus.session import Bus
from agrt.clock import now_ns
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import DecodeError, DriverError

log = logging.getLogger(__name__)

EVENT_HOLD_S = 1.0  # a rejection/clamp message stays in ArmState.faults this long
MAX_EVENTS = 8
SETPOINT_RING = 16  # setpoints buffered between ticks (older ones are superseded anyway)
MAX_CATCHUP_TICKS = 1000  # a stop ramp advances by every tick of the schedule, also skipped ones


@dataclass(frozen=True)
class DriverParams:
    """Contract parameters (robot file ``driver.params`` or process flags); units in names."""

    setpoint_timeout_s: float = 0.1  # newest valid setpoint older than this: watchdog trip
    extrapolate_max_s: float = 0.03  # a setpoint is sampled at most this long after its t_ns
    state_rate_hz: float = 0.0  # 0: publish state at the native rate
    realtime_priority: int = 0  # SCHED_FIFO priority of the loop thread; 0: do not ask
    spin_s: float = 0.0003  # busy-wait before each tick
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


class RateLoop:
    """Fixed-rate ticks on absolute monotonic deadlines: ``time.sleep`` to ``spin_s`` before each
    deadline, then busy-wait (facts/apis.md §5). A tick more than one period late skips the
    missed ticks (counted in ``overruns``); tick indices stay on the original grid."""

    def __init__(self, rate_hz: float, spin_s: float = 3e-4, rt_priority: int = 0, n_stats: int = 8192):
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(spin_s * 1e9)
        self.rt_priority = rt_priority
        self.tick = -1
        self.overruns = 0
        self.realtime = "SCHED_OTHER (not requested)"
        self._t0_ns: int | None = None
        self._late_ns = np.zeros(n_stats, dtype=np.int64)  # ring of tick lateness
        self._n = 0

    def enter_realtime(self) -> str:
        """Ask for SCHED_FIFO for the calling thread; fall back to normal scheduling."""
        if self.rt_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                self.realtime = f"SCHED_FIFO {self.rt_priority}"
            except (OSError, AttributeError) as e:
                self.realtime = f"SCHED_OTHER (SCHED_FIFO {self.rt_priority} refused: {e})"
        return self.realtime

    def wait(self) -> int:
        """Block until the next deadline; return the tick index."""
        now = time.monotonic_ns()
        if self._t0_ns is None:
            self._t0_ns, self.tick = now, 0
            return 0
        self.tick += 1
        deadline = self._t0_ns + self.tick * self.period_ns
        if now > deadline + self.period_ns:
            missed = (now - deadline) // self.period_ns
            self.tick += missed
            self.overruns += missed
            deadline += missed * self.period_ns
        if deadline - self.spin_ns > now:
            time.sleep((deadline - self.spin_ns - now) / 1e9)
        while (now := time.monotonic_ns()) < deadline:
            pass
        self._late_ns[self._n % len(self._late_ns)] = now - deadline
        self._n += 1
        return self.tick

    def scheduled_wall_ns(self) -> int:
        """Scheduled time of the current tick in the bus time base (wall clock, ns)."""
        return self._t0_ns + self.tick * self.period_ns + (time.time_ns() - time.monotonic_ns())

    def stats(self) -> dict[str, Any]:
        late_us = self._late_ns[: min(self._n, len(self._late_ns))] / 1e3
        if late_us.size == 0:
            return {"ticks": 0, "overruns": self.overruns, "clock": self.realtime}
        p50, p99, p999 = np.percentile(late_us, [50, 99, 99.9])
        return {"ticks": self.tick + 1, "overruns": self.overruns, "clock": self.realtime,
                "late_p50_us": float(p50), "late_p99_us": float(p99), "late_p999_us": float(p999),
                "late_max_us": float(late_us.max()), "period_us": self.period_ns / 1e3}


class StopRamp:
    """Jerk-limited deceleration to zero velocity (ruckig velocity interface, phase-synchronised:
    the joints' velocities stay proportional, so the stop stays on the path's tangent), then rest.
    Falls back to a per-joint constant-deceleration ramp if ruckig refuses the input."""

    def __init__(self, dof: int, period_s: float, v_max, a_max, j_max):
        self.period_s = period_s
        self.a_max = np.asarray(a_max, dtype=float)
        self._otg = ruckig.Ruckig(dof, period_s)
        self._inp = inp = ruckig.InputParameter(dof)
        self._out = ruckig.OutputParameter(dof)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.synchronization = ruckig.Synchronization.Phase  # proportional profiles (Time if impossible)
        inp.max_velocity, inp.max_acceleration = list(v_max), list(a_max)
        inp.max_jerk = list(j_max)
        inp.target_velocity = inp.target_acceleration = [0.0] * dof
        self.active = False
        self._fallback = False
        self._state = (np.zeros(dof),) * 3

    def start(self, q, dq, ddq) -> None:
        ddq = np.clip(ddq, -self.a_max, self.a_max)
        self._inp.current_position, self._inp.current_velocity = list(q), list(dq)
        self._inp.current_acceleration = list(ddq)
        self._state = (np.array(q, dtype=float), np.array(dq, dtype=float), ddq)
        self.active, self._fallback = True, False

    def cancel(self) -> None:
        self.active = False

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(q, dq, ddq, done) one period later; after ``done`` the ramp is inactive."""
        if not self._fallback:
            try:
                res = self._otg.update(self._inp, self._out)
            except ruckig.RuckigError:  # invalid input raises instead of returning an error code
                res = ruckig.Result.Error
            if res in (ruckig.Result.Working, ruckig.Result.Finished):
                self._out.pass_to_input(self._inp)
                o = self._out
                q, dq, ddq = np.array(o.new_position), np.array(o.new_velocity), np.array(o.new_acceleration)
                return self._finish(q, dq, ddq, res == ruckig.Result.Finished)
            self._fallback = True
        q, dq, _ = self._state
        dv = np.clip(-dq, -self.a_max * self.period_s, self.a_max * self.period_s)
        dq1 = dq + dv
        return self._finish(q + 0.5 * (dq + dq1) * self.period_s, dq1, dv / self.period_s, not np.any(dq1))

    def _finish(self, q, dq, ddq, done: bool):
        if done:
            dq, ddq = np.zeros_like(dq), np.zeros_like(ddq)
            self.active = False
        self._state = (q, dq, ddq)
        return q, dq, ddq, done


class DriverBase(ABC):
    """Base of every arm driver. Subclasses implement the ``hw_*`` hooks, nothing else."""

    kind: ClassVar[str] = "abstract"  # set by drivers.registry.register
    HW_PARAMS: ClassVar[dict[str, Any]] = {}  # adapter params and defaults (driver.params)

    def __init__(self, robot: RobotConfig, arm: str, bus: BusConfig, params: dict[str, Any] | None = None):
        where = f"robot '{robot.name}' (arm '{arm}', driver '{self.kind}')"
        contract = {f.name for f in fields(DriverParams)}
        from_robot = {k: v for k, v in robot.driver.params.items()
                      if robot.driver.kind == self.kind or k in contract}  # adapter keys: own kind only
        merged = {**from_robot, **(params or {})}
        self.params, rest = DriverParams.split(merged, where)
        unknown = sorted(set(rest) - set(self.HW_PARAMS))
        if unknown:
            raise DriverError(f"{where}: unknown driver param(s) {unknown}; allowed: "
                              f"{sorted(contract | set(self.HW_PARAMS))}")
        self.hw_params = {**self.HW_PARAMS, **rest}
        self.robot, self.arm, self.bus_cfg = robot, arm, bus
        self.dof = robot.dof
        self.q_min_rad, self.q_max_rad = robot.q_min_rad, robot.q_max_rad
        self.v_max_rad_s, self.a_max_rad_s2 = robot.v_max_rad_s, robot.a_max_rad_s2
        self.has_gripper = robot.gripper.kind != "none"
        self.loop = RateLoop(robot.native_rate_hz, self.params.spin_s, self.params.realtime_priority)
        self.period_s = self.loop.period_ns / 1e9
        self._ramp = StopRamp(self.dof, self.period_s, self.v_max_rad_s, self.a_max_rad_s2, robot.j_max_rad_s3)
        rate = self.params.state_rate_hz or robot.native_rate_hz
        self._state_every = max(1, int(round(robot.native_rate_hz / rate)))
        self._lock = threading.Lock()
        self._init_state()
        self.bus: Bus | None = None
        self.stopped = threading.Event()  # set when the loop has ended (shutdown or close)
        self._shutdown = threading.Event()
        self._ctl_q: queue.Queue = queue.Queue()
        self.crashed: str | None = None  # why the loop died, if it did
        self._threads: list[threading.Thread] = []
        self._control_qbl = self._sp_sub = None
        self._closed = False

    def _init_state(self) -> None:
        z = np.zeros(self.dof)
        self._enabled = False
        self._latched: tuple[str, str] | None = None  # ("fault" | "estop", reason)
        self._motion = "idle"
        self._accepting = True
        self._pending: Setpoint | None = None
        self._active: Setpoint | None = None
        self._t_applied_s = 0.0  # monotonic time the active setpoint was accepted
        self._wd_armed = False
        self._last_rx_seq = -1
        self.last_applied_seq = -1
        self.clamps = self.rejected = self.watchdog_trips = self.superseded = 0
        self._events: dict[str, tuple[str, float]] = {}
        self._log_times: dict[str, float] = {}
        self._estop_engaged: dict[str, str] = {}
        self._meas: tuple = (z, z, z, None)
        self._gripper_cmd: float | None = None
        self.cmd = Command(z, z, z, None)
        self._state_seq = 0
        self._last_state_tick = -(10**9)

    # ------------------------------------------------------------------ hardware hooks
    @abstractmethod
    def hw_connect(self) -> None:
        """Open the hardware link. Raise DriverError with what/where on failure."""

    @abstractmethod
    def hw_read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float | None]:
        """(q_rad (n,), dq_rad_s (n,), effort (n,), gripper_m or None): the newest measurement."""

    @abstractmethod
    def hw_write(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, ddq_rad_s2: np.ndarray,
                 gripper_m: float | None) -> None:
        """Send one command (already checked and clamped). ``self.cmd`` holds its metadata."""

    @abstractmethod
    def hw_enable(self) -> None:
        """Power/servo on, holding the current position. May block (control worker thread)."""

    @abstractmethod
    def hw_disable(self) -> None:
        """Stop commanding and engage brakes/hold in the controller."""

    @abstractmethod
    def hw_close(self) -> None:
        """Release the hardware link; called once, last."""

    def hw_clear_fault(self) -> None:
        """Clear a hardware-side fault (e.g. a protective stop); default: nothing to clear."""

    def on_event(self, text: str) -> None:
        """Every rejection, clamp, fault and mode change, under the lock: keep it quick."""

    def report_fault(self, text: str) -> None:
        """For adapters (any thread): latch a fault with a human-readable reason."""
        with self._lock:
            self._latch("fault", text)

    # ------------------------------------------------------------------ public surface
    @property
    def mode(self) -> str:
        if self._latched is not None:
            return self._latched[0]
        return self._motion if self._enabled else "disabled"

    def info(self) -> DriverInfo:
        r = self.robot
        return DriverInfo(self.arm, r.name, self.kind, r.joint_names, self.q_min_rad, self.q_max_rad,
                          self.v_max_rad_s, self.a_max_rad_s2, float(r.native_rate_hz),
                          self.params.setpoint_timeout_s, list(ARM_MODES), self.has_gripper)

    def start(self) -> None:
        """Connect the hardware, open the bus, start the loop; returns once state flows."""
        self.hw_connect()
        meas = self._read_checked()
        self._meas = meas
        self.cmd = Command(meas[0].copy(), np.zeros(self.dof), np.zeros(self.dof), meas[3])
        self.bus = bus = Bus(self.bus_cfg, self.arm)
        k = bus.keys
        self._state_pub = bus.publisher(k.state(self.arm), realtime=True)
        # Setpoints wait in zenoh's own ring buffer and are drained by the loop thread: no Python
        # callback thread (which the OS may deschedule while it holds the GIL) on the RT path.
        ring = zenoh.handlers.RingChannel(SETPOINT_RING)
        self._sp_sub = bus.session.declare_subscriber(k.setpoint(self.arm), ring)
        bus.subscribe(k.estop, EStop, self._on_estop)
        info = self.info().encode()
        bus.queryable(k.info(self.arm), lambda _payload: info)
        self._control_qbl = bus.session.declare_queryable(
            k.control(self.arm), zenoh.handlers.Callback(self._on_control_query, indirect=False))
        for target, name in ((self._run, "loop"), (self._ctl_worker, "control")):
            t = threading.Thread(target=target, name=f"{self.arm}-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        deadline = time.monotonic() + 2.0
        while self._state_seq == 0 and time.monotonic() < deadline and not self.stopped.is_set():
            time.sleep(0.001)
        bus.alive_token(k.alive(self.arm))
        log.info("driver %s (%s, %s) up: %.0f Hz, %s", self.arm, self.kind, self.robot.name,
                 self.robot.native_rate_hz, self.loop.realtime)

    def close(self, stop_timeout_s: float = 5.0) -> None:
        """Decelerate if moving, end the loop, release hardware, close the bus (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            self._accepting = False
            self._begin_stop("driver closing")
        self._shutdown.set()
        if self._threads:
            self._threads[0].join(stop_timeout_s)
        self.stopped.set()
        self._ctl_q.put(None)
        for t in self._threads:
            t.join(2.0)
        self._threads = []
        try:
            if self._enabled:
                self._enabled = False
                self.hw_disable()
        finally:
            try:
                self.hw_close()
            finally:
                for ent in (self._control_qbl, self._sp_sub):
                    if ent is not None:
                        ent.undeclare()
                self._control_qbl = self._sp_sub = None
                if self.bus is not None:
                    self.bus.close()

    def loop_stats(self) -> dict[str, Any]:
        return self.loop.stats()

    # ------------------------------------------------------------------ intake and callbacks
    def _drain_setpoints(self) -> list[Setpoint | DecodeError]:
        """Everything that arrived since the last tick, decoded (outside the lock), in order."""
        out: list[Setpoint | DecodeError] = []
        while (sample := self._sp_sub.try_recv()) is not None:
            try:
                out.append(Setpoint.decode(sample.payload.to_bytes()))
            except DecodeError as e:
                out.append(e)
        return out

    def _intake(self, sp: Setpoint | DecodeError) -> None:
        """Checks that need no timing; the newest survivor becomes the pending setpoint."""
        if isinstance(sp, DecodeError):
            self._reject("malformed", f"malformed setpoint: {sp}")
        elif sp.arm != self.arm:
            self._reject("arm", f"setpoint for arm '{sp.arm}' arrived at driver '{self.arm}'")
        elif sp.q_rad.shape != (self.dof,):
            self._reject("dof", f"setpoint seq {sp.seq} has {sp.q_rad.shape[0]} joints; "
                                f"arm '{self.arm}' has {self.dof}")
        elif sp.seq <= self._last_rx_seq:
            self._reject("seq", f"setpoint seq {sp.seq} is not after seq {self._last_rx_seq} "
                                "(out of order or duplicate)")
        elif self._refusal():
            self._reject("mode", f"setpoint seq {sp.seq} ignored: {self._refusal()}")
        else:
            self.superseded += self._pending is not None
            self._pending, self._last_rx_seq = sp, sp.seq

    def _on_estop(self, msg: EStop) -> None:
        with self._lock:
            if msg.engaged:
                self._estop_engaged[msg.source] = msg.reason
                if self._latched is None or self._latched[0] != "estop":
                    self._latch("estop", f"estop: {msg.reason} from {msg.source}")
            elif self._estop_engaged.pop(msg.source, None) is not None:
                self._event("estop_release", f"e-stop released by {msg.source}; clear_fault to resume")

    def _on_control_query(self, query) -> None:
        self._ctl_q.put(query)  # replied by the control worker: hardware calls may block

    # ------------------------------------------------------------------ servo loop
    def _run(self) -> None:
        self.loop.enter_realtime()
        try:
            while True:
                tick = self.loop.wait()
                self._tick(tick)
                if self._shutdown.is_set() and not self._moving():
                    return
        except Exception as e:  # a bug here must stop the arm, visibly
            log.exception("driver %s loop crashed", self.arm)
            self.crashed = f"driver loop crashed: {type(e).__name__}: {e}"
            with self._lock:
                self._latch("fault", self.crashed)
        finally:
            self.stopped.set()

    def _tick(self, tick: int) -> None:
        t_meas_ns = now_ns()
        meas = self._read()
        arrived = self._drain_setpoints()
        t_sched_ns = self.loop.scheduled_wall_ns()
        with self._lock:
            if meas is not None:
                self._meas = meas
            for sp in arrived:
                self._intake(sp)
            cmd = self._step(tick, t_sched_ns) if self._enabled else self._idle_tick()
            state = None
            if tick - self._last_state_tick >= self._state_every:
                self._last_state_tick = tick
                state = self._state_msg(t_meas_ns)
        if cmd is not None:
            self._write(cmd)
        if state is not None:
            self._state_pub.put(state.encode())

    def _idle_tick(self) -> None:
        if self._pending is not None:  # accepted by an earlier tick, disabled since
            sp, self._pending = self._pending, None
            self._reject("mode", f"setpoint seq {sp.seq} ignored: {self._refusal()}")
        return None

    def _step(self, tick: int, t_sched_ns: int) -> Command:
        sp, self._pending = self._pending, None
        if sp is not None:
            self._consider(sp, tick, t_sched_ns)
        cmd = self._next_command(tick, t_sched_ns)
        self._watchdog()
        return cmd

    def _consider(self, sp: Setpoint, tick: int, t_sched_ns: int) -> None:
        """Accept ``sp`` as the active setpoint, or reject it (counted), or latch a fault."""
        why = self._refusal()
        if why:
            return self._reject("mode", f"setpoint seq {sp.seq} ignored: {why}")
        bad = self._limit_violation(sp.q_rad, f"setpoint seq {sp.seq}")
        if bad:  # an upstream bug whatever the timing
            return self._latch("fault", bad)
        late_ns = now_ns() - sp.deadline_ns
        if late_ns > 0:
            return self._reject("deadline", f"setpoint past deadline by {late_ns / 1e6:.1f} ms (seq {sp.seq})")
        tau_s = (t_sched_ns - sp.t_ns) / 1e9
        if abs(tau_s) > self.params.extrapolate_max_s:
            return self._reject("stale", f"setpoint seq {sp.seq}: t_ns is {tau_s * 1e3:+.1f} ms from the tick "
                                         f"(at most {self.params.extrapolate_max_s * 1e3:.0f} ms; clock skew?)")
        q, _, _ = self._sample(sp, t_sched_ns)
        jump = self._jump(q, tick, sp.seq)
        if jump:
            return self._reject("jump", jump)
        self._active, self._t_applied_s, self._wd_armed = sp, time.monotonic(), True
        self.last_applied_seq = sp.seq
        if sp.gripper_m is not None and self.has_gripper:
            self._gripper_cmd = float(np.clip(sp.gripper_m, 0.0, self.robot.gripper.open_width_m))
            if self._gripper_cmd != sp.gripper_m:
                self.clamps += 1
                self._event("clamp_gripper", f"clamped gripper width {sp.gripper_m:.4f} m to "
                                             f"{self._gripper_cmd:.4f} m (seq {sp.seq})")
        if self._motion != "tracking":
            self._set_motion("tracking", f"tracking from seq {sp.seq}")
        self._ramp.cancel()

    def _next_command(self, tick: int, t_sched_ns: int) -> Command:
        sp = self._active
        if self._motion == "tracking" and self._latched is None:
            if sp is not None and self._usable(sp):
                q, dq, ddq = self._sample(sp, t_sched_ns)
                return self._emit(tick, t_sched_ns, q, dq, ddq, "setpoint", sp.seq, sp.plan_id, sp.t_ns)
            self._begin_stop(f"setpoint stream expired after seq {self.last_applied_seq}")
        if self._ramp.active:
            for _ in range(min(max(1, tick - self.cmd.tick), MAX_CATCHUP_TICKS)):  # skipped ticks too
                q, dq, ddq, done = self._ramp.step()
                if done:
                    break
            cmd = self._emit(tick, t_sched_ns, q, dq, ddq, "ramp")
            if done and self._motion == "stopping":
                self._set_motion("holding", "at rest; holding")
            return cmd
        z = np.zeros(self.dof)
        return self._emit(tick, t_sched_ns, self.cmd.q_rad, z, z, "hold")

    def _usable(self, sp: Setpoint) -> bool:
        t = now_ns()
        return (t <= sp.deadline_ns and (t - sp.t_ns) / 1e9 <= self.params.extrapolate_max_s
                and time.monotonic() - self._t_applied_s <= self.params.setpoint_timeout_s)

    def _watchdog(self) -> None:
        age_s = time.monotonic() - self._t_applied_s
        if not self._wd_armed or age_s <= self.params.setpoint_timeout_s:
            return
        self._wd_armed = False
        self.watchdog_trips += 1
        self._event("watchdog", f"watchdog: no valid setpoint for {age_s * 1e3:.0f} ms (timeout "
                                f"{self.params.setpoint_timeout_s * 1e3:.0f} ms, last applied seq "
                                f"{self.last_applied_seq}); {self._motion}")

    # ------------------------------------------------------------------ commands and checks
    def _sample(self, sp: Setpoint, t_sched_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = (t_sched_ns - sp.t_ns) / 1e9
        ddq = np.clip(sp.ddq_rad_s2, -self.a_max_rad_s2, self.a_max_rad_s2)
        return sp.q_rad + sp.dq_rad_s * tau + 0.5 * ddq * tau * tau, sp.dq_rad_s + ddq * tau, sp.ddq_rad_s2

    def _max_step(self, tick: int) -> np.ndarray:
        n_ticks = max(1, tick - self.cmd.tick)
        return self.v_max_rad_s * self.period_s * (1.0 + self.params.vel_tol) * n_ticks

    def _jump(self, q: np.ndarray, tick: int, seq: int) -> str:
        reach = self._max_step(tick) + self.params.jump_tol_rad
        d = np.abs(q - self.cmd.q_rad)
        if np.all(d <= reach):
            return ""
        j = int(np.argmax(d - reach))
        return (f"setpoint seq {seq}: joint '{self.robot.joint_names[j]}' jumps {d[j]:.3f} rad from the "
                f"commanded {self.cmd.q_rad[j]:.3f} rad (reach {reach[j]:.3f} rad); a stream must "
                "continue from the driver's commanded state")

    def _limit_violation(self, q: np.ndarray, what: str) -> str:
        tol = self.params.limit_tol_rad
        bad = (q < self.q_min_rad - tol) | (q > self.q_max_rad + tol)
        if not np.any(bad):
            return ""
        j = int(np.argmax(bad))
        return (f"{what}: joint '{self.robot.joint_names[j]}' q = {q[j]:.4f} rad outside "
                f"[{self.q_min_rad[j]:.4f}, {self.q_max_rad[j]:.4f}] (+{tol} rad tolerance)")

    def _emit(self, tick, t_ns, q, dq, ddq, source, seq=-1, plan_id=-1, t_sp_ns=0) -> Command:
        """Clamp (defence in depth), count every clamp, and make this the current command."""
        notes: list[str] = []
        prev, step_max = self.cmd.q_rad, self._max_step(tick)
        v, a = self.v_max_rad_s, self.a_max_rad_s2
        q = prev + self._clip("position step", q - prev, -step_max, step_max, "rad", notes)
        q = self._clip("position", q, self.q_min_rad, self.q_max_rad, "rad", notes)
        dq = self._clip("velocity", dq, -v, v, "rad/s", notes)
        ddq = self._clip("acceleration", ddq, -a, a, "rad/s^2", notes)
        if notes:
            self.clamps += len(notes)
            self._event("clamp", f"clamped {'; '.join(notes)} ({source} seq {seq})")
        self.cmd = Command(q, dq, ddq, self._gripper_cmd, seq, plan_id, source, bool(notes), tick, t_ns, t_sp_ns)
        return self.cmd

    def _clip(self, name: str, x, lo, hi, unit: str, notes: list[str]) -> np.ndarray:
        over = np.maximum(x - hi, lo - x)  # (n,) > 0 where outside
        if np.all(over <= 0):
            return x
        j = int(np.argmax(over))
        notes.append(f"{name} of '{self.robot.joint_names[j]}' {x[j]:.4f} {unit} to [{lo[j]:.4f}, {hi[j]:.4f}]")
        return np.clip(x, lo, hi)

    # ------------------------------------------------------------------ modes and events
    def _moving(self) -> bool:
        return self._enabled and (self._motion in ("tracking", "stopping") or self._ramp.active)

    def _refusal(self) -> str:
        if self._latched is not None:
            return f"{self._latched[0]} latched ({self._latched[1]}); send clear_fault"
        if not self._enabled:
            return "driver disabled; send enable"
        if not self._accepting:
            return "stopped on request; send enable to accept setpoints again"
        return ""

    def _set_motion(self, motion: str, text: str) -> None:
        if motion != self._motion:
            self._motion = motion
            self.on_event(f"mode {self.mode}: {text}")

    def _begin_stop(self, reason: str) -> None:
        self._active = None
        if not self._enabled:
            return
        moving = np.any(self.cmd.dq_rad_s != 0) or np.any(self.cmd.ddq_rad_s2 != 0)
        if moving and not self._ramp.active:
            self._ramp.start(self.cmd.q_rad, self.cmd.dq_rad_s, self.cmd.ddq_rad_s2)
        if self._motion in ("tracking", "stopping"):
            self._set_motion("stopping" if self._ramp.active else "holding", reason)

    def _latch(self, mode: str, reason: str) -> None:
        if self._latched is not None and (self._latched[0] == "estop" or mode == "fault"):
            return  # keep the first fault; an e-stop overrides a fault, not the reverse
        self._latched = (mode, reason)
        self._wd_armed = False
        self._pending = None
        self._gripper_cmd = self._meas[3] if self.has_gripper else None  # stop the gripper too
        self._begin_stop(reason)
        self._event(mode, reason)
        log.error("driver %s: %s", self.arm, reason)

    def _reject(self, key: str, text: str) -> None:
        self.rejected += 1
        self._event(key, text)

    def _event(self, key: str, text: str) -> None:
        t = time.monotonic()
        self._events[key] = (text, t)
        self.on_event(text)
        if t - self._log_times.get(key, -1e9) > 1.0:  # at most one log line per kind per second
            self._log_times[key] = t
            log.warning("driver %s: %s", self.arm, text)

    def _faults(self) -> list[str]:
        out = [self._latched[1]] if self._latched is not None else []
        t = time.monotonic()
        recent = sorted(((ts, txt) for txt, ts in self._events.values() if t - ts < EVENT_HOLD_S), reverse=True)
        out += [txt for _, txt in recent if txt not in out]
        return out[:MAX_EVENTS]

    def _state_msg(self, t_meas_ns: int) -> ArmState:
        q, dq, eff, grip = self._meas
        self._state_seq += 1
        return ArmState(self.arm, self._state_seq, t_meas_ns, q, dq, eff, grip, self.mode, self._faults(),
                        self.last_applied_seq, self.clamps, self.rejected, self.watchdog_trips)

    # ------------------------------------------------------------------ hardware calls
    def _read_checked(self) -> tuple:
        q, dq, eff, grip = self.hw_read()
        out = tuple(np.asarray(x, dtype=float) for x in (q, dq, eff))
        for name, x in zip(("q", "dq", "effort"), out):
            if x.shape != (self.dof,) or not np.all(np.isfinite(x)):
                raise DriverError(f"{self.kind} driver '{self.arm}': hw_read {name} must be {self.dof} "
                                  f"finite values, got {x!r}")
        if grip is not None:
            grip = float(grip)
        return (*out, grip if self.has_gripper else None)

    def _read(self) -> tuple | None:
        try:
            return self._read_checked()
        except Exception as e:
            with self._lock:
                self._latch("fault", f"hardware read failed: {type(e).__name__}: {e}")
            return None

    def _write(self, cmd: Command) -> None:
        try:
            self.hw_write(cmd.q_rad, cmd.dq_rad_s, cmd.ddq_rad_s2, cmd.gripper_m)
        except Exception as e:
            with self._lock:
                self._latch("fault", f"hardware write failed: {type(e).__name__}: {e}")

    # ------------------------------------------------------------------ control requests
    def _ctl_worker(self) -> None:
        while True:
            query = self._ctl_q.get()
            if query is None:
                return
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, self.handle_control(payload))
            except Exception:  # a closed session or a handler bug: the caller times out
                log.exception("driver %s: control reply failed", self.arm)
            finally:
                del query  # dropping the query sends the final reply

    def handle_control(self, payload: bytes) -> bytes:
        """ControlRequest bytes -> ControlReply bytes (also usable without zenoh)."""
        try:
            req = ControlRequest.decode(payload)
        except DecodeError as e:
            return ControlReply(False, f"bad control request: {e}", self.mode).encode()
        handler = {"enable": self._ctl_enable, "disable": self._ctl_disable, "stop": self._ctl_stop,
                   "clear_fault": self._ctl_clear_fault, "shutdown": self._ctl_shutdown}[req.command]
        try:
            ok, text = handler()
        except Exception as e:
            ok, text = False, f"{req.command} failed: {type(e).__name__}: {e}"
        log.info("driver %s: control %s (%s) -> %s: %s", self.arm, req.command, req.reason, ok, text)
        with self._lock:
            self.on_event(f"control {req.command} ({req.reason}) -> {'ok' if ok else 'refused'}: {text}")
            return ControlReply(ok, text, self.mode).encode()

    def _new_session(self) -> None:
        """Enable/clear_fault start a new command session: the seq baseline resets."""
        self._last_rx_seq, self._pending, self._active, self._accepting = -1, None, None, True

    def _ctl_enable(self) -> tuple[bool, str]:
        with self._lock:
            if self._latched is not None:
                return False, f"cannot enable: {self._refusal()}"
            if self._enabled:
                self._new_session()
                return True, "already enabled; setpoint session reset"
            bad = self._limit_violation(self._meas[0], "measured position")
            if bad:
                return False, f"cannot enable: {bad}"
        self.hw_enable()
        with self._lock:
            q, _, _, grip = self._meas
            z = np.zeros(self.dof)
            self._gripper_cmd = grip
            self.cmd = Command(np.clip(q, self.q_min_rad, self.q_max_rad), z, z, grip, tick=self.loop.tick)
            self._ramp.cancel()
            self._new_session()
            self._enabled, self._motion = True, "idle"
        return True, "enabled; holding the current position"

    def _ctl_disable(self) -> tuple[bool, str]:
        with self._lock:
            if not self._enabled:
                return True, "already disabled"
            if self._moving():
                return False, f"arm is moving (mode {self.mode}); send stop and wait for holding"
            self._enabled = False
        self.hw_disable()
        return True, "disabled"

    def _ctl_stop(self) -> tuple[bool, str]:
        with self._lock:
            self._accepting = False
            self._wd_armed = False
            moving = self._moving()
            self._begin_stop("stop requested")
        return True, "stopping, then holding" if moving else "not moving; holding"

    def _ctl_clear_fault(self) -> tuple[bool, str]:
        with self._lock:
            if self._estop_engaged:
                srcs = ", ".join(f"{s} ({r})" for s, r in self._estop_engaged.items())
                return False, f"e-stop still engaged by {srcs}; release it first"
            if self._latched is None:
                return True, "no fault latched"
        self.hw_clear_fault()
        with self._lock:
            old, self._latched = self._latched, None
            self._new_session()
            if self._enabled:
                self._motion = "stopping" if self._ramp.active else "holding"
        return True, f"cleared {old[0]} ({old[1]})" if old else "no fault latched"

    def _ctl_shutdown(self) -> tuple[bool, str]:
        with self._lock:
            self._accepting = False
            self._begin_stop("shutdown requested")
        self._shutdown.set()
        return True, "shutting down once the arm is at rest"


def serve(driver: DriverBase, *, exit_when_parent_dies: bool = False, poll_s: float = 0.05,
          on_started=None) -> int:
    """Run ``driver`` until SIGTERM/SIGINT, a ``shutdown`` request or the parent's death;
    always closes it (decelerating first if it moves). ``on_started(driver)`` runs once up."""
    stop = threading.Event()
    handlers = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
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
        for s, h in handlers.items():
            signal.signal(s, h)
    if driver.crashed:
        log.error("driver %s: %s", driver.arm, driver.crashed)
        return 1
    return 0
