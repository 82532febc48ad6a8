"""A time-stamped joint plan for one arm: what the planner hands to the setpoint streamer.

Times are absolute, in the bus time base (``agrt.timing.now_ns``, ns since the epoch), so a plan
computed from an observation at ``t_obs`` keeps meaning "be here at t_obs + k * dt" however late
it arrives. The streamer drops the waypoints that are already in the past.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrt.errors import PlanningError

NS_PER_S = 1_000_000_000


class PlanError(PlanningError):
    """A joint plan is malformed (shape, non-finite values, times not strictly increasing) or
    cannot be used (wrong DoF, entirely in the past)."""


def _as_times(t_ns: object) -> np.ndarray:
    t = np.asarray(t_ns)
    if t.ndim != 1 or t.shape[0] < 1:
        raise PlanError(f"plan t_ns must have shape (K,) with K >= 1, got {t.shape}")
    if not np.issubdtype(t.dtype, np.integer):
        if not np.issubdtype(t.dtype, np.floating) or not np.all(np.isfinite(t)):
            raise PlanError(f"plan t_ns must be integer nanoseconds, got dtype {t.dtype}")
        if np.any(t != np.round(t)):
            raise PlanError("plan t_ns must be whole nanoseconds (got fractional values)")
    t = t.astype(np.int64)
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise PlanError(
            f"plan t_ns must be strictly increasing: t[{i + 1}] - t[{i}] = {int(steps[i])} ns"
        )
    return t


def _as_positions(q_rad: object, k: int) -> np.ndarray:
    q = np.asarray(q_rad, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] != k or q.shape[1] < 1:
        raise PlanError(f"plan q_rad must have shape (K={k}, n) with n >= 1, got {q.shape}")
    bad = ~np.isfinite(q)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise PlanError(f"plan q_rad[{i}, {j}] is not finite ({q[i, j]})")
    return q


def _as_gripper(gripper: object, k: int) -> np.ndarray | None:
    if gripper is None:
        return None
    g = np.asarray(gripper, dtype=np.float64)
    if g.shape != (k,):
        raise PlanError(f"plan gripper must have shape (K={k},), got {g.shape}")
    if np.any(np.isinf(g)):
        raise PlanError("plan gripper widths must be finite metres or NaN (= no change)")
    if np.any(g[~np.isnan(g)] < 0.0):
        raise PlanError("plan gripper widths must be >= 0 m")
    return g


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class JointPlan:
    """Waypoints for one arm. Arrays are copied, validated and made read-only on construction.

    t_ns:    (K,) int64, absolute times (bus time base), strictly increasing
    q_rad:   (K, n) joint positions in rad
    gripper: (K,) gripper width in m, NaN = no change; or None (no gripper command)
    plan_id: identifier chosen by the planner (e.g. the chunk's sequence number)
    """

    t_ns: np.ndarray
    q_rad: np.ndarray
    gripper: np.ndarray | None = None
    plan_id: int = 0

    def __post_init__(self) -> None:
        t = _as_times(self.t_ns)
        q = _as_positions(self.q_rad, t.shape[0])
        g = _as_gripper(self.gripper, t.shape[0])
        if isinstance(self.plan_id, bool) or not isinstance(self.plan_id, (int, np.integer)):
            raise PlanError(f"plan_id must be an int, got {self.plan_id!r}")
        object.__setattr__(self, "t_ns", _readonly(t))
        object.__setattr__(self, "q_rad", _readonly(q))
        object.__setattr__(self, "gripper", None if g is None else _readonly(g))
        object.__setattr__(self, "plan_id", int(self.plan_id))

    @property
    def dof(self) -> int:
        return int(self.q_rad.shape[1])

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) / NS_PER_S

    def velocities(self) -> np.ndarray:
        """Waypoint velocities (K, n) in rad/s: central differences inside, a forward difference
        at the first waypoint, and zero at the last one (the plan ends at rest)."""
        q, t_s = self.q_rad, (self.t_ns - self.t_ns[0]) / NS_PER_S
        v = np.zeros_like(q)
        k = len(self)
        if k >= 2:
            v[0] = (q[1] - q[0]) / (t_s[1] - t_s[0])
        if k >= 3:
            v[1:-1] = (q[2:] - q[:-2]) / (t_s[2:] - t_s[:-2])[:, None]
        return v

    def accelerations(self) -> np.ndarray:
        """Waypoint accelerations (K, n) in rad/s²: second differences inside (non-uniform
        spacing), zero at the first and last waypoint."""
        q, t_s = self.q_rad, (self.t_ns - self.t_ns[0]) / NS_PER_S
        a = np.zeros_like(q)
        if len(self) >= 3:
            h0 = (t_s[1:-1] - t_s[:-2])[:, None]
            h1 = (t_s[2:] - t_s[1:-1])[:, None]
            slope0 = (q[1:-1] - q[:-2]) / h0
            slope1 = (q[2:] - q[1:-1]) / h1
            a[1:-1] = 2.0 * (slope1 - slope0) / (h0 + h1)
        return a

    def sample(self, t_ns: int) -> np.ndarray:
        """Linearly interpolated positions (n,) at absolute time ``t_ns``; held constant before
        the first and after the last waypoint."""
        t = self.t_ns
        if t_ns <= t[0]:
            return self.q_rad[0].copy()
        if t_ns >= t[-1]:
            return self.q_rad[-1].copy()
        i = int(np.searchsorted(t, t_ns, side="right")) - 1
        w = float(t_ns - t[i]) / float(t[i + 1] - t[i])
        return (1.0 - w) * self.q_rad[i] + w * self.q_rad[i + 1]

    def after(self, t_ns: int) -> JointPlan:
        """The waypoints strictly later than ``t_ns`` (raises PlanError if none are left)."""
        keep = self.t_ns > t_ns
        if not keep.any():
            raise PlanError(
                f"plan {self.plan_id} is entirely in the past: last waypoint "
                f"{(int(self.t_ns[-1]) - t_ns) / 1e6:.1f} ms before the cut-off"
            )
        g = None if self.gripper is None else self.gripper[keep]
        return JointPlan(self.t_ns[keep], self.q_rad[keep], g, self.plan_id)
