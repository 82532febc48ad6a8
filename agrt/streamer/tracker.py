"""Jerk-limited tracking of one arm's time-stamped joint plan with ruckig (DESIGN §6).

Each tick the tracker aims ruckig (online ``update``, ``Synchronization.Time``) at the next
waypoint k, the first with ``t_k > t_out`` (the time of the setpoint being computed): target
position q_k, target velocity v_k and acceleration a_k (the plan's finite differences, clipped
to the limits, zero at the last waypoint) and ``minimum_duration = t_k - t_state``. When the
limits allow it, the commanded motion passes through every waypoint at its time. When they do
not, ruckig arrives as soon as the limits allow: the command lags and, once t_k has passed,
heads for the next waypoint from wherever it is (limits are never exceeded to catch up; the
lag does not accumulate from waypoint to waypoint). When the plan runs out it comes to rest on
the last waypoint. A new plan replaces the future from the tracker's own commanded state,
never the measured one, so q, dq and ddq stay continuous across chunk boundaries.

Target accelerations matter: forcing ddq = 0 at every waypoint of a curved 10 Hz plan needs far
more jerk than the path itself (a 1.5 rad/s² swing in 0.1 s needs ~60 rad/s³ instead of ~3).

Timing: the commanded state belongs to time ``t_cmd_ns``. ``step(now_ns)`` advances it to
``now_ns + dt_s`` and returns that setpoint (one tick of look-ahead for transport), so the
setpoint returned by ``step(t_k - dt)`` is the one for waypoint k.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from agrt.errors import AgrtError, ConfigError
from agrt.streamer.plan import NS_PER_S, JointPlan, PlanError
from agrt.timing.stop import StopRamp

MODES = ("idle", "tracking", "stopping", "holding")
MAX_CATCHUP_TICKS = 25  # a longer gap between steps re-anchors time instead of replaying it
LOOKAHEAD_WAYPOINTS = 3  # how many later waypoints may absorb an infeasible jump on time
_VELOCITY_SCALES = (1.0, 0.5, 0.25, 0.0)  # target-velocity fallbacks for blocked intervals
_TIME_TOL_S = 1e-6
_POS_TOL_RAD = 1e-9
_SETTLED_POS_RAD, _SETTLED_VEL = 1e-7, 1e-6  # rad; rad/s and rad/s^2


def _vector(name: str, value: object, dof: int, positive: bool) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value, dtype=np.float64), (dof,)).copy()
    if positive and not np.all(np.isfinite(v) & (v > 0)):
        raise ConfigError(f"tracker {name} must be finite and > 0 for every joint, got {v}")
    if not positive and np.any(np.isnan(v)):
        raise ConfigError(f"tracker {name} must not be NaN, got {v}")
    return v


def check_limits(dof: int, dt_s: float, v_max, a_max, j_max, q_min, q_max) -> tuple:
    """Validate and broadcast limits to (dof,) arrays: (v_max, a_max, j_max, q_min, q_max)."""
    if not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ConfigError(f"tracker dof must be an int >= 1, got {dof!r}")
    if not (math.isfinite(dt_s) and 0 < dt_s < 1):
        raise ConfigError(f"tracker dt_s must be in (0, 1) s, got {dt_s}")
    lims = tuple(_vector(n, v, dof, True) for n, v in
                 (("v_max", v_max), ("a_max", a_max), ("j_max", j_max)))
    lo = _vector("q_min", -np.inf if q_min is None else q_min, dof, False)
    hi = _vector("q_max", np.inf if q_max is None else q_max, dof, False)
    if np.any(lo >= hi):
        raise ConfigError(f"tracker q_min must be < q_max for every joint: {lo} vs {hi}")
    return (*lims, lo, hi)


def prepare_targets(plan: JointPlan, dof: int, v_max: np.ndarray, a_max: np.ndarray,
                    j_max: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray):
    """Clamp plan positions into [q_lo, q_hi]; take velocities and accelerations of the
    clamped plan, clipped to +-v_max and +-a_max. Returns (q, v, a) each (K, n) and the number
    of clamped position entries; v and a are zero where q was clamped and at the end."""
    if plan.dof != dof:
        raise PlanError(f"plan {plan.plan_id} has {plan.dof} joints, the tracker has {dof}")
    q = np.clip(plan.q_rad, q_lo, q_hi)
    clamped = q != plan.q_rad
    if clamped.any():
        plan = JointPlan(plan.t_ns, q, plan.gripper, plan.plan_id)
    v = np.clip(plan.velocities(), -v_max, v_max)
    a = np.clip(plan.accelerations(), -a_max, a_max)
    # an acceleration that pushes |v| further up must leave room to level off below v_max
    room = np.sqrt(2.0 * j_max * np.maximum(v_max - np.abs(v), 0.0))
    a = np.where(a * v > 0.0, np.clip(a, -room, room), a)
    v[clamped] = a[clamped] = 0.0
    v[-1] = a[-1] = 0.0
    return q, v, a, int(clamped.sum())


class RuckigTracker:
    """Jerk-limited tracker of a JointPlan. Units: rad, rad/s, rad/s², rad/s³; times in ns."""

    def __init__(self, dof: int, dt_s: float, v_max, a_max, j_max, q_min=None, q_max=None):
        self.v_max, self.a_max, self.j_max, self.q_min, self.q_max = check_limits(
            dof, dt_s, v_max, a_max, j_max, q_min, q_max)
        self.dof, self.dt_s = int(dof), float(dt_s)
        self._dt_ns = int(round(dt_s * NS_PER_S))
        self._otg = Ruckig(self.dof, self.dt_s)
        self._otg_offline, self._traj = Ruckig(self.dof), Trajectory(self.dof)
        self._inp, self._out = InputParameter(self.dof), OutputParameter(self.dof)
        self._inp.max_velocity = self.v_max.tolist()
        self._inp.max_acceleration = self.a_max.tolist()
        self._inp.max_jerk = self.j_max.tolist()
        self._inp.synchronization = Synchronization.Time
        # stop(): the stop ramp the drivers use too, time-synchronised; it also predicts the stop
        # from the commanded state for the streamer's braking-path guard.
        self._stop = StopRamp(self.dof, self.dt_s, self.v_max, self.a_max, self.j_max, synchronization="time")
        self._zeros = [0.0] * self.dof
        self.clamp_count = 0  # plan entries clamped into [q_min, q_max]
        self.error_count = 0  # ruckig failures (each one leads to a stop)
        self.clock_jumps = 0  # steps whose time was far off the commanded-state time
        self.limit_overshoots = 0  # targets whose unavoidable trajectory leaves [q_min, q_max]
        self._bounded = bool(np.isfinite(self.q_min).any() or np.isfinite(self.q_max).any())
        self.fault: str | None = None  # the last ruckig failure
        self.stop_reason: str | None = None
        self.plan_id: int | None = None
        self.gripper: float | None = None  # latest gripper width command (m)
        self._t_ns: int | None = None
        self._q: list[float] | None = None
        self.mode = "idle"

    # ----------------------------------------------------------------- public API
    def reset(self, q_rad) -> None:
        """Rest at ``q_rad`` (n,), e.g. the measured state before arming; drops any plan."""
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (self.dof,) or not np.all(np.isfinite(q)):
            raise PlanError(f"reset needs {self.dof} finite joint positions, got {q}")
        self._q, self._dq, self._ddq = q.tolist(), list(self._zeros), list(self._zeros)
        self._t_ns = None
        self._clear_plan()
        self._sync_input()
        self.mode, self.stop_reason, self.gripper = "idle", None, None

    def set_plan(self, plan: JointPlan, now_ns: int) -> int:
        """Replace the future with ``plan`` from the current commanded state. Waypoints at or
        before ``now_ns + dt`` are dropped; raises PlanError (tracker unchanged) if none are
        left or the plan does not fit. Accepted in every mode (the streamer decides whether a
        plan may follow a stop). Returns the number of waypoints kept."""
        self._require_state()
        q, v, a, n_clamped = prepare_targets(
            plan, self.dof, self.v_max, self.a_max, self.j_max, self.q_min, self.q_max)
        keep = plan.t_ns > now_ns + self._dt_ns
        if not keep.any():
            late_ms = (now_ns - int(plan.t_ns[-1])) / 1e6
            raise PlanError(f"plan {plan.plan_id} is stale: last waypoint {late_ms:.1f} ms ago")
        self.clamp_count += n_clamped
        self._plan_t, self._plan_q = plan.t_ns[keep], q[keep]
        self._plan_v, self._plan_a = v[keep], a[keep]
        self._plan_g = None if plan.gripper is None else plan.gripper[keep]
        if plan.gripper is not None:
            old = plan.gripper[~keep]
            old = old[~np.isnan(old)]
            if old.size:
                self.gripper = float(old[-1])
        self._k, self._g_idx, self._retarget = 0, 0, True
        if self._t_ns is None:
            self._t_ns = now_ns
        self.mode, self.plan_id, self.stop_reason = "tracking", plan.plan_id, None
        return int(keep.sum())

    def step(self, now_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance to ``now_ns + dt`` and return the setpoint (q, dq, ddq), each (n,)."""
        self._require_state()
        if self._t_ns is None:
            self._t_ns = now_ns
        n = (now_ns + self._dt_ns - self._t_ns + self._dt_ns // 2) // self._dt_ns
        if n < 0 or n > MAX_CATCHUP_TICKS:
            self.clock_jumps += 1
            self._t_ns, n = now_ns, 1
        for _ in range(n):
            self._tick()
        return np.array(self._q), np.array(self._dq), np.array(self._ddq)

    def stop(self, reason: str = "stop requested") -> None:
        """Controlled stop: zero velocity and acceleration within a_max/j_max, then hold."""
        self._require_state()
        if self.mode in ("stopping", "holding"):
            return
        if self.mode == "idle" and not self.is_moving:
            self.stop_reason = reason
            self._clear_plan()
            self.mode = "holding"
            return
        self._begin_stop(reason)

    def braking_duration_s(self) -> float | None:
        """Duration (s) of the stop that stop() would make now from the commanded state (kept
        for braking_at); None at rest or if ruckig cannot compute it (the caller must then fall
        back to a conservative estimate)."""
        if not self.is_moving:
            return self._stop.predict(None, None, None)
        return self._stop.predict(self._q, self._dq, self._ddq)

    def braking_at(self, t_s: float) -> np.ndarray:
        """Position (n,) rad ``t_s`` into the stop of the last braking_duration_s(); at rest
        after its end (or now, if there was none)."""
        return self._stop.predicted_at(t_s, self._q)

    @property
    def is_moving(self) -> bool:
        return self._q is not None and (any(self._dq) or any(self._ddq))

    @property
    def t_cmd_ns(self) -> int | None:
        """The time the commanded state (the last setpoint returned) belongs to."""
        return self._t_ns

    @property
    def lag_s(self) -> float:
        """By how much the limits delay the arrival at the current waypoint (0 when on time)."""
        return self._lag_s if self.mode == "tracking" else 0.0

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._require_state()
        return np.array(self._q), np.array(self._dq), np.array(self._ddq)

    # ----------------------------------------------------------------- internals
    def _require_state(self) -> None:
        if self._q is None:
            raise AgrtError("tracker has no state: call reset(q_rad) with the measured state")

    def _tick(self) -> None:
        t_out = self._t_ns + self._dt_ns
        if self.mode == "tracking":
            last = len(self._plan_t) - 1
            if self._k < last and self._plan_t[self._k] <= t_out:
                while self._k < last and self._plan_t[self._k] <= t_out:
                    self._k += 1
                self._retarget = True
            if self._retarget:
                self._aim()
            r = self._update()
            self._advance_gripper(t_out)
            if r == Result.Finished and self.mode == "tracking" and self._k == last:
                self._plan_done()
        elif self.mode == "stopping":
            self._stop_tick()
        self._t_ns = t_out

    def _aim(self) -> None:
        """Choose the target: waypoint k if ruckig can reach it on time; otherwise the first of
        the next few waypoints it can reach on time (absorbing a jump between chunks over more
        time instead of lagging); otherwise waypoint k, late. A non-zero target velocity can
        make some durations unreachable (ruckig's "blocked intervals", where the profile would
        reverse and come back); then the target velocity is scaled down, zero having none."""
        self._inp.control_interface = ControlInterface.Position
        # update() recalculates only if the input differs from that of its last calculation;
        # an identical retarget (e.g. a pause: same pose, same remaining time) would otherwise
        # continue the old, already finished trajectory
        self._otg.reset()
        self._retarget = False
        k0 = self._k
        for k in range(k0, min(k0 + LOOKAHEAD_WAYPOINTS, len(self._plan_t) - 1) + 1):
            duration_s, min_dur_s = self._try_target(k, 1.0)
            if duration_s is not None and duration_s <= min_dur_s + _TIME_TOL_S:
                self._k, self._lag_s = k, 0.0
                return
        for scale in _VELOCITY_SCALES:
            duration_s, min_dur_s = self._try_target(k0, scale, allow_overshoot=scale == 0.0)
            if duration_s is not None:
                break
        self._k = k0
        self._lag_s = 0.0 if duration_s is None else max(0.0, duration_s - min_dur_s)

    def _try_target(self, k: int, scale: float,
                    allow_overshoot: bool = False) -> tuple[float | None, float]:
        """Load waypoint k (velocity and acceleration times ``scale``) into the input; return
        the trajectory duration and the requested duration. The duration is None if the
        trajectory falls in a blocked interval (longer than both the requested duration and
        every joint's own time-optimal one), leaves [q_min, q_max] (ruckig community ignores
        position limits) unless allow_overshoot, or cannot be computed (the online update then
        reports the error)."""
        inp, traj = self._inp, self._traj
        min_dur_s = max(0.0, (int(self._plan_t[k]) - self._t_ns) / NS_PER_S)
        inp.target_position = self._plan_q[k].tolist()
        inp.target_velocity = (self._plan_v[k] * scale).tolist()
        inp.target_acceleration = (self._plan_a[k] * scale).tolist()
        inp.minimum_duration = min_dur_s if min_dur_s > 0.0 else None
        inp.per_dof_synchronization = self._settled_sync(inp)
        try:
            r = self._otg_offline.calculate(inp, traj)
        except RuckigError:
            return None, min_dur_s
        if r != Result.Working:
            return None, min_dur_s
        need_s = max(min_dur_s, max(traj.independent_min_durations))
        if traj.duration > need_s + _TIME_TOL_S:
            return None, min_dur_s
        if self._bounded and self._overshoots(traj):
            if not allow_overshoot:
                return None, min_dur_s
            self.limit_overshoots += 1
        return traj.duration, min_dur_s

    def _settled_sync(self, inp: InputParameter) -> list | None:
        """Per-joint synchronization: a joint at rest on its (resting) target is not
        time-synchronized. Stretched to the other joints' duration, ruckig gives such a joint a
        profile that leaves and returns (0.5 mrad seen, past a joint limit the target was
        clamped to), depending on rounding in the last bits of its state."""
        settled = [abs(q - tq) <= _SETTLED_POS_RAD and abs(v) <= _SETTLED_VEL and abs(a) <= _SETTLED_VEL
                   and tv == 0.0 and ta == 0.0
                   for q, v, a, tq, tv, ta in zip(self._q, self._dq, self._ddq, inp.target_position,
                                                  inp.target_velocity, inp.target_acceleration)]
        if not any(settled):
            return None
        return [Synchronization.No if x else Synchronization.Time for x in settled]

    def _overshoots(self, traj: Trajectory) -> bool:
        for j, ext in enumerate(traj.position_extrema):
            if ext.min < self.q_min[j] - _POS_TOL_RAD or ext.max > self.q_max[j] + _POS_TOL_RAD:
                return True
        return False

    def _update(self) -> Result | None:
        try:
            r = self._otg.update(self._inp, self._out)
        except RuckigError as e:
            return self._on_error(f"ruckig raised: {e}")
        if r != Result.Working and r != Result.Finished:
            return self._on_error(f"ruckig returned {r.name}")
        out = self._out
        q, dq, ddq = out.new_position, out.new_velocity, out.new_acceleration
        if not math.isfinite(sum(q) + sum(dq) + sum(ddq)):
            return self._on_error("ruckig returned a non-finite state")
        self._q, self._dq, self._ddq = q, dq, ddq
        out.pass_to_input(self._inp)
        return r

    def _on_error(self, reason: str) -> Result | None:
        """Keep the last good state and stop (the stop ramp brakes without ruckig if it must)."""
        self.error_count += 1
        self.fault = reason
        self._begin_stop(f"tracking failed: {reason}")
        self._stop_tick()
        return None

    def _begin_stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._clear_plan()
        self._stop.start(self._q, self._dq, self._ddq)
        self.mode = "stopping"

    def _stop_tick(self) -> None:
        failed_before = self._stop.failure is not None
        q, dq, ddq, done = self._stop.step()
        if self._stop.failure is not None and not failed_before:  # ruckig could not even stop
            self.error_count += 1
            self.fault = self._stop.failure
        self._q, self._dq, self._ddq = q.tolist(), dq.tolist(), ddq.tolist()
        if done:
            self._hold()
        else:
            self._sync_input()

    def _hold(self) -> None:
        self._dq, self._ddq = list(self._zeros), list(self._zeros)
        self._sync_input()
        self.mode = "holding"

    def _plan_done(self) -> None:
        self._clear_plan()  # at rest on the last waypoint (its target velocity is zero)
        self._dq, self._ddq = list(self._zeros), list(self._zeros)
        self._sync_input()
        self.mode = "idle"

    def _advance_gripper(self, t_out_ns: int) -> None:
        g = self._plan_g
        if g is None:
            return
        while self._g_idx < len(g) and self._plan_t[self._g_idx] <= t_out_ns:
            if not math.isnan(g[self._g_idx]):
                self.gripper = float(g[self._g_idx])
            self._g_idx += 1

    def _sync_input(self) -> None:
        inp = self._inp
        inp.current_position = self._q
        inp.current_velocity = self._dq
        inp.current_acceleration = self._ddq

    def _clear_plan(self) -> None:
        self._plan_t = self._plan_q = self._plan_v = self._plan_a = self._plan_g = None
        self._k, self._g_idx, self._retarget, self._lag_s = 0, 0, False, 0.0
