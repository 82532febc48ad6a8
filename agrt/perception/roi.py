"""Where depth matters: the policy's world crop box seen from the camera, as an image region.

The box (world frame, inflated by a margin) is intersected with the rays of a coarse pixel grid
(slab test; a ray ``(x_n, y_n, 1)`` in ``cam`` has the camera depth ``z`` as its parameter);
the region is the bounding rectangle of the rays that meet it at a depth in ``[z_min_m,
z_max_m]``, grown by one grid step. The stereo matcher matches only there and the cloud builder
back-projects only there. It stays correct when the box is partly outside the view or around
the camera, and is ``None`` when nothing of the box is in view in that depth range.

The region's depth interval is not handed to the matcher as a narrower disparity search: see
``agrt.perception.depth._OpenCvEstimator`` for the measurement that rules it out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrt.errors import PerceptionError

ROI_MARGIN_M = 0.02  # box inflation: pose interpolation changes, sampling between grid rays, block size
ROI_STEP_PX = 8  # grid of sampled rays; a gap between samples is below the margin (2 cm ~ 14 px at 0.5 m, VGA)


@dataclass(frozen=True)
class DepthRoi:
    """Rows ``[row0, row1)`` and columns ``[col0, col1)`` of the full frame (pixels) whose rays
    can meet the crop box."""

    row0: int
    row1: int
    col0: int
    col1: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.row1 - self.row0, self.col1 - self.col0


def _ray_box_depths(xn: np.ndarray, yn: np.ndarray, T_world_cam: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Slab test of rays ``(xn, yn, 1)`` (cam) against the world box; (z_enter, z_exit) arrays."""
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    z_in = np.full(xn.shape, -np.inf)
    z_out = np.full(xn.shape, np.inf)
    for i in range(3):
        d = R[i, 0] * xn + R[i, 1] * yn + R[i, 2]  # world direction component per unit camera depth
        flat = np.abs(d) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo[i] - o[i]) / d, (hi[i] - o[i]) / d
        inside = (lo[i] <= o[i]) & (o[i] <= hi[i])  # a ray parallel to the slab: all or nothing
        z_in = np.maximum(z_in, np.where(flat, -np.inf if inside else np.inf, np.minimum(t1, t2)))
        z_out = np.minimum(z_out, np.where(flat, np.inf if inside else -np.inf, np.maximum(t1, t2)))
    return z_in, z_out


def _sample_axis(n: int, step: int) -> np.ndarray:
    return np.unique(np.append(np.arange(0, n, step), n - 1))


def crop_roi(K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray, box_min_m, box_max_m,
             z_min_m: float, z_max_m: float, margin_m: float = ROI_MARGIN_M,
             step_px: int = ROI_STEP_PX) -> DepthRoi | None:
    """The region of a ``width`` x ``height`` image (intrinsics ``K``) whose rays meet the world
    box ``[box_min_m, box_max_m]`` (m, inflated by ``margin_m``) at depths in ``[z_min_m,
    z_max_m]``; None when no ray does (box behind the camera, out of view, or out of range)."""
    lo = np.asarray(box_min_m, float) - margin_m
    hi = np.asarray(box_max_m, float) + margin_m
    if lo.shape != (3,) or not np.all(hi > lo):
        raise PerceptionError(f"crop box must have 3 coordinates with max > min, got {box_min_m}..{box_max_m}")
    us, vs = _sample_axis(width, step_px), _sample_axis(height, step_px)
    xn = ((us - K[0, 2]) / K[0, 0])[None, :]
    yn = ((vs - K[1, 2]) / K[1, 1])[:, None]
    z_in, z_out = _ray_box_depths(xn, yn, T_world_cam, lo, hi)  # (rows, cols) sampled
    z_in, z_out = np.maximum(z_in, z_min_m), np.minimum(z_out, z_max_m)
    hit = z_out >= z_in  # (rows, cols) sampled
    if not hit.any():
        return None
    rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
    # one sample step beyond the outermost hits: a ray between two samples may still meet the box
    row0, row1 = int(vs[max(rows[0] - 1, 0)]), int(vs[min(rows[-1] + 1, len(vs) - 1)]) + 1
    col0, col1 = int(us[max(cols[0] - 1, 0)]), int(us[min(cols[-1] + 1, len(us) - 1)]) + 1
    return DepthRoi(row0, row1, col0, col1)
