"""Stereo frames and the one interface every stereo source implements.

A ``StereoFrame`` is a **rectified** pair: rows are epipolar lines, the right camera sits at
``+baseline_m`` along the left camera's x axis, so a point at depth z has disparity
``d = fx * baseline_m / z`` (pixels, left column minus right column).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from agrt.errors import PerceptionError


@dataclass
class StereoFrame:
    camera: str
    seq: int
    t_exposure_ns: int  # mid-exposure, bus time base
    left: np.ndarray  # (H, W, 3) uint8 RGB, rectified
    right: np.ndarray  # (H, W, 3) uint8 RGB, rectified
    K: np.ndarray  # (3, 3) rectified intrinsics of the left camera (pixels)
    baseline_m: float  # > 0

    def validate(self) -> "StereoFrame":
        """Raise PerceptionError naming what is wrong (shape, dtype, intrinsics, baseline)."""
        L, R = self.left, self.right
        if L.ndim != 3 or L.shape[2] != 3 or L.dtype != np.uint8:
            raise PerceptionError(f"camera '{self.camera}' frame {self.seq}: left image must be (H, W, 3) uint8, "
                                  f"got {L.shape} {L.dtype}")
        if R.shape != L.shape or R.dtype != L.dtype:
            raise PerceptionError(f"camera '{self.camera}' frame {self.seq}: right image {R.shape} {R.dtype} "
                                  f"does not match left {L.shape} {L.dtype} (truncated frame?)")
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise PerceptionError(f"camera '{self.camera}': invalid intrinsics {self.K.tolist()}")
        if not np.isfinite(self.baseline_m) or self.baseline_m <= 0:
            raise PerceptionError(f"camera '{self.camera}': baseline must be > 0 m, got {self.baseline_m}")
        return self

    @property
    def shape(self) -> tuple[int, int]:
        return self.left.shape[:2]


class StereoSource(abc.ABC):
    """A camera, a recording, a bus subscription or the simulator. Blocking API; the runtime
    calls it from a worker thread."""

    @abc.abstractmethod
    def read(self, timeout_s: float) -> StereoFrame:
        """The next frame (newest available, never an older one than the last returned).

        Raises PerceptionError on timeout, disconnect or a malformed frame (with the reason)."""

    def close(self) -> None:  # noqa: B027 - optional
        """Release the device / file / subscription."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
