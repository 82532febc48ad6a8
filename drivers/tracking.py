"""Setpoint tracking of the arm contract (DESIGN §5, docs/protocol.md): the servo loop's
state machine, run by the loop thread under ``self._lock``.

``TrackingMixin`` is part of :class:`drivers.base.DriverBase`. Each tick drains the setpoint
ring buffer (``_drain_setpoints``, outside the lock), checks what needs no timing
(``_intake``), then accepts or rejects the newest setpoint against the tick (``_consider``),
samples the active one or runs the stop ramp (``_next_command``), clamps the result
(``_emit``) and runs the watchdog. Modes, latched faults and the events that ``ArmState.faults``
reports live here too.
"""

from __future__ import annotations

import logging
from agrt import timing

import numpy as np

from agrt.bus.messages import ArmState, Setpoint
from agrt.timing import now_ns
from agrt.errors import DecodeError
from drivers.servo import Command

log = logging.getLogger("drivers.base")  # one logger for the driver contract, whatever the module

EVENT_HOLD_S = 1.0  # a rejection/clamp message stays in ArmState.faults this long
MAX_EVENTS = 8
MAX_CATCHUP_TICKS = 1000  # a stop ramp advances by every tick of the schedule, also skipped ones
JERK_PAIR_MAX_S = 0.02  # two setpoints further apart than this give no jerk estimate
# The ramp is followed this long, then the acceleration is held: a jerk phase is short, and a
# Rizon 4 sim (10 ms ticks) extrapolating 40 ms along one ran 5 mrad past the stream and its
# stop ramp spiked at 58 rad/s² on the re-sync. 8 ms keeps the gain measured on UR5 logs.
JERK_HORIZON_S = 0.008
# After a late stretch (the last command extrapolated past JERK_HORIZON_S) the first setpoint's
# sample differs from that command by up to ~0.5 mrad and 0.03 rad/s. The driver does not step
# onto it: the offset (position and velocity) decays like a damped spring with a settling time
# of about RESYNC_S, its acceleration limited to what the stream leaves of a_max (at least
# RESYNC_MIN_AUTHORITY of it). Stepping read as up to 10 rad/s² over 10 ms on a 2.88 rad/s²
# profile (replay in test_driver_units); a fixed 0.1 s cubic blend halved that but added its
# acceleration to the stream's own peak (3 of 20 Rizon 4 book episodes 5-9 % over a_max).
# A step above RESYNC_MAX_RAD is a stream that jumped: not smoothed over.
RESYNC_S = 0.1
RESYNC_K_P, RESYNC_K_D = 6.0 / RESYNC_S ** 2, 4.0 / RESYNC_S  # 1/s², 1/s: damping ratio 0.82
RESYNC_MIN_AUTHORITY = 0.02
RESYNC_MAX_RAD = 1e-3
RESYNC_DONE_RAD, RESYNC_DONE_RAD_S = 1e-9, 1e-7  # offset treated as gone below these
# Slack of the resume check (_resume_gap) beyond what the limits reach in the elapsed ticks.
RESUME_DQ_TOL_RAD_S = 1e-3
RESUME_Q_TOL_RAD = 1e-4


