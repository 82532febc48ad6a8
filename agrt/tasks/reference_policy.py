"""Reference policies of the task suite: hand-written torch modules that read only the point
cloud (world frame, rgb in [0, 1]) and output what a trained policy would (DESIGN §3).

Per call (the only state is the target's last clear view, kept for the episode: a policy file
is loaded once per episode):
- the carried object: points of its colour (chromaticity within 0.08, brightness > 0.15); its
  centre = the median xy of its top face (or, per axis with ``object_edge``, the face's near
  edge + half the object's size), ``top - h/2`` in z (the camera looks down at it);
- the target: points of the target colour inside the task's z band (a slot's back-wall patch,
  a toaster slot's lining, the cup); when at least ``target_min_points`` are seen while the
  object cannot hide it, target = (x, y, target_z) + offset is remembered; before any such
  view, the task's nominal target (the prior: where it usually is);
- object path, by where the object is (so consecutive chunks agree): low and away from the
  target -> approach waypoint A, then align L (target + align_dz up), then down to the target F;
  at a safe height (once there: for the rest of the episode) -> L then F; below L within
  ``descend_box`` (|dx|, |dy|) of F -> straight down onto F. Poses along the path at
  ``speed`` with steps due at t_obs + k dt; with ``hold_align_height``, a path at the safe height
  away from F starts no lower than L (the estimate reads low; restarting from it each chunk sank
  the book onto the shelf's books); the object is tilted about its x axis in
  proportion to the progress from L to F (pouring), otherwise kept upright;
- head (relative to the head at t_obs): while the target is unseen, an orbit about an axis
  (head frame) through a point ``orbit_radius`` ahead of the camera, so the view sweeps
  around the fixture it looks at, rising along the axis at ``orbit_lift``; identity once the target
  is seen (in ``reveal_views`` observations). The fixed-head variant
  ("without active vision") outputs identity always and is otherwise the same module;
- terminate: high once the object is within tol of F in height and 2 tol sideways.
"""

from __future__ import annotations

import torch
from torch import nn

from agrt.tasks.spec import TaskSpec

HORIZON, DT_S = 20, 0.1
CHROMA_TOL = 0.08
MIN_BRIGHTNESS = 0.15
MIN_OBJ_POINTS = 20
TOP_FACE_M = 0.008
A_REACHED_M = 0.03  # the object is at the approach waypoint A within this


def _chroma(rgb: tuple[float, float, float]) -> torch.Tensor:
    c = torch.tensor(rgb, dtype=torch.float32)
    return c / c.sum()


