"""One frame + the neck's joint state at exposure time -> the policy's world point cloud.

Only the image region that can see the crop box is looked at (:mod:`agrt.perception.roi`); the
same region, from :meth:`WorldCloudBuilder.depth_roi`, bounds the stereo matcher's work.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from agrt import timing
from agrt.errors import PerceptionError
from agrt.perception.cloud import PixelGrid, backproject_in_box, subsample, voxel_downsample
from agrt.perception.roi import ROI_MARGIN_M, DepthRoi, crop_roi

# The depth step computes its region from the neck state known when the frame arrives (held up
# to 20 ms past the newest sample); the cloud later uses the state interpolated at exposure. At
# the head-speed gates (0.5 m/s, 1.5 rad/s) 20 ms moves a point 0.8 m away by ~3.4 cm, so the
# depth region gets this margin, the cloud's own region ROI_MARGIN_M: the latter lies inside.
DEPTH_ROI_MARGIN_M = 0.05


@dataclass
class CloudSpec:
    """What the policy wants (from its metadata): world crop box, voxel size, point budget."""

    crop_min_m: np.ndarray  # (3,)
    crop_max_m: np.ndarray  # (3,)
    voxel_size_m: float
    max_points: int
    min_points: int
    min_valid_ratio: float = 0.05  # depth quality gate: fraction of pixels with depth
    fuse_frames: int = 1  # world clouds of the last K frames are merged before voxelisation
    fuse_max_age_s: float = 1.0  # older frames never enter a fused cloud
    # Back-projection samples every s-th pixel, s = ceil(width / cloud_width_px): a 1280 px frame
    # is sampled as densely as a 672 px (ZED VGA) one, whose pixels at 0.8 m (2.2 mm) are already
    # under half a 5 mm voxel; its depth is matched at that width anyway (rig depth max_width_px).
    cloud_width_px: int = 700


@dataclass
class Observation:
    t_obs_ns: int  # exposure time of the frame
    points: np.ndarray  # (N, 6) float32: world xyz (m) + rgb in [0, 1]
    T_world_cam: np.ndarray  # (4, 4) at exposure time
    T_world_head: np.ndarray  # (4, 4) at exposure time
    q_neck_rad: np.ndarray
    stats: dict[str, float] = field(default_factory=dict)


class QualityGateError(PerceptionError):
    """The frame is usable but too poor to act on: the step is skipped, the reason counted."""


class WorldCloudBuilder:
    """Builds observations. ``fk_neck(q) -> T_world_pflange`` is the neck's forward kinematics
    in world (T_world_pbase already applied); the fixed transforms come from the rig."""

    def __init__(self, fk_neck, T_pflange_head: np.ndarray, T_head_cam: np.ndarray, spec: CloudSpec,
                 z_min_m: float = 0.1, z_max_m: float = 3.0):
        self.fk_neck = fk_neck
        self.T_pflange_head = T_pflange_head
        self.T_pflange_cam = T_pflange_head @ T_head_cam  # (4, 4)
        self.spec = spec
        self.z_min_m, self.z_max_m = z_min_m, z_max_m
        self._grid: PixelGrid | None = None
        self._grid_key: tuple | None = None
        self._recent: deque = deque(maxlen=max(1, spec.fuse_frames))  # (t_ns, points, colours)

    def _fuse(self, t_ns: int, pw: np.ndarray, cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Merge with the last ``fuse_frames - 1`` frames' world points (all in world, so no
        re-registration); frames older than ``fuse_max_age_s`` are dropped."""
        self._n_fused = 1
        if self.spec.fuse_frames <= 1:
            return pw, cw
        self._recent.append((t_ns, pw, cw))
        oldest = t_ns - int(self.spec.fuse_max_age_s * 1e9)
        parts = [(p, c) for t, p, c in self._recent if t >= oldest]
        self._n_fused = len(parts)
        return np.concatenate([p for p, _ in parts]), np.concatenate([c for _, c in parts])

    def _grid_for(self, K: np.ndarray, w: int, h: int) -> PixelGrid:
        key = (w, h, *np.round(K.ravel(), 6))
        if key != self._grid_key:
            self._grid, self._grid_key = PixelGrid.from_K(K, w, h), key
        return self._grid

    def depth_roi(self, K: np.ndarray, width: int, height: int, q_neck_rad: np.ndarray,
                  margin_m: float = DEPTH_ROI_MARGIN_M) -> DepthRoi:
        """The image region (pixels) that can see the crop box, inflated by
        ``margin_m``, from the camera pose at ``q_neck_rad``: what the depth step must cover.
        QualityGateError when none can: the step is skipped."""
        return self._roi(K, width, height, self.fk_neck(q_neck_rad) @ self.T_pflange_cam, margin_m)

    def _roi(self, K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray,
             margin_m: float = ROI_MARGIN_M) -> DepthRoi:
        roi = crop_roi(K, width, height, T_world_cam, self.spec.crop_min_m, self.spec.crop_max_m,
                       self.z_min_m, self.z_max_m, margin_m)
        if roi is None:
            lo, hi = np.round(self.spec.crop_min_m, 3).tolist(), np.round(self.spec.crop_max_m, 3).tolist()
            raise QualityGateError(f"crop box {lo}..{hi} m (world) is not in view: no pixel of the "
                                   f"{width}x{height} camera sees it at depths {self.z_min_m}..{self.z_max_m} m")
        return roi

    def build(self, t_obs_ns: int, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
              q_neck_rad: np.ndarray, point_filter=None) -> Observation:
        """``point_filter(points_world (N, 3)) -> keep (N,)``: e.g. removal of points on the
        robots at the exposure time (agrt.perception.robot_filter). Raises QualityGateError
        (a skipped step) when the crop box is out of view or the depth or points are too few."""
        t0 = timing.perf_s()
        T_world_pflange = self.fk_neck(q_neck_rad)
        T_world_cam = T_world_pflange @ self.T_pflange_cam
        h, w = depth_m.shape
        if rgb.shape[:2] != (h, w):
            raise PerceptionError(f"rgb shape {rgb.shape} does not match depth {depth_m.shape} x 3")
        roi = self._roi(K, w, h, T_world_cam)
        s = max(1, -(-w // self.spec.cloud_width_px))
        rows, cols = slice(roi.row0, roi.row1, s), slice(roi.col0, roi.col1, s)
        pw, cw, n_valid, n_px = backproject_in_box(depth_m, rgb, self._grid_for(K, w, h), T_world_cam,
                                                    self.spec.crop_min_m, self.spec.crop_max_m,
                                                    self.z_min_m, self.z_max_m, rows, cols)
        valid_ratio = n_valid / float(max(1, n_px))  # over the pixels that can see the crop box
        t1 = timing.perf_s()
        if valid_ratio < self.spec.min_valid_ratio:
            raise QualityGateError(
                f"depth validity {valid_ratio:.1%} (of the {n_px} sampled pixels that can see the crop box) "
                f"below the gate {self.spec.min_valid_ratio:.0%}"
            )
        n_crop = len(pw)
        if point_filter is not None and n_crop:
            keep = point_filter(pw)
            pw, cw = pw[keep], cw[keep]
        n_kept = len(pw)
        pw, cw = self._fuse(t_obs_ns, pw, cw)
        pv, cv = voxel_downsample(pw, cw, self.spec.voxel_size_m)
        pv, cv = subsample(pv, cv, self.spec.max_points, seed=t_obs_ns % (2**32))
        t2 = timing.perf_s()
        if len(pv) < self.spec.min_points:
            raise QualityGateError(
                f"only {len(pv)} points left in the crop box after voxelisation; the policy needs "
                f">= {self.spec.min_points}"
            )
        points = np.concatenate([pv, cv], axis=1).astype(np.float32, copy=False)
        stats = {"valid_ratio": valid_ratio, "n_crop": float(n_crop), "n_robot_removed": float(n_crop - n_kept),
                 "n_fused_frames": float(self._n_fused), "n_points": float(len(points)),
                 "roi_fraction": (roi.shape[0] * roi.shape[1]) / float(h * w), "pixel_step": float(s),
                 "backproject_ms": (t1 - t0) * 1e3, "crop_voxel_ms": (t2 - t1) * 1e3}
        return Observation(t_obs_ns, points, T_world_cam, T_world_pflange @ self.T_pflange_head,
                           np.asarray(q_neck_rad, float), stats)


def depth_roi_for_frames(builder: WorldCloudBuilder, history, latency_s: float):
    """``roi_for(frame) -> DepthRoi | None`` for :class:`agrt.perception.frames.StereoDepthInput`:
    the region of the crop box at the neck state of the frame's exposure in ``history``
    (JointStateHistory). None (the whole frame) when that state is not known yet or the box is
    out of view: the cloud step then decides, with its own error, and no depth is guessed."""

    def roi_for(frame):
        h, w = frame.shape
        try:
            q = history.at(frame.t_exposure_ns - int(latency_s * 1e9))
            return builder.depth_roi(frame.K, w, h, q)
        except PerceptionError:
            return None

    return roi_for