class TrackingMixin:
    """Setpoint intake, checks, command generation, modes and events; see DriverBase."""

    # ------------------------------------------------------------------ intake
    def _drain_setpoints(self) -> list[Setpoint | DecodeError]:
        """Everything that arrived since the last tick, decoded (outside the lock), in order."""
        out: list[Setpoint | DecodeError] = []
        while (sample := self._next_setpoint()) is not None:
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

    # ------------------------------------------------------------------ per-tick step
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
        jerk = self._jerk_between(self._active, sp)
        q, dq, _ = self._sample(sp, t_sched_ns, jerk)
        jump = self._jump(q, tick, sp.seq)
        if jump:
            return self._reject("jump", jump)
        if self._motion in ("stopping", "holding"):
            gap = self._resume_gap(q, dq, tick, sp.seq)
            if gap:
                return self._reject("resume", gap)
        self._blend = self._resync_offset(q, dq, t_sched_ns)
        self._active, self._jerk, self._t_applied_s, self._wd_armed = sp, jerk, timing.monotonic_s(), True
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
                q, dq, ddq = self._blended(*self._sample(sp, t_sched_ns), t_sched_ns)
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
                and timing.monotonic_s() - self._t_applied_s <= self.params.setpoint_timeout_s)

    def _watchdog(self) -> None:
        age_s = timing.monotonic_s() - self._t_applied_s
        if not self._wd_armed or age_s <= self.params.setpoint_timeout_s:
            return
        self._wd_armed = False
        self.watchdog_trips += 1
        self._event("watchdog", f"watchdog: no valid setpoint for {age_s * 1e3:.0f} ms (timeout "
                                f"{self.params.setpoint_timeout_s * 1e3:.0f} ms, last applied seq "
                                f"{self.last_applied_seq}); {self._motion}")

    # ------------------------------------------------------------------ commands and checks
    def _jerk_between(self, prev: Setpoint | None, sp: Setpoint) -> np.ndarray:
        """Jerk (dof,) rad/s³ from the last applied setpoint to ``sp``: the streamer's profiles
        are piecewise constant jerk, so a late setpoint is extrapolated along its acceleration
        ramp instead of at constant acceleration (offline replay of 40 dry-run episodes:
        10 ms accelerations > 5 % over a_max in 3 instead of 13 of them). Zero across plans,
        for pairs further apart than ``JERK_PAIR_MAX_S`` and for the first setpoint."""
        if prev is None or prev.plan_id != sp.plan_id:
            return np.zeros(self.dof)
        dt_s = (sp.t_ns - prev.t_ns) / 1e9
        if not 0.0 < dt_s <= JERK_PAIR_MAX_S:
            return np.zeros(self.dof)
        j = (sp.ddq_rad_s2 - prev.ddq_rad_s2) / dt_s
        return np.clip(j, -self.j_max_rad_s3, self.j_max_rad_s3)

    def _sample(self, sp: Setpoint, t_sched_ns: int,
                jerk: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, ddq) at the tick: ``sp`` extrapolated with ``jerk`` (default: the active
        setpoint's) for at most ``JERK_HORIZON_S`` and until the acceleration reaches +-a_max,
        then at that acceleration."""
        tau = (t_sched_ns - sp.t_ns) / 1e9  # < 0 (a setpoint ahead of the tick): constant acceleration
        j = self._jerk if jerk is None else jerk
        a0 = np.clip(sp.ddq_rad_s2, -self.a_max_rad_s2, self.a_max_rad_s2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_sat = np.where(j > 0, (self.a_max_rad_s2 - a0) / j, np.where(j < 0, (-self.a_max_rad_s2 - a0) / j, 0.0))
        t1 = np.clip(t_sat, 0.0, min(max(tau, 0.0), JERK_HORIZON_S))  # (dof,) time on the ramp
        t2 = tau - t1  # then at constant acceleration a1
        a1 = a0 + j * t1
        v1 = sp.dq_rad_s + a0 * t1 + 0.5 * j * t1 * t1
        q1 = sp.q_rad + sp.dq_rad_s * t1 + 0.5 * a0 * t1 * t1 + j * t1 ** 3 / 6.0
        # the commanded acceleration is the setpoint's own (the clamp in _emit counts an excess)
        return q1 + v1 * t2 + 0.5 * a1 * t2 * t2, v1 + a1 * t2, sp.ddq_rad_s2 + (a1 - a0)

    def _resync_offset(self, q: np.ndarray, dq: np.ndarray, t_sched_ns: int) -> tuple | None:
        """Offset state (e_q, e_dq, t_ns, e_ddq) that keeps the command continuous when a stream
        resumes: the last command was extrapolated past JERK_HORIZON_S and this setpoint's
        sample (q, dq) differs from it. Otherwise the running offset, if any; None when there
        is nothing to blend (not tracking a stream, no difference, or a step larger than
        RESYNC_MAX_RAD)."""
        old = self._active
        if old is None or self._motion != "tracking" or self.cmd.source != "setpoint":
            return None
        if self.cmd.t_ns - self.cmd.t_setpoint_ns <= JERK_HORIZON_S * 1e9:
            # the last command followed the stream (within the jerk horizon): its step to this
            # setpoint is the stream's own (a Rizon 4 samples every 5th, 10 ms apart); blending
            # that too filtered every jerk change (3.17 rad/s² against 3.0 in a dry run)
            return self._blend
        q_old, dq_old, ddq_old = self._sample(old, t_sched_ns)
        if np.abs(q_old - q).max() > RESYNC_MAX_RAD:  # this step of the stream, not the running offset
            return None
        q_old, dq_old, _ = self._blended(q_old, dq_old, ddq_old, t_sched_ns)
        e_q, e_dq = q_old - q, dq_old - dq
        if not np.any(e_q) and not np.any(e_dq):
            return None
        return e_q, e_dq, t_sched_ns, np.zeros(self.dof)

    def _blended(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                 t_sched_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, ddq) of the stream plus the re-sync offset, advanced to the tick: a damped
        spring toward zero whose acceleration fits in what ``ddq`` leaves of a_max."""
        if self._blend is None:
            return q, dq, ddq
        e_q, e_dq, t_ns, e_ddq = self._blend
        dt_s = (t_sched_ns - t_ns) / 1e9
        if dt_s > 0:  # once per tick (this is also called for the old setpoint at a re-sync)
            # what the stream leaves of a_max, less what its jerk may add within one tick
            head = self.a_max_rad_s2 - np.abs(ddq) - self.j_max_rad_s3 * self.period_s
            head = np.maximum(head, RESYNC_MIN_AUTHORITY * self.a_max_rad_s2)
            e_ddq = np.clip(-RESYNC_K_P * e_q - RESYNC_K_D * e_dq, -head, head)
            e_q = e_q + e_dq * dt_s + 0.5 * e_ddq * dt_s * dt_s
            e_dq = e_dq + e_ddq * dt_s
            if np.abs(e_q).max() < RESYNC_DONE_RAD and np.abs(e_dq).max() < RESYNC_DONE_RAD_S:
                self._blend = None
                return q, dq, ddq
            self._blend = (e_q, e_dq, t_sched_ns, e_ddq)
        return q + e_q, dq + e_dq, ddq + e_ddq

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

    def _resume_gap(self, q: np.ndarray, dq: np.ndarray, tick: int, seq: int) -> str:
        """A stream may resume a stopping or holding arm only from where the driver's own
        command is: the velocity reachable within the ticks since the last command, and while
        braking also the position (a stream that ran on while its setpoints were late would
        step the arm by its lead: 14 rad/s² in 10 ms on a loaded dry run). "" if it may."""
        dt_s = self.period_s * max(1, tick - self.cmd.tick)
        dv_max = self.a_max_rad_s2 * dt_s * (1.0 + self.params.vel_tol) + RESUME_DQ_TOL_RAD_S
        dv = np.abs(dq - self.cmd.dq_rad_s)
        if np.any(dv > dv_max):
            j = int(np.argmax(dv - dv_max))
            return (f"setpoint seq {seq}: joint '{self.robot.joint_names[j]}' at {dq[j]:+.3f} rad/s cannot resume "
                    f"the {self.mode} arm at {self.cmd.dq_rad_s[j]:+.3f} rad/s (reach {dv_max[j]:.3f} rad/s); "
                    "restart the stream from the driver's commanded state")
        if self._motion != "stopping":
            return ""
        q_pred = self.cmd.q_rad + self.cmd.dq_rad_s * dt_s
        dq_max = 0.5 * self.a_max_rad_s2 * dt_s * dt_s * (1.0 + self.params.vel_tol) + RESUME_Q_TOL_RAD
        d = np.abs(q - q_pred)
        if np.any(d > dq_max):
            j = int(np.argmax(d - dq_max))
            return (f"setpoint seq {seq}: joint '{self.robot.joint_names[j]}' is {d[j] * 1e3:.2f} mrad from where "
                    f"the braking arm goes (reach {dq_max[j] * 1e3:.2f} mrad); restart the stream from the "
                    "driver's commanded state")
        return ""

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
        self._active, self._blend = None, None
        if not self._enabled:
            return
        moving = np.any(self.cmd.dq_rad_s != 0) or np.any(self.cmd.ddq_rad_s2 != 0)
        if moving and not self._ramp.active:
            ddq = np.clip(self.cmd.ddq_rad_s2, -self.a_max_rad_s2, self.a_max_rad_s2)  # from a setpoint: clip
            self._ramp.start(self.cmd.q_rad, self.cmd.dq_rad_s, ddq)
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
        t = timing.monotonic_s()
        self._events[key] = (text, t)
        self.on_event(text)
        if t - self._log_times.get(key, -1e9) > 1.0:  # at most one log line per kind per second
            self._log_times[key] = t
            log.warning("driver %s: %s", self.arm, text)

    def _faults(self) -> list[str]:
        out = [self._latched[1]] if self._latched is not None else []
        t = timing.monotonic_s()
        recent = sorted(((ts, txt) for txt, ts in self._events.values() if t - ts < EVENT_HOLD_S), reverse=True)
        out += [txt for _, txt in recent if txt not in out]
        return out[:MAX_EVENTS]

    def _state_msg(self, t_meas_ns: int) -> ArmState:
        q, dq, eff, grip = self._meas
        self._state_seq += 1
        return ArmState(self.arm, self._state_seq, t_meas_ns, q, dq, eff, grip, self.mode, self._faults(),
                        self.last_applied_seq, self.clamps, self.rejected, self.watchdog_trips,
                        self.cmd.q_rad.copy())
