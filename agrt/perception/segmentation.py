"""Sphere segmentation for the world calibration (DESIGN §1): image -> blobs with sub-pixel
centroids.

``SphereSegmenter`` is the pluggable interface (a learned model can implement it: produce a
mask, then call :func:`blobs_from_mask`). ``ColourSegmenter`` is the default: HSV thresholds
around the configured sphere colour. Hue and saturation do not change when the light dims
(all channels scale together), so the mask, and with it the centroid, does not shrink the way
a raw RGB distance or a brightness threshold does; only a low floor on value is kept to drop
black pixels whose hue is noise.
"""

from __future__ import annotations

import abc
import colorsys
from dataclasses import dataclass

import cv2
import numpy as np

from agrt.errors import PerceptionError


@dataclass(frozen=True)
class BlobLimits:
    """Which connected components count as sphere candidates."""

    min_area_px: int = 20
    max_area_px: int = 60000
    min_axis_ratio: float = 0.6  # minor / major axis of the moment ellipse (1 = circle)
    min_fill_ratio: float = 0.85  # pixel area / area of the moment ellipse (1 = filled ellipse)
    max_fill_ratio: float = 1.15


@dataclass(frozen=True)
class Blob:
    """One connected component of a sphere mask, in pixels (u right, v down, pixel centres at
    integer coordinates as in OpenCV)."""

    area_px: int
    u_px: float  # sub-pixel centroid (mask moments)
    v_px: float
    bbox: tuple[int, int, int, int]  # (u0, v0, width, height)
    mean_rgb: tuple[float, float, float]  # in [0, 1]
    axis_ratio: float  # minor / major axis of the moment ellipse
    fill_ratio: float  # area / (pi * a * b) of the moment ellipse
    touches_border: bool
    reject_reason: str = ""  # empty for a candidate; else why it is not one

    @property
    def radius_px(self) -> float:
        """Equivalent radius sqrt(area / pi)."""
        return float(np.sqrt(self.area_px / np.pi))

    @property
    def ok(self) -> bool:
        return not self.reject_reason

    def describe(self) -> str:
        s = f"({self.u_px:.1f}, {self.v_px:.1f}) r={self.radius_px:.1f}px"
        return s + (f" [{self.reject_reason}]" if self.reject_reason else "")


class SphereSegmenter(abc.ABC):
    """Image -> sphere blobs. Implementations must be pure functions of the image."""

    @abc.abstractmethod
    def segment(self, rgb: np.ndarray) -> list[Blob]:
        """Sphere candidates of an (H, W, 3) uint8 RGB image (only blobs with ``ok``)."""

    def segment_all(self, rgb: np.ndarray) -> list[Blob]:
        """Candidates and rejected components (with ``reject_reason``), for diagnostics.
        The default knows only the candidates."""
        return self.segment(rgb)

    def describe(self) -> str:
        return type(self).__name__


def _opencv_hue(colour_rgb) -> tuple[float, float, float]:
    """(hue in OpenCV units [0, 180), saturation [0, 1], value [0, 1]) of an RGB colour."""
    h, s, v = colorsys.rgb_to_hsv(*(float(c) for c in colour_rgb))
    return 180.0 * h, s, v


class ColourSegmenter(SphereSegmenter):
    """HSV thresholds around ``colour_rgb``, morphological cleanup, connected components with
    area limits and a shape check (moment-ellipse axis and fill ratios)."""

    def __init__(self, colour_rgb=(1.0, 0.45, 0.0), hue_tol_deg: float = 12.0, sat_min: float = 0.55,
                 val_min: float = 0.10, limits: BlobLimits | None = None, kernel_px: int = 3):
        hue, sat, _ = _opencv_hue(colour_rgb)
        if sat < 0.2:
            raise PerceptionError(f"sphere colour {tuple(colour_rgb)} has saturation {sat:.2f} < 0.2: "
                                  "a hue threshold cannot segment a grey sphere")
        if not (0 < hue_tol_deg <= 90 and 0 <= sat_min < 1 and 0 <= val_min < 1):
            raise PerceptionError(f"bad HSV thresholds: hue_tol_deg={hue_tol_deg} (0, 90], "
                                  f"sat_min={sat_min} [0, 1), val_min={val_min} [0, 1)")
        self.colour_rgb = tuple(float(c) for c in colour_rgb)
        self.hue_cv = hue
        self.hue_tol_cv = hue_tol_deg / 2.0  # OpenCV hue is degrees / 2
        self.sat_min_u8 = 255.0 * sat_min
        self.val_min_u8 = 255.0 * val_min
        self.limits = limits or BlobLimits()
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px))

    def describe(self) -> str:
        return (f"ColourSegmenter(rgb={self.colour_rgb}, hue {2 * self.hue_cv:.0f}±{2 * self.hue_tol_cv:.0f} deg, "
                f"sat>={self.sat_min_u8 / 255:.2f}, val>={self.val_min_u8 / 255:.2f})")

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W) uint8 0/255 mask of sphere-coloured pixels after opening and closing."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceptionError(f"segmentation needs an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)  # H in [0, 180), S, V in [0, 255]
        dh = np.abs(hsv[..., 0].astype(np.float32) - np.float32(self.hue_cv))
        dh = np.minimum(dh, 180.0 - dh)  # hue is circular
        m = (dh <= self.hue_tol_cv) & (hsv[..., 1] >= self.sat_min_u8) & (hsv[..., 2] >= self.val_min_u8)
        m = m.astype(np.uint8) * 255
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
        return cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel)

    def segment_all(self, rgb: np.ndarray) -> list[Blob]:
        return blobs_from_mask(self.mask(rgb), rgb, self.limits)

    def segment(self, rgb: np.ndarray) -> list[Blob]:
        return [b for b in self.segment_all(rgb) if b.ok]


