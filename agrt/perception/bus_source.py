"""Stereo frames over zenoh: ``BusStereoSource`` reads ``StereoFrameMsg`` from
``keys.camera_stereo(camera)``; ``publish_stereo`` sends one.

The subscriber callback runs on a zenoh thread: it decodes and validates, then appends to a
small bounded queue (the oldest frame falls out when it is full). ``read`` returns the newest
queued frame and discards older ones, so a slow reader always gets the present; a frame not
newer than the last one returned (by ``t_exposure_ns``) is discarded too. Malformed payloads
are counted (``decode_errors``, ``last_decode_error``) and never raised into the reader.
"""

from __future__ import annotations

import collections
import logging
import threading
import weakref

import numpy as np

from agrt import timing
from agrt.bus.messages import StereoFrameMsg
from agrt.bus.session import Bus
from agrt.errors import PerceptionError
from agrt.perception.stereo import StereoFrame, StereoSource

log = logging.getLogger(__name__)


class BusStereoSource(StereoSource):
    """Newest-frame reader of one camera's stereo key on an open Bus (the caller owns the Bus)."""

    def __init__(self, bus: Bus, camera: str, *, queue_size: int = 2):
        if queue_size < 1:
            raise PerceptionError(f"BusStereoSource queue_size must be >= 1, got {queue_size}")
        self.camera = camera
        self.key = bus.keys.camera_stereo(camera)
        self._queue: collections.deque[StereoFrame] = collections.deque(maxlen=queue_size)
        self._cond = threading.Condition()
        self._last_t_ns = -1
        self.received = 0  # valid frames
        self.dropped = 0  # valid frames never returned (a newer one was read first)
        self.stale = 0  # frames not newer than the last returned one
        self.decode_errors = 0
        self.last_decode_error = ""
        self._sub = bus.subscribe_raw(self.key, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            frame = self._decode(sample.payload.to_bytes())
        except Exception as e:  # DecodeError, PerceptionError, or anything odd: count, never raise here
            with self._cond:
                self.decode_errors += 1
                self.last_decode_error = f"{type(e).__name__}: {e}"
                n = self.decode_errors
            if n <= 10 or n % 1000 == 0:
                log.warning("%s: rejected stereo frame (%d so far): %s", self.key, n, e)
            return
        with self._cond:
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append(frame)
            self.received += 1
            self._cond.notify_all()

    def _decode(self, payload: bytes) -> StereoFrame:
        m = StereoFrameMsg.decode(payload)
        if m.camera != self.camera:
            raise PerceptionError(f"frame of camera '{m.camera}' on the key of camera '{self.camera}'")
        # Copies: decoded arrays are read-only views of the payload.
        return StereoFrame(m.camera, m.seq, m.t_exposure_ns, np.array(m.left), np.array(m.right),
                           np.array(m.K, dtype=np.float64), float(m.baseline_m)).validate()

    def read(self, timeout_s: float) -> StereoFrame:
        clock = timing.current()
        deadline = clock.monotonic_ns() + int(timeout_s * 1e9)
        with self._cond:
            while True:
                if self._queue:
                    frame = self._queue.pop()
                    self.dropped += len(self._queue)
                    self._queue.clear()
                    if frame.t_exposure_ns > self._last_t_ns:
                        self._last_t_ns = frame.t_exposure_ns
                        return frame
                    self.stale += 1
                left_s = (deadline - clock.monotonic_ns()) / 1e9
                if left_s <= 0:
                    raise PerceptionError(self._timeout_text(timeout_s))
                clock.wait_for(self._cond, lambda: bool(self._queue), left_s)

    def _timeout_text(self, timeout_s: float) -> str:
        text = (f"no frame from camera '{self.camera}' for {timeout_s} s (key {self.key}; "
                f"{self.received} received, {self.decode_errors} malformed")
        if self.last_decode_error:
            text += f", last: {self.last_decode_error}"
        return text + ")"

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # already gone with a closed session
            pass


_publishers: "weakref.WeakKeyDictionary[Bus, dict[str, object]]" = weakref.WeakKeyDictionary()
_publishers_lock = threading.Lock()


def publish_stereo(bus: Bus, frame: StereoFrame) -> None:
    """Validate and publish ``frame`` on ``keys.camera_stereo(frame.camera)``. The publisher is
    declared once per (bus, key) and blocks under congestion, like the RGB-D frames."""
    frame.validate()
    key = bus.keys.camera_stereo(frame.camera)
    with _publishers_lock:
        pubs = _publishers.setdefault(bus, {})
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = bus.publisher(key, block=True)
    msg = StereoFrameMsg(frame.camera, int(frame.seq), int(frame.t_exposure_ns), np.asarray(frame.K, np.float64),
                         float(frame.baseline_m), frame.left, frame.right)
    pub.put(msg.encode())
