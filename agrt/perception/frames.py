"""Frame inputs of the runtime: one interface, colour + depth at an exposure time.

``StereoDepthInput`` is the real path (any StereoSource -> a DepthEstimator); ``RgbdBusInput``
is the simulator's RGB-D shortcut (``camera.kind: sim_rgbd``), kept for fast experiments.
"""

from __future__ import annotations

import abc
import collections
import threading
from dataclasses import dataclass, field

import numpy as np

from agrt import timing
from agrt.bus.messages import RgbdFrame
from agrt.errors import PerceptionError
from agrt.perception.stereo import StereoFrame, StereoSource


@dataclass
class FrameData:
    camera: str
    seq: int
    t_exposure_ns: int
    rgb: np.ndarray  # (H, W, 3) uint8, left rectified image for stereo
    depth_m: np.ndarray  # (H, W) float32 along the optical axis, 0 = none
    K: np.ndarray  # (3, 3)
    stereo: StereoFrame | None = None  # the pair it came from (calibration needs it)
    stats: dict[str, float] = field(default_factory=dict)


class FrameInput(abc.ABC):
    @abc.abstractmethod
    def read(self, timeout_s: float, exposed_after_ns: int = 0) -> FrameData:
        """Newest frame exposed after ``exposed_after_ns`` with depth; PerceptionError with the
        reason on timeout or bad data. Older frames are dropped before any depth is computed."""

    def close(self) -> None:  # noqa: B027 - optional
        pass


class RgbdBusInput(FrameInput):
    """RgbdFrame messages from the bus (bounded queue, newest wins)."""

    def __init__(self, bus, camera: str):
        self.camera = camera
        self._q: collections.deque = collections.deque(maxlen=2)
        self._cond = threading.Condition()
        bus.subscribe(bus.keys.camera_rgbd(camera), RgbdFrame, self._on)

    def _on(self, f: RgbdFrame) -> None:
        with self._cond:
            self._q.append(f)
            self._cond.notify_all()

    def read(self, timeout_s: float, exposed_after_ns: int = 0) -> FrameData:
        clock = timing.current()
        deadline_s = clock.monotonic_ns() / 1e9 + timeout_s
        with self._cond:
            while True:
                left_s = deadline_s - clock.monotonic_ns() / 1e9
                if not self._q and (left_s <= 0 or not clock.wait_for(self._cond, lambda: bool(self._q), left_s)):
                    raise PerceptionError(f"no frame from camera '{self.camera}' for {timeout_s:.2f} s "
                                          "(camera disconnected or stalled)")
                f = self._q.pop()
                self._q.clear()
                if f.t_exposure_ns > exposed_after_ns:
                    break
        return FrameData(f.camera, f.seq, f.t_exposure_ns, f.rgb, f.depth_m, f.K,
                         stats={"valid_ratio": float(np.count_nonzero(f.depth_m)) / f.depth_m.size})


class StereoDepthInput(FrameInput):
    """A stereo source followed by a depth estimator (timed per stage). ``roi_for(frame) ->
    DepthRoi | None`` (set by the runtime) bounds where depth is computed; None: everywhere."""

    def __init__(self, source: StereoSource, estimator, roi_for=None):
        self.source = source
        self.estimator = estimator
        self.roi_for = roi_for

    def read(self, timeout_s: float, exposed_after_ns: int = 0) -> FrameData:
        t0 = timing.perf_s()
        deadline_s = timing.monotonic_s() + timeout_s
        while True:
            fr = self.source.read(max(0.0, deadline_s - timing.monotonic_s())).validate()
            if fr.t_exposure_ns > exposed_after_ns:
                break
        t1 = timing.perf_s()
        d = self.estimator.estimate(fr, self.roi_for(fr) if self.roi_for is not None else None)
        t2 = timing.perf_s()
        valid = float(np.count_nonzero(d.valid)) / d.valid.size
        stats = {"stereo_wait_ms": (t1 - t0) * 1e3, "depth_ms": (t2 - t1) * 1e3, "valid_ratio": valid}
        return FrameData(fr.camera, fr.seq, fr.t_exposure_ns, fr.left, d.depth_m, fr.K, fr, stats)

    def close(self) -> None:
        self.source.close()
