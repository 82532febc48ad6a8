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

Layout: this module holds ``DriverBase`` (construction, the hooks, start/close, the tick and the
hardware calls); :mod:`drivers.tracking` the setpoint intake, checks, command generation, modes
and events; :mod:`drivers.control` the control requests and e-stop; :mod:`drivers.servo` the
loop, stop ramp, parameters, ``Command`` and ``serve``. Their public names are re-exported here.
"""

from __future__ import annotations

import logging
import queue
import threading
from abc import ABC, abstractmethod
from dataclasses import fields
from typing import Any, ClassVar

import numpy as np
import zenoh

from agrt.bus.messages import ARM_MODES, DriverInfo, EStop, Setpoint
from agrt import timing
from agrt.bus.session import Bus
from agrt.timing import now_ns
from agrt.config.rig import BusConfig
from agrt.config.robot import RobotConfig
from agrt.errors import ClockEnded, ClockError, DriverError
from drivers.control import ControlMixin
from drivers.servo import Command, DriverParams, RateLoop, StopRamp, serve  # noqa: F401  (re-exported)
from drivers.tracking import EVENT_HOLD_S, MAX_CATCHUP_TICKS, MAX_EVENTS, TrackingMixin  # noqa: F401

log = logging.getLogger(__name__)

SETPOINT_RING = 16  # setpoints buffered between ticks (older ones are superseded anyway)


class DriverBase(ControlMixin, TrackingMixin, ABC):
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
        self.j_max_rad_s3 = robot.j_max_rad_s3
        self.has_gripper = robot.gripper.kind != "none"
        self.loop = RateLoop(robot.native_rate_hz, self.params.spin_s, self.params.realtime_priority)
        self.period_s = self.loop.period_ns / 1e9
        self._ramp = StopRamp(self.dof, self.period_s, self.v_max_rad_s, self.a_max_rad_s2, robot.j_max_rad_s3)
        rate = self.params.state_rate_hz or robot.native_rate_hz
        self._state_every = max(1, int(round(robot.native_rate_hz / rate)))
        self._lock = threading.Lock()
        self._state_cv = threading.Condition()
        self._init_state()
        self.bus: Bus | None = None
        self.stopped = threading.Event()  # set when the loop has ended (shutdown or close)
        self._shutdown = threading.Event()
        self._ctl_q: queue.Queue = queue.Queue()
        self.crashed: str | None = None  # why the loop died, if it did
        self._threads: list[threading.Thread] = []
        self._control_qbl = None
        self._closed = False

    def _init_state(self) -> None:
        z = np.zeros(self.dof)
        self._enabled = False
        self._latched: tuple[str, str] | None = None  # ("fault" | "estop", reason)
        self._motion = "idle"
        self._accepting = True
        self._pending: Setpoint | None = None
        self._active: Setpoint | None = None
        self._jerk = np.zeros(self.dof)  # rad/s³, the active setpoint's extrapolation jerk
        self._blend: tuple | None = None  # (e_q rad, e_dq rad/s, t_ns, e_ddq rad/s²), each (n,): re-sync offset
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
        self._next_setpoint = bus.poll_raw(k.setpoint(self.arm), SETPOINT_RING)
        bus.subscribe(k.estop, EStop, self._on_estop)
        info = self.info().encode()
        bus.queryable(k.info(self.arm), lambda _payload: info)
        self._control_qbl = bus.session.declare_queryable(
            k.control(self.arm), zenoh.handlers.Callback(self._on_control_query, indirect=False))
        for target, name in ((self._run, "loop"), (self._ctl_worker, "control")):
            t = threading.Thread(target=target, name=f"{self.arm}-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        with self._state_cv:  # the loop thread notifies after its first state
            timing.current().wait_for(self._state_cv, lambda: self._state_seq > 0 or self.stopped.is_set(), 2.0)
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
                if self._control_qbl is not None:
                    self._control_qbl.undeclare()
                self._control_qbl = None
                if self.bus is not None:
                    self.bus.close()

    def loop_stats(self) -> dict[str, Any]:
        return self.loop.stats()

    # ------------------------------------------------------------------ servo loop
    def _run(self) -> None:
        self.loop.enter_realtime()
        try:
            while True:
                tick = self.loop.wait()
                self._tick(tick)
                if self._shutdown.is_set() and not self._moving():
                    return
        except ClockEnded:  # simulated time is over: nothing moves any more
            log.info("driver %s: %s", self.arm, "the simulation ended")
        except ClockError as e:
            self.crashed = f"simulated clock stopped: {e}"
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
        tick = self.loop.catch_up()  # a stall in the read: sample at the tick that is due now
        t_sched_ns = self.loop.scheduled_ns()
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
            if state.seq == 1:
                with self._state_cv:
                    self._state_cv.notify_all()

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
