"""The stop ramp of the streamer's tracker and of every driver: one implementation.

A jerk-limited deceleration to zero velocity and acceleration (ruckig's velocity interface),
then rest. ``synchronization``: ``phase`` keeps the joints' velocities proportional, so the stop
stays on the path's tangent (drivers); ``time`` lets each joint brake on its own profile,
ending together (the streamer, whose braking-path guard predicts exactly this stop with
:meth:`StopRamp.predict`). If ruckig refuses the input or returns a non-finite state the ramp
falls back to a per-joint constant deceleration at ``a_max`` (jerk not limited on that path:
it exists so that a ruckig failure never freezes or jumps) and says why in ``failure``.
Units: rad, rad/s, rad/s², rad/s³, s.
"""

from __future__ import annotations

import math

import numpy as np
import ruckig

_SYNC = {"phase": ruckig.Synchronization.Phase, "time": ruckig.Synchronization.Time}


def _velocity_input(dof: int, v_max, a_max, j_max, synchronization: str) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(dof)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.synchronization = _SYNC[synchronization]
    inp.max_velocity, inp.max_acceleration = list(v_max), list(a_max)
    inp.max_jerk = list(j_max)
    inp.target_velocity = inp.target_acceleration = [0.0] * dof
    return inp


class StopRamp:
    def __init__(self, dof: int, period_s: float, v_max, a_max, j_max, synchronization: str = "phase"):
        if synchronization not in _SYNC:
            raise ValueError(f"StopRamp synchronization {synchronization!r}; allowed: {sorted(_SYNC)}")
        self.period_s = period_s
        self.a_max = np.asarray(a_max, dtype=float)
        self._otg = ruckig.Ruckig(dof, period_s)
        self._inp = _velocity_input(dof, v_max, a_max, j_max, synchronization)
        self._out = ruckig.OutputParameter(dof)
        # The same stop computed offline from a given state (predict / predicted_at).
        self._otg_offline, self._traj = ruckig.Ruckig(dof), ruckig.Trajectory(dof)
        self._inp_offline = _velocity_input(dof, v_max, a_max, j_max, synchronization)
        self._predicted = False
        self.active = False
        self.failure: str | None = None  # why the current stop fell back to constant deceleration
        self._state = (np.zeros(dof),) * 3

    def start(self, q, dq, ddq) -> None:
        """Begin a stop from the commanded state (q, dq, ddq), each (n,)."""
        self._inp.current_position, self._inp.current_velocity = list(q), list(dq)
        self._inp.current_acceleration = list(ddq)
        self._state = (np.array(q, dtype=float), np.array(dq, dtype=float), np.array(ddq, dtype=float))
        self.active, self.failure = True, None

    def cancel(self) -> None:
        self.active = False

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(q, dq, ddq, done) one period later; after ``done`` the ramp is inactive."""
        if self.failure is None:
            try:
                res = self._otg.update(self._inp, self._out)
                why = None if res in (ruckig.Result.Working, ruckig.Result.Finished) else f"ruckig returned {res.name}"
            except ruckig.RuckigError as e:  # invalid input raises instead of returning an error code
                why = f"ruckig raised: {e}"
            o = self._out
            if why is None and not math.isfinite(sum(o.new_position) + sum(o.new_velocity) + sum(o.new_acceleration)):
                why = "ruckig returned a non-finite state"
            if why is None:
                o.pass_to_input(self._inp)
                q, dq, ddq = np.array(o.new_position), np.array(o.new_velocity), np.array(o.new_acceleration)
                return self._finish(q, dq, ddq, res == ruckig.Result.Finished)
            self.failure = why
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

    def predict(self, q, dq, ddq) -> float | None:
        """Duration (s) of the stop ``start(q, dq, ddq)`` would make (kept for predicted_at); None
        if ruckig cannot compute it (the caller must then use a conservative estimate) or when
        ``q`` is None (nothing to stop: forget the last prediction)."""
        if q is None:
            self._predicted = False
            return None
        inp = self._inp_offline
        inp.current_position, inp.current_velocity, inp.current_acceleration = q, dq, ddq
        try:
            self._predicted = self._otg_offline.calculate(inp, self._traj) == ruckig.Result.Working
        except ruckig.RuckigError:
            self._predicted = False
        return self._traj.duration if self._predicted else None

    def predicted_at(self, t_s: float, q_now) -> np.ndarray:
        """Position (n,) ``t_s`` into the last predicted stop (at rest after its end); ``q_now``
        when there was none."""
        if not self._predicted:
            return np.array(q_now)
        return np.array(self._traj.at_time(min(float(t_s), self._traj.duration))[0])
