"""Forward and inverse kinematics of one arm on placo (pinocchio), fixed base in ``world``.

Conventions: joint vectors ``q_rad`` are in ``RobotConfig.joints`` order, shape (dof,); every
pose is a 4x4 ``T_world_<frame>``. The URDF's collision shapes are stripped before placo
loads it (placo cannot parse agrt's capsules); collision geometry lives in
:mod:`agrt.robot.collision`.

Not thread-safe: an instance owns one placo robot + solver whose state every call
overwrites. Use one instance per planner/thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import placo

from agrt.config.robot import RobotConfig
from agrt.errors import KinematicsError, RobotModelError
from agrt.geometry import inv_T
from agrt.robot.urdf import UrdfModel, parse_urdf, read_urdf_text, strip_collisions

_LIMIT_TOL = 1e-9  # rad: slack when comparing config limits with URDF limits
_REG_WEIGHT = 1e-6  # damping of every IK step (damped least squares)
_POSTURE_WEIGHT = 1e-6  # pull toward the seed, redundant arms only (dof > 6)
# Step cap: placo's velocity-limit constraint bounds each IK iteration to |dq| <= dt * v_max
# (config velocity), ~0.4-0.7 rad here. It never binds on warm starts (a few cm) but keeps
# cold solves from overshooting into the joint limits.
_STEP_DT_S = 0.25
DEFAULT_MAX_ITERS = 50


@dataclass(frozen=True, slots=True)
class IKResult:
    """IK outcome. ``q_rad`` (dof,): the last iterate clipped to the config limits (placo keeps
    them up to solver noise; ``within_limits`` is False if the iterate left them by > 1e-6 rad).
    Residuals are those of ``q_rad``: position (m) and rotation angle (rad) of the flange."""

    q_rad: np.ndarray
    pos_err_m: float
    rot_err_rad: float
    iterations: int
    converged: bool
    within_limits: bool


def _check_T(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise KinematicsError(f"{what} must be a finite 4x4 transform, got shape {T.shape}")
    return T


def _pose_err(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(m, rad) between two poses; trace form, no temporaries beyond two small arrays."""
    dp = T_a[:3, 3] - T_b[:3, 3]
    c = (float(np.vdot(T_a[:3, :3], T_b[:3, :3])) - 1.0) * 0.5
    return float(np.sqrt(dp @ dp)), float(np.arccos(min(1.0, max(-1.0, c))))


