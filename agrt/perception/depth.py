"""Stereo depth: a rectified :class:`StereoFrame` -> metric depth along the optical axis.

One interface, :class:`DepthEstimator` (``estimate(frame, roi=None) -> DepthResult``), three kinds:

- ``sgbm`` (:class:`SgbmEstimator`, the default): OpenCV semi-global matching. ``mode="3way"``
  is 2-3x faster than full ``"sgbm"`` at the same accuracy (facts/apis.md §6); ``"hh"`` is the
  full two-pass 8-direction variant (slow, memory-heavy).
- ``bm`` (:class:`BmEstimator`): OpenCV block matching; fast, fewer valid pixels, breaks down at
  large disparity ranges on small images.
- ``torch`` (:class:`TorchStereoEstimator`): an exported learned network (FoundationStereo in the
  paper) with a JSON metadata entry; see the class docstring for the file contract.

Conventions (agrt.perception.stereo): the right camera sits at ``+baseline_m`` along the left
camera's x axis; disparity ``d = u_left - u_right = fx * B / z`` in pixels, ``z`` in metres.
Every result is at the frame's full resolution; invalid pixels have ``depth_m = 0``,
``disparity_px = 0`` and ``valid = False``. A pixel is valid only if the matcher produced a
disparity, it passes the left-right check (when enabled), its right-view match lies inside the
image (``u - d >= 0``), and its depth lies in ``[min_depth_m, max_depth_m]``.

Speed (tools/bench_perception.py): the OpenCV matchers take a region (the policy's crop box in
the image, agrt.perception.roi) and match only there, and can merge row pairs (``row_step``)
and cap the matching width (``max_width_px``); the rig default uses both.

Threads: the OpenCV matchers use OpenCV's pool, sized by ``cv2.setNumThreads`` (the process-wide
setting, 2 = all cores here); estimators never change it. ``3way`` scales with threads, full
``sgbm`` hardly does. Torch uses ``torch.set_num_threads``. An estimator holds a lock around its
matcher, so one instance may be shared by threads, but calls are serialised.
"""

from __future__ import annotations

import abc
import inspect
import io
import json
import math
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch
from pydantic import Field, ValidationError, model_validator

from agrt import timing
from agrt.config.load import StrictModel, format_validation_error
from agrt.errors import ConfigError, PerceptionError, PolicyError
from agrt.perception.roi import DepthRoi
from agrt.perception.stereo import StereoFrame
from agrt.policy.loader import check_pt2_pickle_free, load_program, serialize_program, resolve_device
from agrt.policy.metadata import METADATA_ENTRY, content_hash_of, open_archive

DISPARITY_SCALE = 16  # OpenCV matchers return int16 disparity x 16
SGBM_MODES = {
    "3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
    "sgbm": cv2.StereoSGBM_MODE_SGBM,
    "hh": cv2.StereoSGBM_MODE_HH,
}
LR_MAX_DIFF_PX = 1.0


@dataclass
class DepthResult:
    depth_m: np.ndarray  # (H, W) float32, z along the optical axis, 0 where invalid
    valid: np.ndarray  # (H, W) bool
    disparity_px: np.ndarray  # (H, W) float32, u_left - u_right, 0 where invalid
    timings_ms: dict[str, float] = field(default_factory=dict)  # stage -> ms, "total" included

    @property
    def valid_ratio(self) -> float:
        return float(self.valid.mean()) if self.valid.size else 0.0


class DepthEstimator(abc.ABC):
    """Rectified stereo pair -> depth. Blocking; the runtime calls it from a worker thread."""

    kind: str = ""

    @abc.abstractmethod
    def estimate(self, frame: StereoFrame, roi: DepthRoi | None = None) -> DepthResult:
        """Depth of ``frame`` (validated first). Raises PerceptionError on a malformed frame.
        ``roi``: where depth is needed (the policy's crop box in the image); an estimator may skip
        pixels outside it (they are then invalid), or ignore it."""


# ---------------------------------------------------------------- shared helpers


def disparities_for_range(fx_px: float, baseline_m: float, min_depth_m: float) -> int:
    """Disparity search range reaching ``min_depth_m``: ``fx * B / z_min``, rounded up to 16."""
    d_max_px = fx_px * baseline_m / min_depth_m
    return max(16, int(math.ceil(d_max_px / 16.0)) * 16)


