"""The baseline the RuckigTracker is compared against: "replace the future, interpolate linearly".

This is what many policy runtimes do at a chunk boundary: the newest chunk wins and is executed
from its FIRST waypoint at the moment it arrives, as if it had been computed for the current
state, with linear interpolation between waypoints and a per-tick velocity clip as the only
smoothing. Because the chunk was computed from an observation one inference-delay old, its first
waypoint lies behind the arm, so every arrival pulls the command backwards ("roll-back") with
unbounded jerk. Kept for benchmarks and tests only; never used to drive a robot.
"""

from __future__ import annotations

import numpy as np

from agrt.errors import AgrtError
from agrt.streamer.plan import NS_PER_S, JointPlan, PlanError
from agrt.streamer.tracker import check_limits, prepare_targets


class LinearReplaceTracker:
    """Same interface as RuckigTracker; a_max and j_max are accepted but not enforced."""

    def __init__(self, dof: int, dt_s: float, v_max, a_max, j_max, q_min=None, q_max=None):
        self.v_max, self.a_max, self.j_max, self.q_min, self.q_max = check_limits(
            dof, dt_s, v_max, a_max, j_max, q_min, q_max)
        self.dof, self.dt_s = int(dof), float(dt_s)
        self._dt_ns = int(round(dt_s * NS_PER_S))
        self.clamp_count = 0
        self.error_count = 0
        self.fault: str | None = None
        self.stop_reason: str | None = None
        self.plan_id: int | None = None
        self.gripper: float | None = None
        self.mode = "idle"
        self._q: np.ndarray | None = None
        self._t_ns: int | None = None
        self._plan_t = self._plan_q = None

    def reset(self, q_rad) -> None:
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (self.dof,) or not np.all(np.isfinite(q)):
            raise PlanError(f"reset needs {self.dof} finite joint positions, got {q}")
        self._q, self._dq, self._ddq = q.copy(), np.zeros(self.dof), np.zeros(self.dof)
        self._plan_t = self._plan_q = None
        self._t_ns, self.mode, self.stop_reason = None, "idle", None

    def set_plan(self, plan: JointPlan, now_ns: int) -> int:
        """Execute ``plan`` from its first waypoint at ``now_ns`` (its own times are ignored
        except for the spacing between waypoints)."""
        if self._q is None:
            raise AgrtError("tracker has no state: call reset(q_rad) with the measured state")
        q, _, _, n_clamped = prepare_targets(
            plan, self.dof, self.v_max, self.a_max, self.j_max, self.q_min, self.q_max)
        self.clamp_count += n_clamped
        self._plan_t = plan.t_ns - plan.t_ns[0] + now_ns  # (K,) re-based to the arrival time
        self._plan_q = q  # (K, n)
        if plan.gripper is not None and not np.isnan(plan.gripper[0]):
            self.gripper = float(plan.gripper[0])
        self.mode, self.plan_id, self.stop_reason = "tracking", plan.plan_id, None
        return len(plan)

    def step(self, now_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Move towards the interpolated chunk at ``now_ns + dt``, at most v_max * dt a tick."""
        if self._q is None:
            raise AgrtError("tracker has no state: call reset(q_rad) with the measured state")
        t_out = now_ns + self._dt_ns
        if self.mode == "tracking":
            target = self._interpolate(t_out)
            max_step = self.v_max * self.dt_s
            q_new = self._q + np.clip(target - self._q, -max_step, max_step)
            dq_new = (q_new - self._q) / self.dt_s
            self._ddq = (dq_new - self._dq) / self.dt_s
            self._q, self._dq = q_new, dq_new
            if t_out >= self._plan_t[-1] and np.array_equal(q_new, target):
                self._plan_t = self._plan_q = None
                self.mode = "idle"
        else:  # idle or holding: stands still (a stop is immediate: no deceleration ramp)
            self._ddq = -self._dq / self.dt_s if self._dq.any() else np.zeros(self.dof)
            self._dq = np.zeros(self.dof)
        self._t_ns = t_out
        return self._q.copy(), self._dq.copy(), self._ddq.copy()

    def stop(self, reason: str = "stop requested") -> None:
        self._plan_t = self._plan_q = None
        self.mode, self.stop_reason = "holding", reason

    @property
    def is_moving(self) -> bool:
        return self._q is not None and bool(self._dq.any())

    @property
    def t_cmd_ns(self) -> int | None:
        return self._t_ns

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._q is None:
            raise AgrtError("tracker has no state: call reset(q_rad) with the measured state")
        return self._q.copy(), self._dq.copy(), self._ddq.copy()

    def _interpolate(self, t_ns: int) -> np.ndarray:
        t, q = self._plan_t, self._plan_q
        if t_ns <= t[0]:
            return q[0]
        if t_ns >= t[-1]:
            return q[-1]
        i = int(np.searchsorted(t, t_ns, side="right")) - 1
        w = float(t_ns - t[i]) / float(t[i + 1] - t[i])
        return (1.0 - w) * q[i] + w * q[i + 1]
