"""Depth -> camera points -> world points -> crop -> voxel downsample -> policy input.

All vectorised. :func:`backproject_in_box` is the hot path: back-projection fused with the
crop, on a pixel region, world z first (the table below a crop box drops out before anything
else is computed), float32 throughout. Voxel downsampling packs integer voxel coordinates into one int64 key and
uses ``torch.unique`` (facts/apis.md §6: ~20x faster than ``np.unique(axis=0)``, which also
holds the GIL for ~200 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from agrt.errors import PerceptionError


@dataclass
class PixelGrid:
    """Precomputed normalised pixel rays for one camera: x = (u - cx)/fx, y = (v - cy)/fy."""

    xn: np.ndarray  # (H, W) float32
    yn: np.ndarray  # (H, W) float32

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> "PixelGrid":
        u = (np.arange(width, dtype=np.float32) - K[0, 2]) / K[0, 0]
        v = (np.arange(height, dtype=np.float32) - K[1, 2]) / K[1, 1]
        xn, yn = np.meshgrid(u, v)
        return cls(xn.astype(np.float32), yn.astype(np.float32))


def backproject(
    depth_m: np.ndarray, rgb: np.ndarray, grid: PixelGrid, z_min_m: float, z_max_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Valid depth pixels -> camera-frame points (N, 3) float32 and colours (N, 3) in [0, 1]."""
    if depth_m.shape != grid.xn.shape:
        raise PerceptionError(f"depth shape {depth_m.shape} does not match the camera grid {grid.xn.shape}")
    if rgb.shape[:2] != depth_m.shape or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PerceptionError(f"rgb shape {rgb.shape} does not match depth {depth_m.shape} x 3")
    valid = (depth_m > z_min_m) & (depth_m < z_max_m)
    z = depth_m[valid]
    pts = np.stack([grid.xn[valid] * z, grid.yn[valid] * z, z], axis=1)
    cols = rgb[valid].astype(np.float32) * (1.0 / 255.0)
    return pts.astype(np.float32, copy=False), cols


def backproject_in_box(
    depth_m: np.ndarray, rgb: np.ndarray, grid: PixelGrid, T_world_cam: np.ndarray, box_min: np.ndarray,
    box_max: np.ndarray, z_min_m: float, z_max_m: float, rows: slice = slice(None), cols: slice = slice(None),
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Pixels ``[rows, cols]`` with depth in ``(z_min_m, z_max_m)`` whose world point lies in the
    box -> (world points (N, 3) float32, colours (N, 3) in [0, 1], valid pixels, pixels looked at).

    The same points as :func:`backproject` then :func:`to_world_and_crop`, without building the
    camera cloud: a world coordinate is ``z * (R_i . ray) + t_i`` and ``R_i . ray`` is a sum of a
    per-column and a per-row term, so no (N, 3) product (and no BLAS, see to_world_and_crop)."""
    if depth_m.shape != grid.xn.shape:
        raise PerceptionError(f"depth shape {depth_m.shape} does not match the camera grid {grid.xn.shape}")
    if rgb.shape[:2] != depth_m.shape or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PerceptionError(f"rgb shape {rgb.shape} does not match depth {depth_m.shape} x 3")
    R = T_world_cam[:3, :3].astype(np.float32)
    t = T_world_cam[:3, 3].astype(np.float32)
    u = grid.xn[0, cols]  # (w,) normalised x of the columns
    v = grid.yn[rows, 0]  # (h,)
    z = np.ascontiguousarray(depth_m[rows, cols])  # (h, w)
    zw = z * (R[2, 0] * u[None, :] + (R[2, 1] * v + R[2, 2])[:, None]) + t[2]
    valid = (z > z_min_m) & (z < z_max_m)
    n_valid = int(np.count_nonzero(valid))
    idx = np.flatnonzero(valid & (zw >= box_min[2]) & (zw <= box_max[2]))  # (M,) into the region
    zs = z.ravel()[idx]
    ri, ci = np.divmod(idx, z.shape[1])
    xs, ys = u[ci] * zs, v[ri] * zs  # camera x, y
    xw = R[0, 0] * xs + R[0, 1] * ys + R[0, 2] * zs + t[0]
    yw = R[1, 0] * xs + R[1, 1] * ys + R[1, 2] * zs + t[1]
    keep = (xw >= box_min[0]) & (xw <= box_max[0]) & (yw >= box_min[1]) & (yw <= box_max[1])
    pw = np.stack([xw[keep], yw[keep], zw.ravel()[idx[keep]]], axis=1)
    rr, cc = np.arange(depth_m.shape[0])[rows], np.arange(depth_m.shape[1])[cols]
    pix = rr[ri[keep]] * depth_m.shape[1] + cc[ci[keep]]  # flat indices into the full image
    cw = rgb.reshape(-1, 3)[pix].astype(np.float32) * np.float32(1.0 / 255.0)
    return pw, cw, n_valid, z.size


def to_world_and_crop(
    pts_cam: np.ndarray, cols: np.ndarray, T_world_cam: np.ndarray, box_min: np.ndarray, box_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Map (N, 3) camera points to world and keep those inside the axis-aligned crop box.

    Written out per axis on columns: a (N, 3) @ (3, 3) product goes to BLAS, whose thread pool
    fights torch's right after a voxel step (measured 57-69 ms instead of ~2 ms here), and
    ``np.all(axis=1)`` over (N, 3) is several times slower than three column masks.
    """
    R = T_world_cam[:3, :3].astype(np.float32)
    t = T_world_cam[:3, 3].astype(np.float32)
    x, y, z = pts_cam[:, 0], pts_cam[:, 1], pts_cam[:, 2]
    keep = np.ones(len(pts_cam), dtype=bool)
    world = []
    for i in range(3):
        w = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i]
        keep &= (w >= box_min[i]) & (w <= box_max[i])
        world.append(w)
    pw = np.stack([w[keep] for w in world], axis=1)
    return pw, cols[keep]


def voxel_downsample(pts: np.ndarray, cols: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel (the centroid of its points and their mean colour)."""
    if len(pts) == 0:
        return pts, cols
    if voxel_m <= 0:
        raise PerceptionError(f"voxel size must be > 0 m, got {voxel_m}")
    p = torch.from_numpy(np.ascontiguousarray(pts))
    c = torch.from_numpy(np.ascontiguousarray(cols))
    ijk = torch.floor(p / voxel_m).to(torch.int64)
    ijk -= ijk.min(dim=0).values
    if int(ijk.max()) >= (1 << 21):
        raise PerceptionError(f"cloud extent too large for voxel {voxel_m} m (> 2^21 voxels per axis)")
    key = (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]
    _, inv, counts = torch.unique(key, return_inverse=True, return_counts=True)
    n = counts.numel()
    feat = torch.cat([p, c], dim=1)
    acc = torch.zeros((n, 6), dtype=feat.dtype).index_add_(0, inv, feat)
    acc /= counts.unsqueeze(1).to(feat.dtype)
    out = acc.numpy()
    return out[:, :3].copy(), out[:, 3:].copy()


def subsample(pts: np.ndarray, cols: np.ndarray, max_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic random subset of at most ``max_points`` (same seed -> same subset)."""
    if len(pts) <= max_points:
        return pts, cols
    idx = np.random.default_rng(seed).choice(len(pts), size=max_points, replace=False)
    idx.sort()
    return pts[idx], cols[idx]
