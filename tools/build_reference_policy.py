#!/usr/bin/env python
"""Build the reference policy: a hand-written, weight-free model of the book task's motion.

Scene (world = table frame, z up, table top at z = -0.02 m): three orange spheres (r = 0.02 m)
at (0, 0.18, 0), (0, 0, 0), (0.25, 0, 0); a blue box object (rgb (0.1, 0.3, 0.9),
0.05 x 0.05 x 0.12 m, upright, yaw 0), already grasped and lifted when the policy starts.

Behaviour, from the point cloud only:
- object points: chromaticity (rgb / sum) within 0.08 of the object's, brightness sum > 0.15; object centre
  p0 = ((min + max) / 2 in x and y, max_z - 0.06 in z) of those points (top face seen from above);
- no object (fewer than 20 object points): p0 = the centroid of the 16 highest points and the
  same goal-directed chunk with terminate from that p0. This is a *documented guess*, not a
  safe stop: the object is in the gripper, so the highest points are usually the object (or
  the gripper) and the chunk starts where the object already is. The runtime must reject a
  chunk whose first step is far from the object pose it knows from the arm (jump check);
- object trajectory, steps k = 0..T-1 (due at t_obs + k dt): p0 + d * min(1, k v dt / |d|), d = goal - p0, goal
  (0.15, -0.10, 0.12) m, v = 0.08 m/s; orientation constant identity (upright, yaw 0);
- head trajectory (relative to the head at t_obs): translation (0.25 |p_k - p0|, 0, 0) along the
  head x axis, identity rotation;
- terminate = sigmoid((0.02 - |goal - p0|) / 0.004).

Variants for fail-closed tests:
- ``--nan``: the object trajectory is NaN whenever the object is visible (finite on an empty
  scene, so the load-time warm-up passes and the per-chunk check has to catch it);
- ``--unreachable``: goal (0.65, 0.45, 0.55), approached at 1 m/s: inside the generous crop box /
  workspace but out of any arm's reach, so IK must reject the first chunk;
- ``--colliding``: goal (0.15, -0.10, -0.10), below the table top, approached at 0.3 m/s; the crop box min z is extended
  to -0.20 m so the output passes the workspace check and the collision check must reject it.

Usage: ``python tools/build_reference_policy.py --out book.pt [--format pt|pt2] [--nan]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt.policy.loader import save_policy  # noqa: E402
from agrt.policy.metadata import ObservationSpec, PolicyMetadata  # noqa: E402

OBJ_RGB = (0.1, 0.3, 0.9)
# Segmentation by chromaticity (rgb / (r + g + b)): invariant to shading and texture gain,
# which scale all three channels alike.
CHROMA_TOL = 0.08
MIN_BRIGHTNESS = 0.15  # r + g + b; darker pixels carry no reliable hue
MIN_OBJ_POINTS = 20
TOP_K_FALLBACK = 16
HALF_HEIGHT_M = 0.06
SPEED_M_S = 0.08
HORIZON, DT_S = 20, 0.1
GOALS_WORLD_M = {
    "book": (0.15, -0.10, 0.12),
    "unreachable": (0.65, 0.45, 0.55),
    "colliding": (0.15, -0.10, -0.10),
}
# The crop starts 1 cm above the table top (z = -0.02): the table itself carries no information
# for this task and would take most of the point budget.
CROP_MIN_M, CROP_MAX_M = (-0.2, -0.4, -0.01), (0.7, 0.5, 0.6)


class ReferencePolicy(nn.Module):
    """forward(points (1, N, 6)) -> obj (1, T, 9), head (1, T, 9), terminate (1,)."""

    def __init__(
        self,
        goal_world_m=GOALS_WORLD_M["book"],
        horizon: int = HORIZON,
        dt_s: float = DT_S,
        nan_when_visible: bool = False,
        speed_m_s: float = SPEED_M_S,
    ):
        super().__init__()
        self.register_buffer(
            "goal_world_m", torch.tensor(goal_world_m, dtype=torch.float32)
        )  # (3,)
        rgb0 = torch.tensor(OBJ_RGB, dtype=torch.float32)
        self.register_buffer("obj_chroma", rgb0 / rgb0.sum())  # (3,)
        self.register_buffer("rot6d_identity", torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))  # (6,)
        self.horizon = horizon
        self.step_m = speed_m_s * dt_s
        self.nan_when_visible = nan_when_visible
        self.chroma_tol = CHROMA_TOL  # TorchScript reads constants from attributes, not globals
        self.min_brightness = MIN_BRIGHTNESS
        self.min_obj_points = MIN_OBJ_POINTS
        self.top_k = TOP_K_FALLBACK
        self.half_height_m = HALF_HEIGHT_M

    def estimate_object(
        self, xyz_m: torch.Tensor, rgb: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Object centre (3,) in world and whether the object was seen (bool scalar)."""
        bright = rgb.sum(dim=1, keepdim=True)  # (N, 1)
        chroma = rgb / torch.clamp(bright, min=1e-6)  # (N, 3)
        mask = (torch.linalg.vector_norm(chroma - self.obj_chroma, dim=1) < self.chroma_tol) & (
            bright[:, 0] > self.min_brightness)  # (N,)
        sel = mask.unsqueeze(1)  # (N, 1)
        lo = torch.where(sel, xyz_m, torch.full_like(xyz_m, 1e6)).amin(dim=0)  # (3,)
        hi = torch.where(sel, xyz_m, torch.full_like(xyz_m, -1e6)).amax(dim=0)  # (3,)
        centre = torch.cat([(lo[:2] + hi[:2]) * 0.5, hi[2:] - self.half_height_m])  # (3,)
        top = torch.topk(xyz_m[:, 2], self.top_k).indices  # (k,)
        fallback = xyz_m[top].mean(dim=0)  # (3,)
        seen = mask.sum() >= self.min_obj_points
        return torch.where(seen, centre, fallback), seen

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        xyz_m, rgb = points[0, :, :3], points[0, :, 3:6]  # (N, 3) world, (N, 3) rgb01
        p0, seen = self.estimate_object(xyz_m, rgb)  # (3,)
        d = self.goal_world_m - p0  # (3,)
        dist_m = torch.linalg.vector_norm(d)
        k = torch.arange(0, self.horizon, dtype=points.dtype, device=points.device)  # (T,) step k due at t_obs + k dt
        frac = torch.clamp(k * self.step_m / torch.clamp(dist_m, min=1e-9), max=1.0)  # (T,)
        p = p0 + frac.unsqueeze(1) * d  # (T, 3) world
        rot = self.rot6d_identity.expand(self.horizon, 6)  # (T, 6)
        obj = torch.cat([p, rot], dim=1)  # (T, 9)
        if self.nan_when_visible:
            obj = torch.where(seen, torch.full_like(obj, float("nan")), obj)
        head_x_m = 0.25 * torch.linalg.vector_norm(p - p0, dim=1, keepdim=True)  # (T, 1)
        head_xyz = torch.cat(
            [head_x_m, torch.zeros_like(head_x_m), torch.zeros_like(head_x_m)], dim=1
        )
        head = torch.cat([head_xyz, rot], dim=1)  # (T, 9) relative to the head at t_obs
        terminate = torch.sigmoid((0.02 - dist_m) / 0.004).reshape(1)  # (1,)
        return obj.unsqueeze(0), head.unsqueeze(0), terminate