def blobs_from_mask(mask: np.ndarray, rgb: np.ndarray, limits: BlobLimits) -> list[Blob]:
    """Blob statistics of every outer component of a (H, W) mask (holes, e.g. specular
    highlights, are filled), sorted by decreasing area; rejected ones carry the reason."""
    contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h, w = mask.shape
    blobs = []
    for c in contours:
        u0, v0, bw, bh = cv2.boundingRect(c)
        filled = np.zeros((bh, bw), np.uint8)
        cv2.drawContours(filled, [c], -1, 1, thickness=cv2.FILLED, offset=(-u0, -v0))
        blobs.append(_blob_stats(filled, (u0, v0, bw, bh), rgb, limits, (w, h)))
    return sorted(blobs, key=lambda b: -b.area_px)


def _blob_stats(filled: np.ndarray, bbox, rgb: np.ndarray, limits: BlobLimits, size_wh) -> Blob:
    """Moments of one filled component (bh, bw) whose box is ``bbox`` in the image."""
    u0, v0, bw, bh = bbox
    vv, uu = np.nonzero(filled)  # (M,) each
    area = int(uu.size)
    touches = u0 == 0 or v0 == 0 or u0 + bw >= size_wh[0] or v0 + bh >= size_wh[1]
    if area == 0:
        return Blob(0, u0, v0, bbox, (0.0, 0.0, 0.0), 0.0, 0.0, touches, "empty")
    u_c, v_c = float(uu.mean()) + u0, float(vv.mean()) + v0
    # Second moments of the pixel squares (+1/12 each: a pixel is a unit square, not a point).
    cov = np.cov(np.stack([uu, vv]).astype(float), bias=True) + np.eye(2) / 12.0 if area > 1 else np.eye(2) / 12.0
    lam = np.clip(np.linalg.eigvalsh(cov), 1e-12, None)  # ascending
    axis_ratio = float(np.sqrt(lam[0] / lam[1]))
    fill = float(area / (4.0 * np.pi * np.sqrt(lam[0] * lam[1])))  # filled ellipse: cov = diag(a^2, b^2) / 4
    mean_rgb = tuple(float(x) for x in rgb[vv + v0, uu + u0].mean(axis=0) / 255.0)
    reason = _reject_reason(area, axis_ratio, fill, touches, limits)
    return Blob(area, u_c, v_c, (u0, v0, bw, bh), mean_rgb, axis_ratio, fill, touches, reason)


def _reject_reason(area: int, axis_ratio: float, fill: float, touches: bool, lim: BlobLimits) -> str:
    if area < lim.min_area_px:
        return f"area {area} < {lim.min_area_px} px"
    if area > lim.max_area_px:
        return f"area {area} > {lim.max_area_px} px"
    if touches:
        return "touches the image border (truncated)"
    if axis_ratio < lim.min_axis_ratio:
        return f"elongated (axis ratio {axis_ratio:.2f} < {lim.min_axis_ratio}; merged or occluded spheres?)"
    if not lim.min_fill_ratio <= fill <= lim.max_fill_ratio:
        return f"not elliptic (fill {fill:.2f} outside [{lim.min_fill_ratio}, {lim.max_fill_ratio}])"
    return ""