class ArmKinematics:
    """FK/IK of one arm placed at ``T_world_base`` (pose of ``config.base_link`` in world)."""

    def __init__(self, config: RobotConfig, T_world_base: np.ndarray | None = None):
        self.config = config
        self.joint_names = config.joint_names
        self.dof = config.dof
        self.flange_link = config.flange_link
        self.T_flange_ee = config.T_flange_ee
        self.T_ee_flange = inv_T(self.T_flange_ee)
        self.q_min_rad = config.q_min_rad
        self.q_max_rad = config.q_max_rad
        path = config.urdf_path
        text = read_urdf_text(path)
        self.urdf: UrdfModel = parse_urdf(text, source=str(path))
        self._check_model()
        try:
            self.robot = placo.RobotWrapper("", 0, strip_collisions(text, str(path)))
        except (ValueError, RuntimeError) as e:
            raise RobotModelError(f"{path}: placo cannot load the URDF: {e}") from None
        self._iq = np.array([self.robot.get_joint_offset(n) for n in self.joint_names])
        self._apply_limits()
        self.collision_links = [n for n, ln in self.urdf.links.items() if ln.collisions]
        self._T_root_base = self.urdf.T_ancestor_link(self.urdf.root, config.base_link)
        self.base_version = -1  # bumped by every placement: the link poses of a q change with it
        self.set_T_world_base(np.eye(4) if T_world_base is None else T_world_base)
        self._build_solver()

    # ----------------------------------------------------------------- construction
    def _check_model(self) -> None:
        """Config names exist in the URDF and config limits lie within the URDF limits."""
        src, cfg, urdf = self.urdf.source, self.config, self.urdf
        for link in (cfg.base_link, cfg.flange_link):
            if link not in urdf.links:
                raise RobotModelError(
                    f"{src}: link '{link}' of robot '{cfg.name}' is not in the URDF; "
                    f"links: {list(urdf.links)}"
                )
        movable = [j.name for j in urdf.joints.values() if j.movable]
        for jc in cfg.joints:
            j = urdf.joints.get(jc.name)
            if j is None or not j.movable:
                raise RobotModelError(
                    f"{src}: joint '{jc.name}' of robot '{cfg.name}' is not a movable joint "
                    f"of the URDF; movable joints: {movable}"
                )
            lo, hi = jc.position_rad
            if lo < j.lower - _LIMIT_TOL or hi > j.upper + _LIMIT_TOL:
                raise RobotModelError(
                    f"{src}: joint '{jc.name}': config position limits [{lo}, {hi}] rad exceed "
                    f"the URDF limits [{j.lower}, {j.upper}]"
                )
            if jc.velocity_rad_s > j.velocity + _LIMIT_TOL:
                raise RobotModelError(
                    f"{src}: joint '{jc.name}': config velocity {jc.velocity_rad_s} rad/s "
                    f"exceeds the URDF velocity limit {j.velocity}"
                )
        for a, b in cfg.collision.ignore_pairs:
            for link in (a, b):
                if link not in urdf.links:
                    raise RobotModelError(
                        f"{src}: collision.ignore_pairs of robot '{cfg.name}' names link "
                        f"'{link}', which is not in the URDF; links: {list(urdf.links)}"
                    )
        self.ignore_pairs = frozenset(frozenset(p) for p in cfg.collision.ignore_pairs)
        extra = sorted(set(movable) - set(cfg.joint_names))
        if extra:
            raise RobotModelError(
                f"{src}: URDF joints {extra} are not in robot config '{cfg.name}'; "
                "every movable joint must be configured"
            )

    def _apply_limits(self) -> None:
        for jc in self.config.joints:
            self.robot.set_joint_limits(jc.name, *jc.position_rad)
            self.robot.set_velocity_limit(jc.name, jc.velocity_rad_s)

    def _build_solver(self) -> None:
        solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        solver.dt = _STEP_DT_S
        self._set_q(self.config.q_home_rad)
        T0 = self.robot.get_T_world_frame(self.flange_link)
        self._task = solver.add_frame_task(self.flange_link, T0)
        self._task.configure("flange", "soft", 1.0, 1.0)
        self._pos_task = self._task.position()
        self._ori_task = self._task.orientation()
        solver.add_regularization_task(_REG_WEIGHT)
        self._posture = None
        if self.dof > 6:
            self._posture = solver.add_joints_task()
            self._posture.set_joints(dict(zip(self.joint_names, self.config.home_rad)))
            self._posture.configure("posture", "soft", _POSTURE_WEIGHT)
        self.solver = solver

    # ----------------------------------------------------------------- base and state
    @property
    def T_world_base(self) -> np.ndarray:
        return self._T_world_base.copy()

    def set_T_world_base(self, T_world_base: np.ndarray) -> None:
        """Place the arm: pose (4, 4) of ``config.base_link`` in world."""
        T = _check_T(T_world_base, "T_world_base")
        self._T_world_base = T.copy()
        self.base_version += 1
        self.robot.set_T_world_fbase(T @ inv_T(self._T_root_base))
        self.robot.update_kinematics()
        self._q_full = np.array(self.robot.state.q)  # (nq,) free-flyer part fixed here

    def _set_q(self, q_rad) -> None:
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (self.dof,) or not np.isfinite(q).all():
            raise KinematicsError(
                f"{self.config.name}: q_rad needs {self.dof} finite values (joint order "
                f"{self.joint_names}), got shape {q.shape}: {q}"
            )
        self._q_full[self._iq] = q
        self.robot.state.q = self._q_full
        self.robot.update_kinematics()

    def within_limits(self, q_rad: np.ndarray, tol_rad: float = 1e-9) -> bool:
        q = np.asarray(q_rad, dtype=float)
        return bool(np.all(q >= self.q_min_rad - tol_rad) and np.all(q <= self.q_max_rad + tol_rad))

    # ----------------------------------------------------------------- forward kinematics
    def fk(self, q_rad: np.ndarray, frame: str | None = None) -> np.ndarray:
        """T_world_frame (4, 4) at ``q_rad``; default frame: the flange link."""
        self._set_q(q_rad)
        name = self.flange_link if frame is None else frame
        try:
            return self.robot.get_T_world_frame(name)
        except (IndexError, RuntimeError, ValueError):
            raise KinematicsError(
                f"{self.config.name}: unknown frame '{name}'; frames: {list(self.urdf.links)}"
            ) from None

    def fk_ee(self, q_rad: np.ndarray) -> np.ndarray:
        """T_world_ee (4, 4) = T_world_flange @ T_flange_ee."""
        return self.fk(q_rad) @ self.T_flange_ee

    def link_poses(self, q_rad: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Poses (L, 4, 4) of ``collision_links`` (that order) in world; fills ``out`` if given."""
        self._set_q(q_rad)
        if out is None:
            out = np.empty((len(self.collision_links), 4, 4))
        get = self.robot.get_T_world_frame
        for i, name in enumerate(self.collision_links):
            out[i] = get(name)
        return out

    # ----------------------------------------------------------------- inverse kinematics
    def ik(
        self,
        T_world_flange_target: np.ndarray,
        q_seed_rad: np.ndarray,
        max_iters: int | None = None,
        tol_pos_m: float = 2e-4,
        tol_rot_rad: float = 2e-3,
    ) -> IKResult:
        """Solve for the flange pose, warm-started at ``q_seed_rad`` (clipped into limits).

        Damped Newton steps on placo's QP with joint limits as constraints. ``converged``
        means the final residual is within both tolerances; it is never raised on failure.
        """
        T_target = _check_T(T_world_flange_target, "IK target")
        q_seed = np.clip(np.asarray(q_seed_rad, dtype=float), self.q_min_rad, self.q_max_rad)
        self._set_q(q_seed)
        self._task.T_world_frame = T_target
        if self._posture is not None:
            self._posture.set_joints(dict(zip(self.joint_names, q_seed.tolist())))
        n_max = DEFAULT_MAX_ITERS if max_iters is None else int(max_iters)
        update, solve = self.robot.update_kinematics, self.solver.solve
        pos_norm, ori_norm = self._pos_task.error_norm, self._ori_task.error_norm
        it = 0
        while it < n_max:
            solve(True)  # errors below are those of the iterate before this step
            it += 1
            update()
            if pos_norm() <= tol_pos_m and ori_norm() <= tol_rot_rad:
                break
        q_raw = self.robot.state.q[self._iq]
        within = self.within_limits(q_raw, tol_rad=1e-6)  # the QP keeps limits up to noise
        q = np.clip(q_raw, self.q_min_rad, self.q_max_rad)
        self._set_q(q)
        pe, re = _pose_err(self.robot.get_T_world_frame(self.flange_link), T_target)
        ok = pe <= tol_pos_m and re <= tol_rot_rad
        return IKResult(q, pe, re, it, ok, within)

    def ik_ee(self, T_world_ee_target: np.ndarray, q_seed_rad: np.ndarray, **kw) -> IKResult:
        """IK for the TCP: target flange = T_world_ee @ inv(T_flange_ee)."""
        T = _check_T(T_world_ee_target, "IK target") @ self.T_ee_flange
        return self.ik(T, q_seed_rad, **kw)
