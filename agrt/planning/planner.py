"""Chunk planner: policy output -> checked, time-stamped joint plan for both arms (DESIGN §6).

Outcomes: ``execute`` (everything passed), ``clip`` (the head part failed from some step on;
the neck holds its last good configuration from there, the manipulator is unchanged),
``reject`` (anything wrong with the manipulator, or a collision the neck cannot avoid by
holding): nothing of the chunk may move and the caller holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agrt import timing
from agrt.config.rig import PlannerConfig
from agrt.planning.checks import StepFailure, first_limit_violation, first_speed_violation
from agrt.planning.grasp import ee_targets, head_targets, neck_flange_targets

MANIP, NECK = "manip", "neck"
FIRST_SEGMENT_SAMPLES = 3


@dataclass
class PlanResult:
    outcome: str  # execute | clip | reject
    reason: str
    t_ns: np.ndarray  # (K,) waypoint times, bus time base
    q_rad: dict[str, np.ndarray]  # role -> (K, n)
    gripper_m: dict[str, np.ndarray]  # role -> (K,), NaN = no change
    targets: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. Ts_world_ee (K, 4, 4)
    failures: list[StepFailure] = field(default_factory=list)
    timings_ms: dict[str, float] = field(default_factory=dict)
    dropped_steps: int = 0

    @property
    def ok(self) -> bool:
        return self.outcome in ("execute", "clip")


class MotionPlanner:
    """Owns one ArmKinematics per role and the collision scene; not thread-safe."""

    def __init__(self, kin: dict, scene, cfg: PlannerConfig, T_obj_ee: np.ndarray, T_pflange_head: np.ndarray):
        self.kin = kin
        self.scene = scene
        self.cfg = cfg
        self.T_obj_ee = T_obj_ee
        self.T_pflange_head = T_pflange_head

    def attach_grasped(self, task) -> None:
        """After a grasp: the object box rides on the manipulator's flange in collision checks."""
        k = self.kin[MANIP]
        self.scene.attach(MANIP, k.config.flange_link, task.object_size_m, _grasped_T_flange_obj(k, task))

    # -- IK over a sequence -------------------------------------------------------------
    def _solve(self, role: str, Ts_world_target: np.ndarray, q_seed: np.ndarray, ee: bool):
        """Warm-started IK along the sequence; returns (qs (K, n), first failing step, detail)."""
        k_ = self.kin[role]
        qs = np.empty((len(Ts_world_target), len(q_seed)))
        q = np.asarray(q_seed, float)
        for k, T in enumerate(Ts_world_target):
            solve = k_.ik_ee if ee else k_.ik
            r = solve(T, q, max_iters=self.cfg.ik_max_iters, tol_pos_m=self.cfg.ik_tol_pos_m,
                      tol_rot_rad=self.cfg.ik_tol_rot_rad)
            if not r.converged:
                return qs[:k], k, (f"IK residual {r.pos_err_m * 1e3:.2f} mm / {np.degrees(r.rot_err_rad):.2f} deg "
                                   f"> {self.cfg.ik_tol_pos_m * 1e3:.2f} mm / "
                                   f"{np.degrees(self.cfg.ik_tol_rot_rad):.2f} deg (target unreachable)")
            q = r.q_rad
            qs[k] = q
        return qs, None, ""

    def _kinematic_checks(self, role: str, qs: np.ndarray, q_start: np.ndarray, dts_s: np.ndarray):
        cfg = self.kin[role].config
        lim = first_limit_violation(qs, cfg.q_min_rad, cfg.q_max_rad)
        spd = first_speed_violation(q_start, qs, dts_s, cfg.v_max_rad_s, self.cfg.speed_margin)
        found = []
        if lim:
            found.append((lim[0], "limits", lim[1]))
        if spd:
            found.append((spd[0], "speed", spd[1]))
        return min(found) if found else None

    # -- public -------------------------------------------------------------------------
    def plan_chunk(self, Ts_world_obj: np.ndarray, Ts_head0_head: np.ndarray, t_obs_ns: int, dt_s: float,
                   now_ns: int, T_world_head_obs: np.ndarray, start: dict[str, tuple[int, np.ndarray]],
                   gripper_m: float | None = None) -> PlanResult:
        """Plan a policy chunk. ``start[role] = (t_ns, q_rad)``: commanded state the plan
        continues from. Step k of the chunk is due at ``t_obs_ns + k * dt_s``."""
        t0 = timing.perf_s()
        T = len(Ts_world_obj)
        t_all = t_obs_ns + (np.arange(T) * dt_s * 1e9).astype(np.int64)
        keep = t_all > now_ns + int(self.cfg.step_margin_s * 1e9)
        dropped = int(T - keep.sum())
        t_ns = t_all[keep]
        empty = {r: np.zeros((0, len(s[1]))) for r, s in start.items()}
        if len(t_ns) == 0:
            return PlanResult("reject", f"all {T} steps are already in the past (latency too high)", t_ns,
                              empty, {}, dropped_steps=dropped)
        Ts_ee = ee_targets(Ts_world_obj[keep], self.T_obj_ee)
        Ts_flange = neck_flange_targets(head_targets(T_world_head_obs, Ts_head0_head[keep]), self.T_pflange_head)
        res = self._plan_targets(t_ns, Ts_ee, Ts_flange, start, gripper_m)
        res.dropped_steps = dropped
        res.targets["Ts_world_obj"] = Ts_world_obj[keep]
        res.targets["T_world_obj_step0"] = Ts_world_obj[0]  # the policy's view of "now" at t_obs
        res.timings_ms["total"] = (timing.perf_s() - t0) * 1e3
        return res

    def plan_manip_path(self, t_ns: np.ndarray, Ts_world_ee: np.ndarray, start: dict[str, tuple[int, np.ndarray]],
                        gripper_m: np.ndarray | None = None) -> PlanResult:
        """Scripted manipulator motion (pre-grasp); the neck holds its start configuration."""
        res = self._plan_targets(t_ns, Ts_world_ee, None, start, None)
        if gripper_m is not None and res.ok:
            res.gripper_m[MANIP] = np.asarray(gripper_m, float)
        return res

    def plan_joint_move(self, t_ns: np.ndarray, goal: dict[str, np.ndarray],
                        start: dict[str, tuple[int, np.ndarray]]) -> PlanResult:
        """Joint-space interpolation (smoothstep) from the start to ``goal``, checked like a chunk."""
        s = np.linspace(0.0, 1.0, len(t_ns) + 1)[1:]
        s = s * s * (3 - 2 * s)
        q = {r: start[r][1][None] + s[:, None] * (goal[r] - start[r][1])[None] for r in start}
        return self._check_and_package(t_ns, q, start, {r: np.full(len(t_ns), np.nan) for r in start}, {})

    def _plan_targets(self, t_ns, Ts_ee, Ts_flange, start, gripper_m) -> PlanResult:
        t0 = timing.perf_s()
        K = len(t_ns)
        q_m, k_fail, detail = self._solve(MANIP, Ts_ee, start[MANIP][1], ee=True)
        grip = {MANIP: np.full(K, np.nan if gripper_m is None else gripper_m), NECK: np.full(K, np.nan)}
        targets = {"Ts_world_ee": Ts_ee}
        if k_fail is not None:
            f = StepFailure(MANIP, k_fail, "ik", detail)
            return PlanResult("reject", str(f), t_ns, {}, {}, targets, [f])
        failures: list[StepFailure] = []
        if Ts_flange is None:
            q_n = np.repeat(start[NECK][1][None], K, axis=0)
        else:
            targets["Ts_world_pflange"] = Ts_flange
            q_n, k_fail, detail = self._solve(NECK, Ts_flange, start[NECK][1], ee=False)
            if k_fail is not None:
                failures.append(StepFailure(NECK, k_fail, "ik", detail))
                q_n = self._hold_from(q_n, k_fail, K, start[NECK][1])
        t1 = timing.perf_s()
        res = self._check_and_package(t_ns, {MANIP: q_m, NECK: q_n}, start, grip, targets, failures)
        res.timings_ms["ik"] = (t1 - t0) * 1e3
        return res

    @staticmethod
    def _hold_from(qs: np.ndarray, k: int, K: int, q_start: np.ndarray) -> np.ndarray:
        q_hold = qs[k - 1] if k > 0 else q_start
        out = np.empty((K, len(q_start)))
        out[:k] = qs[:k]
        out[k:] = q_hold
        return out

    def _check_and_package(self, t_ns, q, start, grip, targets, failures=None) -> PlanResult:
        t0 = timing.perf_s()
        failures = list(failures or [])
        dts = {r: np.diff(np.concatenate([[start[r][0]], t_ns])) / 1e9 for r in q}
        for r in q:
            if np.any(dts[r] <= 0):
                f = StepFailure(r, 0, "timing", "first waypoint is not after the start state")
                return PlanResult("reject", str(f), t_ns, q, grip, targets, failures + [f])
            dts[r][0] += self.cfg.start_slack_s
        bad = self._kinematic_checks(MANIP, q[MANIP], start[MANIP][1], dts[MANIP])
        if bad:
            f = StepFailure(MANIP, *bad)
            return PlanResult("reject", str(f), t_ns, q, grip, targets, failures + [f])
        bad = self._kinematic_checks(NECK, q[NECK], start[NECK][1], dts[NECK])
        if bad:
            failures.append(StepFailure(NECK, *bad))
            q[NECK] = self._hold_from(q[NECK], bad[0], len(t_ns), start[NECK][1])
        reject = self._collision_pass(q, start, failures)
        timings = {"checks": (timing.perf_s() - t0) * 1e3}
        if reject:
            return PlanResult("reject", str(reject), t_ns, q, grip, targets, failures + [reject], timings)
        outcome = "clip" if failures else "execute"
        reason = "; ".join(str(f) for f in failures) if failures else "ok"
        return PlanResult(outcome, reason, t_ns, q, grip, targets, failures, timings)

    def _collision_pass(self, q, start, failures) -> StepFailure | None:
        """Check every waypoint. A contact that involves the neck may be cured by holding the
        neck (clip); one that remains, or involves only the manipulator, rejects the chunk.
        The blend from the start state to the first waypoint is sampled too: it is the one
        segment that may be longer than a chunk step."""
        K = len(q[MANIP])
        for s in np.linspace(0.0, 1.0, FIRST_SEGMENT_SAMPLES + 2)[1:-1]:
            qs = {r: (1 - s) * start[r][1] + s * q[r][0] for r in (MANIP, NECK)}
            contacts = self.scene.check(qs)
            if contacts:
                names = " / ".join(f"{c.a} vs {c.b}" for c in contacts[:3])
                return StepFailure(MANIP, 0, "collision", f"predicted on the way to the first step: {names}")
        for k in range(K):
            contacts = self.scene.check({MANIP: q[MANIP][k], NECK: q[NECK][k]})
            if not contacts:
                continue
            names = " / ".join(f"{c.a} vs {c.b}" for c in contacts[:3])
            involves_neck = any(NECK in (_role(c.a), _role(c.b)) for c in contacts)
            manip_only = [c for c in contacts if NECK not in (_role(c.a), _role(c.b))]
            if manip_only or not involves_neck:
                return StepFailure(MANIP, k, "collision", f"predicted {names}")
            failures.append(StepFailure(NECK, k, "collision", names))
            q[NECK] = self._hold_from(q[NECK], k, K, start[NECK][1])
            if self.scene.check({MANIP: q[MANIP][k], NECK: q[NECK][k]}):
                return StepFailure(NECK, k, "collision", f"{names} (also when the neck holds)")
        return None


def _role(name: str) -> str:
    return name.split("/", 1)[0]


def _grasped_T_flange_obj(kin_manip, task) -> np.ndarray:
    from agrt.geometry import inv_T

    return kin_manip.config.T_flange_ee @ inv_T(task.T_obj_ee.T())