def reference_metadata(
    variant: str = "book", fixed_num_points: int | None = None
) -> PolicyMetadata:
    """Metadata of a variant ("book", "nan", "unreachable", "colliding")."""
    crop_min = (CROP_MIN_M[0], CROP_MIN_M[1], -0.2) if variant == "colliding" else CROP_MIN_M
    return PolicyMetadata(
        name="reference-book" if variant == "book" else f"reference-book-{variant}",
        horizon=HORIZON,
        dt_s=DT_S,
        observation=ObservationSpec(
            crop_min_m=crop_min,
            crop_max_m=CROP_MAX_M,
            voxel_size_m=0.005,
            max_points=8192,
            min_points=200,
        ),
        termination_threshold=0.5,
        fixed_num_points=fixed_num_points,
        producer=f"tools/build_reference_policy.py variant={variant} (no learned weights)",
    )


def build_reference_module(variant: str = "book") -> ReferencePolicy:
    if variant not in ("book", "nan", "unreachable", "colliding"):
        raise ValueError(f"unknown variant {variant!r}")
    goal = GOALS_WORLD_M.get(variant, GOALS_WORLD_M["book"])
    # The unreachable (1 m/s) and colliding (0.3 m/s, within the joint speed limits) variants
    # reach their goals inside the very first chunk, so the preflight must refuse them before
    # the policy moves anything.
    speed = {"unreachable": 1.0, "colliding": 0.3}.get(variant, SPEED_M_S)
    return ReferencePolicy(goal_world_m=goal, nan_when_visible=variant == "nan", speed_m_s=speed).eval()


def build_reference_policy(
    out: str | Path, variant: str = "book", fixed_num_points: int | None = None
) -> PolicyMetadata:
    """Build and save a variant; the format follows the suffix (.pt or .pt2)."""
    meta = reference_metadata(variant, fixed_num_points)
    return save_policy(build_reference_module(variant), out, meta)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output file (.pt or .pt2)")
    ap.add_argument("--format", choices=("pt", "pt2"), help="default: from the --out suffix")
    group = ap.add_mutually_exclusive_group()
    for flag in ("nan", "unreachable", "colliding"):
        group.add_argument(
            f"--{flag}", action="store_true", help=f"build the '{flag}' test variant"
        )
    args = ap.parse_args(argv)
    out = args.out.with_suffix("." + args.format) if args.format else args.out
    variant = next((v for v in ("nan", "unreachable", "colliding") if getattr(args, v)), "book")
    meta = build_reference_policy(out, variant)
    print(f"wrote {out} ({meta.name}, content_hash {meta.content_hash[:12]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