def lr_consistent(disp_l_px: np.ndarray, disp_r_px: np.ndarray, max_diff_px: float = LR_MAX_DIFF_PX) -> np.ndarray:
    """Left-right check: left pixel u with disparity d must see ``d_R(u - d)`` within
    ``max_diff_px`` of d. Inputs (H, W) float32 (<= 0 = no match); returns (H, W) bool."""
    w = disp_l_px.shape[1]
    u = np.arange(w, dtype=np.float32)[None, :]  # (1, W)
    u_r = np.rint(u - disp_l_px).astype(np.int32)  # (H, W) matching column in the right view
    inside = (disp_l_px > 0) & (u_r >= 0)
    d_r = np.take_along_axis(disp_r_px, np.clip(u_r, 0, w - 1), axis=1)
    return inside & (np.abs(disp_l_px - d_r) <= max_diff_px)


def finish_depth(
    disp_px: np.ndarray, valid: np.ndarray, fx_px: float, baseline_m: float, min_depth_m: float, max_depth_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply the common validity rules; returns (depth_m, valid, disparity_px), all (H, W)."""
    w = disp_px.shape[1]
    u = np.arange(w, dtype=np.float32)[None, :]
    with np.errstate(invalid="ignore"):
        valid = valid & np.isfinite(disp_px) & (disp_px > 0) & (u - disp_px >= 0)
        # depth in [z_min, z_max]  <=>  disparity in [fx B / z_max, fx B / z_min]
        fb = np.float32(fx_px * baseline_m)
        valid &= (disp_px >= fb / np.float32(max_depth_m)) & (disp_px <= fb / np.float32(min_depth_m))
    disp = np.where(valid, disp_px, np.float32(0.0)).astype(np.float32, copy=False)
    depth = np.zeros_like(disp)
    np.divide(fb, disp, out=depth, where=valid)
    return depth, valid, disp


def _check_range(min_depth_m: float, max_depth_m: float) -> None:
    if not (0 < min_depth_m < max_depth_m < math.inf):
        raise ConfigError(f"depth range must satisfy 0 < min_depth_m < max_depth_m < inf, "
                          f"got [{min_depth_m}, {max_depth_m}] m")


def _check_downscale(downscale: int) -> None:
    if not isinstance(downscale, int) or not 1 <= downscale <= 8:
        raise ConfigError(f"downscale must be an integer in [1, 8], got {downscale!r}")


def _ms(t0: float) -> float:
    return (timing.perf_s() - t0) * 1e3


# ---------------------------------------------------------------- OpenCV matchers


class _OpenCvEstimator(DepthEstimator):
    """Grey conversion, working resolution, matching, left-right check, depth.

    Left-right check (``lr_check=True``): the right-view disparity comes from
    ``cv2.ximgproc.createRightMatcher`` when OpenCV contrib is installed (opencv-python-headless
    has no ``cv2.ximgproc``; that path is untested here) and otherwise from matching the
    horizontally flipped pair ``(flip(R), flip(L))``, which turns
    right-view disparities into left-view ones; flipped back it is ``d_R(u_r)``. It costs a
    second match (~2x time). ``lr_check="internal"`` uses the matcher's own ``disp12MaxDiff``
    check instead (nearly free, slightly weaker); ``False`` disables it. Pixels whose
    disparities disagree by more than 1 px are invalid.

    Working resolution: both images are shrunk (INTER_AREA) by ``s = max(downscale,
    ceil(W / max_width_px))`` in x and ``s * row_step`` in y, matched, and the disparity is
    multiplied by the x ratio and enlarged back with nearest-neighbour interpolation (no blending
    of foreground and background across depth edges). Rows of a rectified pair are epipolar
    lines, so ``row_step = 2`` merges row pairs without touching the horizontal (disparity)
    precision and halves the matching work.

    Region (``estimate(frame, roi)``, a :class:`~agrt.perception.roi.DepthRoi`): only its rows
    and columns are matched (plus context rows for the matcher's window, and on the left the
    search range, so that the region's pixels see their full range); pixels outside are
    invalid. The disparity search range is never narrowed to the region's depth: measured on
    the rig scene, a surface whose true disparity lies outside a narrowed range comes back with
    a confident wrong disparity inside it (34-54 % of the valid pixels for a 15-20 cm range, not
    only on the range's edge), i.e. as a point at a wrong depth that may lie in the crop box.
    """

    def __init__(self, num_disparities, min_depth_m, max_depth_m, lr_check, downscale,
                 max_width_px=None, row_step=1):
        _check_range(min_depth_m, max_depth_m)
        _check_downscale(downscale)
        if num_disparities is not None and (num_disparities < 16 or num_disparities % 16):
            raise ConfigError(f"num_disparities must be a positive multiple of 16, got {num_disparities}")
        if lr_check not in (True, False, "internal"):
            raise ConfigError(f"lr_check must be True, False or 'internal', got {lr_check!r}")
        if max_width_px is not None and not (isinstance(max_width_px, int) and max_width_px >= 64):
            raise ConfigError(f"max_width_px must be null or an integer >= 64 (px), got {max_width_px!r}")
        if not isinstance(row_step, int) or not 1 <= row_step <= 4:
            raise ConfigError(f"row_step must be an integer in [1, 4], got {row_step!r}")
        self.num_disparities = num_disparities  # None: from fx * B / min_depth_m per frame
        self.min_depth_m, self.max_depth_m = float(min_depth_m), float(max_depth_m)
        self.lr_check, self.downscale = lr_check, downscale
        self.max_width_px, self.row_step = max_width_px, row_step
        self._matchers: dict[int, tuple] = {}  # nd -> (left matcher, right matcher or None, contrib)
        self._lock = threading.Lock()

    @abc.abstractmethod
    def _create(self, nd: int):
        """A new OpenCV matcher searching ``nd`` disparities."""

    def _matcher_pair(self, nd: int) -> tuple:
        """(left matcher, right matcher or None, right matcher is ximgproc's) for ``nd``."""
        if nd not in self._matchers:
            left, right, contrib = self._create(nd), None, False
            if self.lr_check == "internal":
                left.setDisp12MaxDiff(int(LR_MAX_DIFF_PX))
            elif self.lr_check:
                xi = getattr(cv2, "ximgproc", None)
                contrib = xi is not None
                right = xi.createRightMatcher(left) if contrib else self._create(nd)
            self._matchers[nd] = (left, right, contrib)
        return self._matchers[nd]

    def scale_for(self, width_px: int) -> int:
        """Horizontal shrink factor of the working resolution for a frame this wide."""
        s = self.downscale
        if self.max_width_px is not None:
            s = max(s, -(-width_px // self.max_width_px))
        return s

    def search_range(self, frame: StereoFrame) -> int:
        """Disparities searched at the working resolution for this frame."""
        if self.num_disparities is not None:
            return self.num_disparities
        return disparities_for_range(frame.K[0, 0] / self.scale_for(frame.shape[1]), frame.baseline_m,
                                     self.min_depth_m)

    def estimate(self, frame: StereoFrame, roi: DepthRoi | None = None) -> DepthResult:
        """Depth of ``frame`` at full resolution; with ``roi`` only inside it (see the class)."""
        frame.validate()
        t0 = timing.perf_s()
        h, w = frame.shape
        sx = self.scale_for(w)
        sy, nd = sx * self.row_step, self.search_range(frame)
        r0, r1, c0, c1 = (0, h, 0, w) if roi is None else (roi.row0, roi.row1, roi.col0, roi.col1)
        pad = (getattr(self, "block_size", 5) // 2 + 4) * sy  # context rows: window and aggregation
        ra = max(0, r0 - pad) // sy * sy  # the working rows start on the sy grid
        rb = ra + (min(h, r1 + pad) - ra) // sy * sy  # rows short of a whole working row stay invalid
        ca = max(0, c0 - nd * sx)  # the right view's match of column c0 lies up to nd px further left
        gl, gr = self._working_pair(frame, ra, rb, ca, c1, sx, sy)
        timings = {"prepare": _ms(t0)}
        if nd >= gl.shape[1]:
            raise PerceptionError(f"camera '{frame.camera}': disparity search range {nd} px is not narrower than "
                                  f"the {gl.shape[1]} px wide image; raise min_depth_m or lower downscale")
        try:
            with self._lock:
                disp_w, ok = self._match(gl, gr, nd, timings)
        except cv2.error as e:  # e.g. a search range wider than the image
            raise PerceptionError(f"camera '{frame.camera}' frame {frame.seq}: {self.kind} matching failed on "
                                  f"{gl.shape[1]}x{gl.shape[0]} with {nd} disparities: {e.err}") from None
        t1 = timing.perf_s()
        fb_px_m = frame.K[0, 0] / sx * frame.baseline_m  # working-resolution pixels x metres
        dep_w, val_w, disp_w = finish_depth(disp_w, ok, fb_px_m, 1.0, self.min_depth_m, self.max_depth_m)
        disp_w *= np.float32((c1 - ca) / gl.shape[1])  # working -> full-resolution pixels
        size = (c1 - ca, rb - ra)
        if (ra, rb, ca, c1) == (0, h, 0, w):  # the whole frame: no pasting into a larger image
            depth, valid, disp = (_enlarge(x, sx, sy, size) for x in (dep_w, val_w, disp_w))
        else:
            depth, valid, disp = np.zeros((h, w), np.float32), np.zeros((h, w), bool), np.zeros((h, w), np.float32)
            rows = slice(r0, min(r1, rb))
            for dst, src in zip((depth, valid, disp), (dep_w, val_w, disp_w)):
                dst[rows, c0:c1] = _enlarge(src, sx, sy, size)[r0 - ra:rows.stop - ra, c0 - ca:]
        timings["depth"] = _ms(t1)
        timings["total"] = _ms(t0)
        return DepthResult(depth, valid, disp, timings)

    def _working_pair(self, frame, ra, rb, ca, cb, sx, sy) -> tuple[np.ndarray, np.ndarray]:
        """Grey images of full-frame rows [ra, rb) x cols [ca, cb) at the working resolution."""
        size = (max(1, round((cb - ca) / sx)), (rb - ra) // sy)
        out = []
        for img in (frame.left, frame.right):
            g = cv2.cvtColor(img[ra:rb, ca:cb], cv2.COLOR_RGB2GRAY)
            out.append(cv2.resize(g, size, interpolation=cv2.INTER_AREA) if (sx, sy) != (1, 1) else g)
        return out[0], out[1]

    def _match(self, gl, gr, nd: int, timings: dict) -> tuple[np.ndarray, np.ndarray]:
        left, right, contrib = self._matcher_pair(nd)
        t0 = timing.perf_s()
        disp = left.compute(gl, gr).astype(np.float32) * np.float32(1.0 / DISPARITY_SCALE)  # (h, w)
        timings["match"] = _ms(t0)
        ok = disp > 0
        if right is not None:
            t1 = timing.perf_s()
            if contrib:  # ximgproc's right matcher returns negated right-view disparities
                disp_r = -right.compute(gr, gl).astype(np.float32) / DISPARITY_SCALE
            else:
                flipped = right.compute(np.ascontiguousarray(gr[:, ::-1]), np.ascontiguousarray(gl[:, ::-1]))
                disp_r = flipped[:, ::-1].astype(np.float32) * np.float32(1.0 / DISPARITY_SCALE)
            ok = lr_consistent(disp, disp_r)
            timings["lr_check"] = _ms(t1)
        return disp, ok


def _enlarge(x: np.ndarray, sx: int, sy: int, size: tuple[int, int]) -> np.ndarray:
    """Working-resolution map -> ``size`` (w, h) by nearest neighbour (rows repeated if sx = 1)."""
    if (sx, sy) == (1, 1):
        return x
    if sx == 1 and x.shape[1] == size[0] and x.shape[0] * sy == size[1]:
        return np.repeat(x, sy, axis=0)
    u8 = x.dtype == bool
    y = cv2.resize(x.view(np.uint8) if u8 else x, size, interpolation=cv2.INTER_NEAREST)
    return y.view(bool) if u8 else y


class SgbmEstimator(_OpenCvEstimator):
    """OpenCV semi-global matching (``cv2.StereoSGBM``) on the grey pair.

    ``num_disparities=None`` derives the search range from the frame: ``fx * B / min_depth_m``
    rounded up to 16 (80 px for the ZED Mini VGA rig at 0.3 m). P1/P2 = 8/32 * block_size^2.
    """

    kind = "sgbm"

    def __init__(self, num_disparities: int | None = None, block_size: int = 5, mode: str = "3way",
                 min_depth_m: float = 0.3, max_depth_m: float = 2.0, uniqueness: int = 10,
                 speckle_window: int = 100, speckle_range: int = 2, lr_check: bool | str = True,
                 downscale: int = 1, max_width_px: int | None = None, row_step: int = 1):
        super().__init__(num_disparities, min_depth_m, max_depth_m, lr_check, downscale, max_width_px, row_step)
        if mode not in SGBM_MODES:
            raise ConfigError(f"SGBM mode must be one of {sorted(SGBM_MODES)}, got {mode!r}")
        if block_size < 1 or block_size % 2 == 0 or block_size > 11:
            raise ConfigError(f"SGBM block_size must be odd in [1, 11], got {block_size}")
        self.mode, self.block_size = mode, block_size
        self.uniqueness, self.speckle_window, self.speckle_range = uniqueness, speckle_window, speckle_range

    def _create(self, nd: int):
        b2 = self.block_size * self.block_size
        return cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=nd, blockSize=self.block_size, P1=8 * b2, P2=32 * b2,
            uniquenessRatio=self.uniqueness, speckleWindowSize=self.speckle_window,
            speckleRange=self.speckle_range, mode=SGBM_MODES[self.mode])


class BmEstimator(_OpenCvEstimator):
    """OpenCV block matching (``cv2.StereoBM``): fast; textureless areas and a large search
    range relative to the image width leave fewer valid pixels. Same mask semantics as SGBM."""

    kind = "bm"

    def __init__(self, num_disparities: int | None = None, block_size: int = 15,
                 min_depth_m: float = 0.3, max_depth_m: float = 2.0, uniqueness: int = 15,
                 texture_threshold: int = 10, speckle_window: int = 100, speckle_range: int = 2,
                 lr_check: bool | str = True, downscale: int = 1, max_width_px: int | None = None):
        # no row_step: merged rows left BM 22 % valid pixels instead of 73 % on the rig scene
        super().__init__(num_disparities, min_depth_m, max_depth_m, lr_check, downscale, max_width_px)
        if block_size < 5 or block_size % 2 == 0 or block_size > 51:
            raise ConfigError(f"BM block_size must be odd in [5, 51], got {block_size}")
        self.block_size, self.uniqueness, self.texture_threshold = block_size, uniqueness, texture_threshold
        self.speckle_window, self.speckle_range = speckle_window, speckle_range

    def _create(self, nd: int):
        m = cv2.StereoBM_create(numDisparities=nd, blockSize=self.block_size)
        m.setUniquenessRatio(self.uniqueness)
        m.setTextureThreshold(self.texture_threshold)
        m.setSpeckleWindowSize(self.speckle_window)
        m.setSpeckleRange(self.speckle_range)
        return m

# ---------------------------------------------------------------- learned stereo: file contract

STEREO_META_ENTRY = "agrt_stereo_meta.json"
STEREO_FORMAT_VERSION = 1
SUPPORTED_STEREO_VERSIONS = (1,)
STEREO_SUFFIX_KIND = {".pt": "torchscript", ".pt2": "export"}
WARMUP_SIZE_PX = (376, 672)  # (h, w) default warm-up input of a dynamic-size model (ZED Mini VGA)
WARMUP_RUNS = 2  # TorchScript's profiling executor optimises on the 2nd call
SANITY_SHIFT_PX, SANITY_TOL_PX = 8, 1.0  # load-time check: a pair with known constant disparity

Vec3 = tuple[float, float, float]


class StereoInputSpec(StrictModel):
    """What the network takes: ``(1, 3, h, w)`` float32 rgb, ``x = (rgb * gain - mean) / std``
    with gain 1/255 (``scale: unit``, rgb in [0, 1]) or 1 (``byte``, rgb in [0, 255]).

    Fixed size (``height_px``/``width_px`` set): a frame of another size is resized to it
    (``fit: resize``; disparity rescaled by the width ratio) or padded at the right/bottom
    (``fit: pad``; the frame must not be larger). Dynamic size (both null): the frame is padded
    at the right/bottom to a multiple of ``multiple_of``. Padding replicates the edge pixels.
    """

    height_px: int | None = Field(default=None, ge=8, le=4096)
    width_px: int | None = Field(default=None, ge=8, le=4096)
    multiple_of: int = Field(default=1, ge=1, le=256)
    fit: Literal["resize", "pad"] = "resize"
    scale: Literal["unit", "byte"] = "unit"
    mean: Vec3 = (0.0, 0.0, 0.0)
    std: Vec3 = (1.0, 1.0, 1.0)

    @model_validator(mode="after")
    def _consistent(self) -> "StereoInputSpec":
        if (self.height_px is None) != (self.width_px is None):
            raise ValueError("height_px and width_px are both set (fixed size) or both null (dynamic)")
        if self.fixed and (self.height_px % self.multiple_of or self.width_px % self.multiple_of):
            raise ValueError(f"fixed size {self.height_px}x{self.width_px} is not a multiple of {self.multiple_of}")
        if not all(math.isfinite(m) for m in self.mean) or not all(math.isfinite(s) and s > 0 for s in self.std):
            raise ValueError(f"mean must be finite and std finite and > 0, got {self.mean} / {self.std}")
        return self

    @property
    def fixed(self) -> bool:
        return self.height_px is not None


class StereoOutputSpec(StrictModel):
    """The network returns disparity in pixels of its input, ``(1, 1, h, w)`` or ``(1, h, w)``."""

    quantity: Literal["disparity_px"] = "disparity_px"
    resolution: Literal["input"] = "input"
    max_disparity_px: float = Field(gt=0, le=4096)


class StereoModelMetadata(StrictModel):
    """The JSON entry :data:`STEREO_META_ENTRY` inside a stereo model file."""

    format_version: int = STEREO_FORMAT_VERSION
    task: Literal["stereo_disparity"] = "stereo_disparity"
    name: str = Field(min_length=1)
    input: StereoInputSpec
    output: StereoOutputSpec
    content_hash: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")  # as for policies
    producer: str = ""

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), indent=2, sort_keys=True)


@contextmanager
def _as_perception_error():
    """Re-raise the shared loader's PolicyError (archive, device, torch load) as PerceptionError."""
    try:
        yield
    except PolicyError as e:
        raise PerceptionError(str(e)) from None


def parse_stereo_metadata(raw: bytes | str, source: str) -> StereoModelMetadata:
    """Parse and validate the metadata of ``source``; errors name each bad key."""
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PerceptionError(f"{source}: stereo metadata '{STEREO_META_ENTRY}' is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise PerceptionError(f"{source}: stereo metadata must be a JSON object, got {type(data).__name__}")
    version = data.get("format_version", "missing")
    if type(version) is not int or version not in SUPPORTED_STEREO_VERSIONS:
        raise PerceptionError(f"{source}: stereo metadata key 'format_version' is {version!r}; "
                              f"this agrt reads {list(SUPPORTED_STEREO_VERSIONS)}")
    try:
        return StereoModelMetadata.model_validate(data)
    except ValidationError as e:
        raise PerceptionError(format_validation_error(
            f"{source}: invalid stereo metadata '{STEREO_META_ENTRY}'", e)) from None


def _archive_kind(source: str, rel: set[str]) -> str:
    if "archive_format" in rel and "models/model.json" in rel:
        return "export"
    if "constants.pkl" in rel and any(n.startswith("code/") for n in rel):
        return "torchscript"
    if "data.pkl" in rel:
        raise PerceptionError(f"{source}: a torch.save() pickle (e.g. a state_dict), not a stereo model "
                              "program; export it as TorchScript (.pt) or torch.export (.pt2)")
    raise PerceptionError(f"{source}: not a stereo model (no TorchScript or torch.export program)")


def inspect_stereo_model(path: str | Path) -> tuple[str, StereoModelMetadata]:
    """Checks that need no model: archive, metadata, content hash, and for a .pt2 that loading
    unpickles nothing but plain tensors. Returns ``(kind, metadata)``; nothing is unpickled."""
    path, src = Path(path), str(path)
    if not path.is_file():
        raise PerceptionError(f"{src}: stereo model file not found")
    try:
        zf, top = open_archive(src, path)
    except PolicyError:
        raise PerceptionError(f"{src}: not a stereo model (not a TorchScript/torch.export zip archive)") from None
    with zf:
        rel = {n[len(top) + 1:] for n in zf.namelist()}
        kind = _archive_kind(src, rel)
        if f"extra/{STEREO_META_ENTRY}" not in rel:
            hint = " (it is an agrt policy, not a stereo model)" if f"extra/{METADATA_ENTRY}" in rel else ""
            raise PerceptionError(f"{src}: no stereo metadata entry '{STEREO_META_ENTRY}'{hint}; "
                                  "save the model with agrt.perception.depth.save_stereo_model")
        meta = parse_stereo_metadata(zf.read(f"{top}/extra/{STEREO_META_ENTRY}"), src)
        if kind == "export":
            with _as_perception_error():
                check_pt2_pickle_free(zf, top, src)
    actual = content_hash_of(path, src)
    if meta.content_hash != actual:
        raise PerceptionError(f"{src}: stereo metadata 'content_hash' {meta.content_hash} does not match the "
                              f"program (sha256 {actual}); the file was modified or saved without it")
    return kind, meta


def save_stereo_model(module_or_program, path: str | Path, metadata: StereoModelMetadata) -> StereoModelMetadata:
    """Save as TorchScript (``.pt``: a module or ScriptModule) or torch.export (``.pt2``: an
    ExportedProgram, or a module exported here at the metadata's fixed size) with metadata and
    its content hash filled in. Forward contract: ``(left, right) (1, 3, h, w) -> disparity``."""
    path = Path(path)
    kind = STEREO_SUFFIX_KIND.get(path.suffix)
    if kind is None:
        raise PerceptionError(f"{path}: stereo model files end in {sorted(STEREO_SUFFIX_KIND)}")
    program = module_or_program
    if kind == "torchscript" and not isinstance(program, torch.jit.ScriptModule):
        program = torch.jit.script(program.eval())
    elif kind == "export" and not isinstance(program, torch.export.ExportedProgram):
        if not metadata.input.fixed:
            raise PerceptionError(f"{path}: export a dynamic-size model yourself (torch.export with dynamic_shapes)")
        shape = (1, 3, metadata.input.height_px, metadata.input.width_px)
        # two distinct tensors: export specialises on aliasing, so passing one tensor twice
        # would record a program that only works when left and right are the same object
        program = torch.export.export(program.eval(), (torch.zeros(shape), torch.zeros(shape)))
    bare = io.BytesIO()
    with _as_perception_error():
        serialize_program(program, kind, bare, {})
    meta = metadata.model_copy(update={"content_hash": content_hash_of(io.BytesIO(bare.getvalue()))})
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{threading.get_ident()}{path.suffix}")
    try:
        with open(tmp, "wb") as f:
            serialize_program(program, kind, f, {STEREO_META_ENTRY: meta.to_json()})
        if content_hash_of(tmp, str(tmp)) != meta.content_hash:
            raise PerceptionError(f"{path}: serialization is not deterministic; content hash differs")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return meta


# ---------------------------------------------------------------- learned stereo: the estimator


class TorchStereoEstimator(DepthEstimator):
    """An exported stereo network (TorchScript ``.pt`` or torch.export ``.pt2``).

    Contract: ``forward(left, right)`` with ``(1, 3, h, w)`` float32 tensors normalised as the
    metadata's ``input`` says, returning left-view disparity in pixels of the input,
    ``(1, 1, h, w)`` or ``(1, h, w)``. Loading validates the archive, the metadata and the
    content hash before torch sees the file (a ``.pt2`` whose loading would unpickle anything
    but plain tensors is refused), then warms up on zero images and checks the output shape
    and finiteness, and (``sanity_check``) that a textured pair with a known 8 px shift comes
    back as 8 +- 1 px. ``warmup_size_px`` (h, w) is the warm-up size of a dynamic-size model:
    pass the camera's frame size. Pixels with non-finite disparity, disparity above
    ``max_disparity_px`` or depth outside ``[min_depth_m, max_depth_m]`` are invalid; there is
    no left-right check. A resized input's disparity is upsampled bilinearly (edges blend).
    """

    kind = "torch"

    def __init__(self, path: str | Path, device: str = "auto", min_depth_m: float = 0.3, max_depth_m: float = 2.0,
                 warmup_size_px: tuple[int, int] = WARMUP_SIZE_PX, sanity_check: bool = True):
        t0 = timing.perf_s()
        _check_range(min_depth_m, max_depth_m)
        self.sanity_check = sanity_check
        self.warmup_size_px = tuple(warmup_size_px)  # (h, w): the frame size, for a dynamic-size model
        self.source, self.min_depth_m, self.max_depth_m = str(path), float(min_depth_m), float(max_depth_m)
        self.format, self.metadata = inspect_stereo_model(path)
        with _as_perception_error():
            self.device = resolve_device(device)
            self._program = load_program(Path(path), self.format, self.device)
        spec = self.metadata.input
        gain = 1.0 / 255.0 if spec.scale == "unit" else 1.0
        std = torch.tensor(spec.std, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        self._gain = gain / std  # x = rgb * gain / std - mean / std
        self._offset = torch.tensor(spec.mean, dtype=torch.float32, device=self.device).view(1, 3, 1, 1) / std
        self._lock = threading.Lock()
        self.warm_up()
        self.load_ms = _ms(t0)

    def warm_up(self, runs: int = WARMUP_RUNS) -> None:
        """Run zero images at the model's input size (output must have the input's size and be
        finite), then, with ``sanity_check``, a textured pair shifted by a known disparity."""
        spec = self.metadata.input
        if spec.fixed:
            h, w = spec.height_px, spec.width_px
        else:
            h, w = (_round_up(int(n), spec.multiple_of) for n in self.warmup_size_px)
        for _ in range(runs):
            zeros = [torch.zeros((1, 3, h, w), dtype=torch.float32, device=self.device) for _ in range(2)]
            disp = self._run(*zeros, "warm-up")
            if not np.all(np.isfinite(disp)):
                raise PerceptionError(f"{self.source}: warm-up on zero images gave non-finite disparity")
        if self.sanity_check:
            self._check_known_shift(h, w)

    def _check_known_shift(self, h: int, w: int) -> None:
        """A blurred random texture with constant disparity SANITY_SHIFT_PX must come back as
        that disparity: catches swapped views, wrong channel order or normalisation, wrong sign."""
        s = SANITY_SHIFT_PX
        tex = np.random.default_rng(0).integers(0, 256, (h, w + s), dtype=np.uint8)
        tex = np.repeat(cv2.GaussianBlur(tex, (0, 0), 1.0)[..., None], 3, axis=2)  # (h, w + s, 3)
        left, right = tex[:, :w], tex[:, s:s + w]  # column c: u_left = c, u_right = c - s
        disp = self._run(self._tensor(left), self._tensor(right), "sanity check")
        inner = disp[h // 8: h - h // 8, max(2 * s, w // 8): w - w // 8]
        got = float(np.median(inner)) if inner.size else float("nan")
        if not abs(got - s) <= SANITY_TOL_PX:
            raise PerceptionError(f"{self.source}: sanity check failed: median disparity {got:.2f} px on a "
                                  f"textured pair shifted by {s} px (left/right swapped, wrong colour "
                                  "order or normalisation in the metadata?)")

    def _run(self, left: torch.Tensor, right: torch.Tensor, stage: str) -> np.ndarray:
        h, w = left.shape[2], left.shape[3]
        try:
            with self._lock, torch.inference_mode():
                raw = self._program(left, right)
        except Exception as e:  # any failure inside the network is a perception fault, not a crash
            raise PerceptionError(f"{self.source}: {stage} failed on a {h}x{w} pair: {type(e).__name__}: {e}") from None
        shape = tuple(raw.shape) if isinstance(raw, torch.Tensor) else type(raw).__name__
        if shape not in ((1, 1, h, w), (1, h, w)):
            raise PerceptionError(f"{self.source}: {stage} output shape {shape}; expected disparity "
                                  f"(1, 1, {h}, {w}) or (1, {h}, {w}) at the input resolution")
        return raw.detach().reshape(h, w).to("cpu", torch.float32).numpy()

    def _fit(self, img: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """Image (H, W, 3) -> model input image and the (h, w) region of it holding the frame."""
        spec, (H, W) = self.metadata.input, img.shape[:2]
        if spec.fixed and spec.fit == "resize":
            size = (spec.width_px, spec.height_px)
            interp = cv2.INTER_AREA if W > spec.width_px else cv2.INTER_LINEAR
            return (img if (W, H) == size else cv2.resize(img, size, interpolation=interp)), (size[1], size[0])
        if spec.fixed:
            th, tw = spec.height_px, spec.width_px
            if H > th or W > tw:
                raise PerceptionError(f"{self.source}: frame {H}x{W} is larger than the model's fixed input "
                                      f"{th}x{tw} and its metadata says fit 'pad' (no shrinking)")
        else:
            th, tw = _round_up(H, spec.multiple_of), _round_up(W, spec.multiple_of)
        if (th, tw) != (H, W):
            img = cv2.copyMakeBorder(img, 0, th - H, 0, tw - W, cv2.BORDER_REPLICATE)
        return img, (H, W)

    def _tensor(self, img: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(img)).to(self.device)  # (h, w, 3) uint8
        return x.permute(2, 0, 1).unsqueeze(0).to(torch.float32) * self._gain - self._offset  # (1, 3, h, w)

    def estimate(self, frame: StereoFrame, roi: DepthRoi | None = None) -> DepthResult:
        """Depth of the whole frame; ``roi`` is ignored (the network sees the whole pair)."""
        frame.validate()
        t0 = timing.perf_s()
        (H, W), max_d = frame.shape, self.metadata.output.max_disparity_px
        left, (hc, wc) = self._fit(frame.left)
        right, _ = self._fit(frame.right)
        lt, rt = self._tensor(left), self._tensor(right)
        timings = {"prepare": _ms(t0)}
        t1 = timing.perf_s()
        disp = self._run(lt, rt, "inference")[:hc, :wc]  # (hc, wc) model pixels
        timings["infer"] = _ms(t1)
        t2 = timing.perf_s()
        ok = np.isfinite(disp) & (disp <= max_d)
        disp = np.where(ok, disp, np.float32(0.0))
        if (hc, wc) != (H, W):  # a resized input: back to the frame, disparity in frame pixels
            disp = cv2.resize(disp, (W, H), interpolation=cv2.INTER_LINEAR) * np.float32(W / wc)
            ok = cv2.resize(ok.view(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).view(bool)
        depth, valid, disp = finish_depth(disp, ok, frame.K[0, 0], frame.baseline_m, self.min_depth_m, self.max_depth_m)
        timings["depth"] = _ms(t2)
        timings["total"] = _ms(t0)
        return DepthResult(depth, valid, disp, timings)


def _round_up(n: int, k: int) -> int:
    return -(-n // k) * k


# ---------------------------------------------------------------- registry

DEPTH_ESTIMATORS: dict[str, type[DepthEstimator]] = {
    "sgbm": SgbmEstimator,
    "bm": BmEstimator,
    "torch": TorchStereoEstimator,
}


def make_depth_estimator(kind: str = "sgbm", **params) -> DepthEstimator:
    """Build an estimator by kind (``sgbm``, ``bm``, ``torch``) from keyword parameters (e.g.
    the rig config); an unknown kind or parameter is a ConfigError naming what is accepted."""
    cls = DEPTH_ESTIMATORS.get(kind)
    if cls is None:
        raise ConfigError(f"unknown depth estimator kind {kind!r}; kinds: {sorted(DEPTH_ESTIMATORS)}")
    sig = {k: p for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}
    unknown = sorted(set(params) - set(sig))
    missing = sorted(k for k, p in sig.items() if p.default is inspect.Parameter.empty and k not in params)
    if unknown or missing:
        raise ConfigError(f"depth estimator '{kind}': unknown parameter(s) {unknown}, missing {missing}; "
                          f"accepted: {list(sig)}")
    return cls(**params)