class TaskPolicy(nn.Module):
    """forward(points (1, N, 6)) -> obj (1, T, 9), head (1, T, 9), terminate (1,)."""

    def __init__(self, task: TaskSpec, active_vision: bool = True, horizon: int = HORIZON, dt_s: float = DT_S):
        super().__init__()
        p, o = task.policy, task.object
        self.register_buffer("obj_chroma", _chroma(o.colour_rgb))
        self.register_buffer("target_chroma", _chroma(p.target_colour_rgb))
        self.register_buffer("target_offset", torch.tensor(p.target_from_points_m, dtype=torch.float32))
        self.register_buffer("nominal", torch.tensor(p.nominal_target_m, dtype=torch.float32))
        self.register_buffer("approach", torch.tensor(p.approach_m, dtype=torch.float32))
        # Episode memory (one policy load per episode): the last clear view of the target.
        self.register_buffer("mem_target", torch.zeros(3))
        self.register_buffer("has_mem", torch.tensor(False))
        # Episode memory: the object has been up at the safe height (or at A) once. The height
        # estimate reads a few cm low when the object's top is out of view, and a fresh
        # "low -> via A" decision each chunk then swung the object between A and L until timeout.
        self.register_buffer("was_safe", torch.tensor(False))
        self.register_buffer("views", torch.tensor(0))  # observations with a whole, clear view of the target
        self.reveal_views = int(p.reveal_views)
        axis = torch.tensor(p.orbit_axis_head, dtype=torch.float32)
        self.register_buffer("orbit_axis", axis / torch.linalg.vector_norm(axis))
        self.register_buffer("orbit_centre", torch.tensor([0.0, 0.0, p.orbit_radius_m]))
        self.z_lo, self.z_hi = float(p.target_z_band_m[0]), float(p.target_z_band_m[1])
        self.target_z, self.align_dz = float(p.target_z_m), float(p.align_dz_m)
        self.safe_z: float | None = None if p.safe_z_m is None else float(p.safe_z_m)
        self.min_target = int(p.target_min_points)
        self.x_quantile = float(p.target_x_quantile)
        self.target_width = float(p.target_width_m)
        self.target_top = float(p.target_top_m)
        self.register_buffer("descend_box", torch.tensor(p.descend_box_m, dtype=torch.float32))
        self.hold_align = bool(p.hold_align_height)
        self.register_buffer("object_edge", torch.tensor(p.object_edge, dtype=torch.float32))
        self.register_buffer("half_xy", torch.tensor(o.size_m[:2], dtype=torch.float32) / 2)
        self.half_h = float(o.size_m[2]) / 2
        self.tilt = float(p.tilt_rad)
        self.step_m = float(p.speed_m_s) * dt_s
        self.tol = float(p.tol_m)
        self.orbit_step = float(p.orbit_rate_rad_s) * dt_s
        self.lift_step = float(p.orbit_lift_m_s) * dt_s
        self.active = bool(active_vision)
        self.horizon = horizon
        self.chroma_tol, self.min_bright, self.min_obj = CHROMA_TOL, MIN_BRIGHTNESS, MIN_OBJ_POINTS
        self.top_face = TOP_FACE_M
        self.a_reached = A_REACHED_M

    def _mask(self, rgb: torch.Tensor, chroma: torch.Tensor) -> torch.Tensor:
        s = rgb.sum(dim=1, keepdim=True)  # (N, 1)
        c = rgb / torch.clamp(s, min=1e-6)
        return (torch.linalg.vector_norm(c - chroma, dim=1) < self.chroma_tol) & (s[:, 0] > self.min_bright)

    def estimate_object(self, xyz: torch.Tensor, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(object centre (3,) world, seen): top = 98th percentile of the object's z, xy = the
        median of its top-face points (robust to stereo outliers and to the side faces the
        camera also sees), or per axis with ``object_edge`` the near edge of those points + half
        the object's size; unseen: the mean of the 16 highest points."""
        m = self._mask(rgb, self.obj_chroma)
        z_obj = xyz[:, 2][m]
        k = min(16, int(xyz.shape[0]))
        fallback = xyz[torch.topk(xyz[:, 2], k).indices].mean(dim=0)
        if int(z_obj.shape[0]) < self.min_obj:
            return fallback, torch.tensor(False)
        z_top = torch.quantile(z_obj, 0.98)
        top = m & (xyz[:, 2] > z_top - self.top_face)
        top_xy = xyz[top][:, :2]  # (K, 2)
        xy = top_xy.median(dim=0).values
        lo, hi = torch.quantile(top_xy, 0.05, dim=0), torch.quantile(top_xy, 0.95, dim=0)
        xy = torch.where(self.object_edge < 0, lo + self.half_xy, torch.where(self.object_edge > 0, hi - self.half_xy, xy))
        return torch.stack([xy[0], xy[1], z_top - self.half_h]), torch.tensor(True)

    def estimate_target(self, xyz: torch.Tensor, rgb: torch.Tensor,
                        p0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(target (3,) world, seen, whole): median y (or, with ``target_width``, the centre from
        the patch's outer edges), ``target_x_quantile`` of x (stereo smears a far patch towards an
        occluder in front of it: the far quantile is the patch), ``target_z``. ``whole``: with
        ``target_width``, at least 80 % of the patch's width is in view (a slot seen past a wall's
        edge shows a sliver whose centre is off by up to half the patch); otherwise = seen."""
        m = self._mask(rgb, self.target_chroma) & (xyz[:, 2] > self.z_lo) & (xyz[:, 2] < self.z_hi)
        pts = xyz[m]
        if int(pts.shape[0]) < self.min_target:
            return self.nominal, torch.tensor(False), torch.tensor(False)
        if self.target_top > 0.0:  # a cup: its rim and top, not the side faces the camera also sees
            pts = pts[pts[:, 2] > torch.quantile(pts[:, 2], 0.98) - self.target_top]
        x = torch.quantile(pts[:, 0], self.x_quantile)
        y = pts[:, 1].median()
        whole = torch.tensor(True)
        if self.target_width > 0.0:
            # The carried object may hide the middle of the patch (or all but one side of it):
            # its outer edges are still where they are, and its width is known.
            lo, hi = torch.quantile(pts[:, 1], 0.03), torch.quantile(pts[:, 1], 0.97)
            half = 0.5 * self.target_width
            one_side = torch.where(hi - p0[1] > p0[1] - lo, hi - half, lo + half)
            hidden_by_object = torch.abs(p0[1] - y) < self.target_width
            whole = hi - lo >= 0.8 * self.target_width
            y = torch.where(whole, 0.5 * (lo + hi), torch.where(hidden_by_object, one_side, y))
        return torch.stack([x, y, torch.full_like(x, self.target_z)]) + self.target_offset, torch.tensor(True), whole

    def phase_start(self, p0: torch.Tensor, F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(start point (3,), waypoints (3, 3)) from where the object is. Below the align height
        near the target the object only descends, straight over the target: the target estimate,
        not the noisier object estimate, sets the xy of every step. Once the object has been at
        the safe height (or within ``A_REACHED_M`` of A) it goes on via L, never back to A."""
        L = F + torch.tensor([0.0, 0.0, self.align_dz], dtype=F.dtype)
        near = torch.all(torch.abs(p0[:2] - F[:2]) < self.descend_box)
        descending = near & (p0[2] < L[2] - 0.02)
        at_a = torch.linalg.vector_norm(p0 - self.approach) < self.a_reached
        self.was_safe.copy_(self.was_safe | at_a | (p0[2] >= (L[2] - 0.02 if self.safe_z is None else self.safe_z)))
        safe = self.was_safe
        via_a = torch.stack([self.approach, L, F])
        via_l = torch.stack([L, L, F])
        down = torch.stack([F, F, F])
        far = ~torch.all(torch.abs(p0[:2] - F[:2]) < 2 * self.descend_box)
        held = torch.stack([p0[0], p0[1], torch.maximum(p0[2], L[2])])
        start = torch.where(descending, torch.stack([F[0], F[1], p0[2]]),
                            torch.where(safe & far & torch.tensor(self.hold_align), held, p0))
        return start, torch.where(descending, down, torch.where(safe, via_l, via_a))

    def sample(self, p0: torch.Tensor, wps: torch.Tensor) -> torch.Tensor:
        """Points (T, 3) at arc length k * step along p0 -> wps[0] -> wps[1] -> wps[2]."""
        pts = torch.cat([p0.unsqueeze(0), wps])  # (4, 3)
        seg = torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=1)  # (3,)
        cum = torch.cat([torch.zeros(1, dtype=seg.dtype), torch.cumsum(seg, 0)])  # (4,)
        s = torch.arange(self.horizon, dtype=p0.dtype) * self.step_m
        s = torch.clamp(s, max=cum[-1])
        i = torch.clamp(torch.searchsorted(cum[1:].contiguous(), s.contiguous()), max=2)  # (T,)
        frac = (s - cum[i]) / torch.clamp(seg[i], min=1e-9)
        return pts[i] + frac.clamp(0.0, 1.0).unsqueeze(1) * (pts[i + 1] - pts[i])

    def orientations(self, p: torch.Tensor, F: torch.Tensor) -> torch.Tensor:
        """rot6d (T, 6): tilt about the object x axis growing from L to F."""
        frac = torch.clamp(1.0 - torch.linalg.vector_norm(p - F, dim=1) / max(self.align_dz, 1e-6), 0.0, 1.0)
        a = frac * self.tilt
        one, zero = torch.ones_like(a), torch.zeros_like(a)
        return torch.stack([one, zero, zero, zero, torch.cos(a), torch.sin(a)], dim=1)

    def head(self, target_seen: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        k = torch.arange(self.horizon, dtype=dtype)
        move = (~target_seen) & torch.tensor(self.active)
        ang = k * self.orbit_step * move.to(dtype)  # (T,)
        w = self.orbit_axis.unsqueeze(0) * ang.unsqueeze(1)  # (T, 3) axis-angle
        R = torch.linalg.matrix_exp(_skew(w))  # (T, 3, 3)
        t = self.orbit_centre - R @ self.orbit_centre  # (T, 3)
        t = t + self.orbit_axis.unsqueeze(0) * (k * self.lift_step * move.to(dtype)).unsqueeze(1)  # rise along the axis
        return torch.cat([t, R[:, :, 0], R[:, :, 1]], dim=1)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        xyz, rgb = points[0, :, :3], points[0, :, 3:6]  # (N, 3) world, (N, 3) rgb01
        p0, _ = self.estimate_object(xyz, rgb)
        F_obs, seen, whole = self.estimate_target(xyz, rgb, p0)
        # Memory: the newest estimate from a whole view taken while the object could not hide
        # the target (not down near it). Once inserted, the object covers most of its patch. A
        # partial view steers the object but the head searches on for a whole one.
        near = torch.all(torch.abs(p0[:2] - F_obs[:2]) < 2 * self.descend_box)
        clear = seen & whole & ~(near & (p0[2] < F_obs[2] + self.align_dz - 0.02))
        self.mem_target.copy_(torch.where(clear, F_obs, self.mem_target))
        self.has_mem.copy_(self.has_mem | clear)
        F = torch.where(self.has_mem, self.mem_target, torch.where(seen, F_obs, self.nominal))
        self.views.copy_(self.views + clear.to(self.views.dtype))
        target_seen = self.views >= self.reveal_views  # (views >= 1 implies has_mem)
        start, wps = self.phase_start(p0, F)
        p = self.sample(start, wps)  # (T, 3)
        obj = torch.cat([p, self.orientations(p, F)], dim=1)  # (T, 9)
        head = self.head(target_seen, points.dtype)  # (T, 9)
        # placed: within tol in height and 2 tol sideways (the object estimate is noisier in xy)
        err = torch.maximum(torch.abs(F[2] - p0[2]) / self.tol, torch.linalg.vector_norm(F[:2] - p0[:2]) / (2 * self.tol))
        terminate = torch.sigmoid((1.0 - err) / 0.25).reshape(1)
        return obj.unsqueeze(0), head.unsqueeze(0), terminate


def _skew(w: torch.Tensor) -> torch.Tensor:
    """(T, 3) -> (T, 3, 3) cross-product matrices."""
    z = torch.zeros_like(w[:, 0])
    return torch.stack([torch.stack([z, -w[:, 2], w[:, 1]], 1), torch.stack([w[:, 2], z, -w[:, 0]], 1),
                        torch.stack([-w[:, 1], w[:, 0], z], 1)], 1)


def task_metadata(task: TaskSpec, active_vision: bool):
    from agrt.policy.metadata import ObservationSpec, PolicyMetadata

    p = task.policy
    variant = "active" if active_vision else "fixed-head"
    return PolicyMetadata(
        name=f"reference-{task.name}-{variant}", horizon=HORIZON, dt_s=DT_S,
        observation=ObservationSpec(crop_min_m=p.crop_min_m, crop_max_m=p.crop_max_m, voxel_size_m=0.005,
                                    max_points=8192, min_points=200),
        termination_threshold=0.5,
        producer=f"agrt.tasks.reference_policy task={task.name} {variant} (no learned weights)")


def save_task_policy(task: TaskSpec, out, active_vision: bool = True):
    """Export the task's reference policy (or its fixed-head variant) as a policy file."""
    from agrt.policy.loader import save_policy

    return save_policy(TaskPolicy(task, active_vision).eval(), out, task_metadata(task, active_vision))
