"""The task's fixed grasp (paper III-C: pre-grasp stage): home, approach, descend, close, lift.

Planned once before anything moves (preflight) on a relative time axis, then re-timed to
start shortly after "now" when executed, so checks and execution see the same joint path.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agrt.timing import now_ns
from agrt.errors import ConfigError, PlanningError
from agrt.geometry import interpolate_T, make_T
from agrt.planning.planner import MANIP, NECK, MotionPlanner, PlanResult

DT_S = 0.05  # waypoint spacing of scripted motions
START_MARGIN_S = 0.15  # first waypoint this long after "now"


@dataclass
class PregraspPlan:
    home: PlanResult | None  # joint move to home (absolute times), or None when already there
    grasp: PlanResult  # approach..lift, relative times (t = 0 at its start state)
    end_state: tuple[int, np.ndarray]  # (t_ns relative, q_manip) after the lift
    n_close: int = 0  # waypoints up to the end of the hold with the gripper closing; the lift follows

    def close_part(self) -> PlanResult:
        """Approach, descend, close and hold, shifted to begin START_MARGIN_S from now."""
        return _shifted(_slice(self.grasp, 0, self.n_close or len(self.grasp.t_ns)))

    def lift_part(self) -> PlanResult | None:
        """The lift (from the hold pose, at rest), shifted to begin START_MARGIN_S from now."""
        if not self.n_close or self.n_close >= len(self.grasp.t_ns):
            return None
        return _shifted(_slice(self.grasp, self.n_close, len(self.grasp.t_ns)))


def _shifted(res: PlanResult) -> PlanResult:
    offset = now_ns() + int(START_MARGIN_S * 1e9) - int(res.t_ns[0])
    return replace(res, t_ns=res.t_ns + offset)


def _slice(res: PlanResult, a: int, b: int) -> PlanResult:
    """Waypoints [a, b) of ``res`` (every per-waypoint array cut alike)."""
    K = len(res.t_ns)

    def cut(x):
        return x[a:b] if isinstance(x, np.ndarray) and x.shape[:1] == (K,) else x

    return replace(res, t_ns=res.t_ns[a:b], q_rad={r: cut(q) for r, q in res.q_rad.items()},
                   gripper_m={r: cut(g) for r, g in res.gripper_m.items()},
                   targets={k: cut(v) for k, v in res.targets.items()})


def _times(t0_ns: int, duration_s: float) -> np.ndarray:
    n = max(2, int(np.ceil(duration_s / DT_S)))
    return t0_ns + (np.arange(1, n + 1) * DT_S * 1e9).astype(np.int64)


def _segment(T0: np.ndarray, T1: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)[1:]
    s = s * s * (3 - 2 * s)  # zero velocity at both ends
    return np.stack([interpolate_T(T0, T1, float(x)) for x in s])


def joint_move(planner: MotionPlanner, start, goal: dict[str, np.ndarray], what: str) -> PlanResult | None:
    """Checked joint-space move of both arms to ``goal`` at a quarter of their speed limits,
    or None when already there."""
    dist = {r: np.abs(goal[r] - start[r][1]) / planner.kin[r].config.v_max_rad_s for r in goal}
    t_need = max(float(d.max()) for d in dist.values()) / 0.25
    if t_need < 0.02:
        return None
    t_ns = _times(now_ns() + int(START_MARGIN_S * 1e9), t_need + 0.5)
    res = planner.plan_joint_move(t_ns, goal, {r: (now_ns(), start[r][1]) for r in goal})
    if not res.ok:
        raise PlanningError(f"move to {what} rejected: {res.reason}")
    return res


def home_q(rig, planner: MotionPlanner) -> dict[str, np.ndarray]:
    """Where each arm starts the task: the robots' home, the neck's from ``task.neck_home_rad``
    when the task sets one (a task's start view: facing the side of a shelf, say)."""
    q = {r: planner.kin[r].config.q_home_rad for r in (MANIP, NECK)}
    if rig.task.neck_home_rad is not None:
        qn, cfg = np.asarray(rig.task.neck_home_rad, dtype=float), planner.kin[NECK].config
        if qn.shape != (cfg.dof,) or np.any(qn < cfg.q_min_rad) or np.any(qn > cfg.q_max_rad):
            raise ConfigError(f"rig '{rig.name}' task.neck_home_rad = {qn.tolist()}: needs {cfg.dof} angles "
                              f"within {cfg.q_min_rad.tolist()}..{cfg.q_max_rad.tolist()} rad")
        q[NECK] = qn
    return q


def _home_move(rig, planner: MotionPlanner, start) -> PlanResult | None:
    return joint_move(planner, start, home_q(rig, planner), "home")


def pregrasp_targets(rig, planner: MotionPlanner, start: dict[str, tuple[int, np.ndarray]]) -> PregraspPlan:
    """Plan home + approach/descend/close/lift for the task's fixed grasp; PlanningError if infeasible."""
    task, pg = rig.task, rig.task.pregrasp
    home = _home_move(rig, planner, start)
    q_home = home_q(rig, planner)
    T_grasp = task.T_world_obj_start.T() @ task.T_obj_ee.T()
    T_pre = make_T(T_grasp[:3, :3], T_grasp[:3, 3] + [0, 0, pg.approach_m])
    T_lift = make_T(T_grasp[:3, :3], T_grasp[:3, 3] + [0, 0, pg.lift_m])
    T_home = planner.kin[MANIP].fk_ee(q_home[MANIP])
    n_seg = max(2, int(np.ceil(pg.segment_duration_s / DT_S)))
    n_hold = max(2, int(np.ceil(pg.gripper_settle_s / DT_S)))
    parts = [_segment(T_home, T_pre, n_seg), _segment(T_pre, T_grasp, n_seg // 2),
             np.repeat(T_grasp[None], n_hold, axis=0), _segment(T_grasp, T_lift, n_seg // 2)]
    Ts = np.concatenate(parts)
    grip = np.full(len(Ts), np.nan)
    grip[0] = planner.kin[MANIP].config.gripper.open_width_m
    grip[len(parts[0]) + len(parts[1])] = pg.gripper_close_width_m
    t_ns = (np.arange(1, len(Ts) + 1) * DT_S * 1e9).astype(np.int64)
    res = planner.plan_manip_path(t_ns, Ts, {MANIP: (0, q_home[MANIP]), NECK: (0, q_home[NECK])}, grip)
    if not res.ok:
        raise PlanningError(f"pre-grasp (approach/descend/lift) rejected: {res.reason}")
    n_close = len(parts[0]) + len(parts[1]) + len(parts[2])
    return PregraspPlan(home, res, (int(t_ns[-1]), res.q_rad[MANIP][-1].copy()), n_close)
