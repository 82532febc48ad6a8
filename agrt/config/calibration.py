"""Calibration settings (rig key ``calibration``): sphere detection, validation, drift."""

from __future__ import annotations

from pydantic import Field

from agrt.config.load import StrictModel


class CalibrationConfig(StrictModel):
    """Thresholds of sphere detection, validation and drift monitoring (rig key ``calibration``)."""

    enabled: bool = True  # False: use perception.T_world_base as given (calibrated elsewhere)
    recheck_every_n_frames: int = Field(default=5, ge=1, le=10000)  # drift check cadence

    hue_tol_deg: float = Field(default=12.0, gt=0, le=90)
    sat_min: float = Field(default=0.55, ge=0, lt=1)
    val_min: float = Field(default=0.10, ge=0, lt=1)
    min_blob_area_px: int = Field(default=20, ge=1)
    max_blob_area_px: int = Field(default=60000, ge=1)
    min_axis_ratio: float = Field(default=0.6, gt=0, le=1)
    row_tol_px: float = Field(default=2.0, gt=0, le=20)  # |v_left - v_right| of a matched pair
    size_tol: float = Field(default=0.3, gt=0, lt=1)  # |r_blob / r_expected(disparity) - 1|
    depth_min_m: float = Field(default=0.15, gt=0)
    depth_max_m: float = Field(default=3.0, gt=0)
    perspective_iters: int = Field(default=2, ge=0, le=10)
    angle_tol_deg: float = Field(default=3.0, gt=0, le=30)  # angle at b1 vs configured
    dist_tol_m: float = Field(default=0.005, gt=0, le=0.1)  # inter-sphere distances vs configured
    drift_pos_tol_m: float = Field(default=0.005, gt=0, le=0.2)  # per-sphere world position
    drift_rot_tol_deg: float = Field(default=1.0, gt=0, le=30)
    view_spread_tol_m: float = Field(default=0.008, gt=0, le=0.2)  # one view's T_world_pbase vs the mean
    view_spread_tol_deg: float = Field(default=1.0, gt=0, le=30)

    def segmenter(self, spec):
        """The default colour segmenter for ``spec`` (a rig SphereConfig)."""
        from agrt.perception.segmentation import BlobLimits, ColourSegmenter

        limits = BlobLimits(self.min_blob_area_px, self.max_blob_area_px, self.min_axis_ratio)
        return ColourSegmenter(spec.colour_rgb, self.hue_tol_deg, self.sat_min, self.val_min, limits)
