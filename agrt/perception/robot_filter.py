"""Remove cloud points that lie on the robots themselves (inside their collision shapes).

The policy was trained on human demonstrations: arms in its view are distractors it never saw.
Shapes come from our URDFs (capsule, box, sphere, cylinder), posed at the frame's exposure
time, inflated by ``margin_m`` to cover depth noise at the surface.
"""

from __future__ import annotations

import numpy as np

from agrt.geometry import inv_T


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """T @ pts per column (no BLAS call: its pool fights torch's, see cloud.to_world_and_crop)."""
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    return np.stack([R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)], axis=1)


def _inside(kind: str, p: np.ndarray, s, margin_m: float) -> np.ndarray:
    """Points (N, 3) in the shape frame -> bool (N,) inside the inflated primitive."""
    if kind == "box":
        h = np.asarray(s.size_m) / 2 + margin_m
        return (np.abs(p[:, 0]) <= h[0]) & (np.abs(p[:, 1]) <= h[1]) & (np.abs(p[:, 2]) <= h[2])
    r = s.radius_m + margin_m
    if kind == "sphere":
        return np.einsum("ij,ij->i", p, p) <= r * r
    half = s.length_m / 2
    if kind == "cylinder":
        return (np.abs(p[:, 2]) <= half + margin_m) & (p[:, 0] ** 2 + p[:, 1] ** 2 <= r * r)
    z = np.clip(p[:, 2], -half, half)  # capsule: distance to the axis segment
    return p[:, 0] ** 2 + p[:, 1] ** 2 + (p[:, 2] - z) ** 2 <= r * r


class RobotPointFilter:
    """``keep_mask(points_world, q_by_role) -> bool (N,)``: False for points on any arm."""

    def __init__(self, kin: dict, margin_m: float = 0.01):
        self.kin = kin
        self.margin_m = margin_m
        # role -> [(link index, shape)], fixed order of ArmKinematics.collision_links
        self._shapes = {r: [(i, s) for i, link in enumerate(k.collision_links)
                            for s in k.urdf.links[link].collisions] for r, k in kin.items()}

    def keep_mask(self, pts_world: np.ndarray, q_by_role: dict[str, np.ndarray],
                  keep_boxes: list[tuple[np.ndarray, tuple]] = ()) -> np.ndarray:
        """``keep_boxes``: (T_world_box, size_m) regions kept even inside a robot shape, e.g. the
        grasped object, which sits between the gripper's fingers. They are inflated by the same
        margin: stereo noise puts half the points of a thin object (a 12 mm slice) outside its
        exact box, and those inside the gripper's inflated shape would vanish."""
        keep = np.ones(len(pts_world), dtype=bool)
        for role, q in q_by_role.items():
            poses = self.kin[role].link_poses(q)  # (L, 4, 4) world
            for i, s in self._shapes[role]:
                p = _apply(inv_T(poses[i] @ s.T_link_shape), pts_world)
                keep &= ~_inside(s.kind, p, s, self.margin_m)
        for T_world_box, size in keep_boxes:
            keep |= _inside("box", _apply(inv_T(T_world_box), pts_world), _Box(size), self.margin_m)
        return keep


class _Box:
    def __init__(self, size_m):
        self.size_m = tuple(size_m)
