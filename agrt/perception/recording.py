"""Stereo episodes on disk: record any StereoSource, replay it as a StereoSource.

Format (version 1), one directory per recording::

    meta.json     {"format": "agrt-stereo-recording", "version": 1, "camera": "head",
                   "width_px": 672, "height_px": 376, "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                   "baseline_m": 0.063, "image_format": "png", "created_ns": ...}
    frames.jsonl  one line per frame, in order:
                  {"seq": 12, "t_exposure_ns": 1712..., "left": "left/00000012.png",
                   "right": "right/00000012.png"}
    left/<seq>.png, right/<seq>.png   rectified images, ordinary 8-bit RGB PNGs

K, baseline and size are fixed per recording (the writer refuses a frame that differs).
Image paths are relative to the directory. A frame's line is appended (and flushed) only
after both of its images are written, so a crash leaves a readable prefix; a torn last line
is ignored with a warning. Timestamps are ``t_exposure_ns`` in the bus time base (ns).
"""

from __future__ import annotations

import bisect
import json
import logging
import queue
import threading
from pathlib import Path

import cv2
import numpy as np

from agrt import timing
from agrt.timing import now_ns
from agrt.errors import PerceptionError
from agrt.perception.stereo import StereoFrame, StereoSource

log = logging.getLogger(__name__)

FORMAT_NAME = "agrt-stereo-recording"
FORMAT_VERSION = 1


class RecordingEnded(PerceptionError):
    """A RecordingSource has returned its last frame."""


class RecordingWriter:
    """Writes frames into a new (or empty) directory; ``close()`` is idempotent."""

    def __init__(self, path: str | Path, *, png_compression: int = 1):
        self.path = Path(path)
        for name in ("meta.json", "frames.jsonl"):
            if (self.path / name).exists():
                raise PerceptionError(f"recording {self.path}: already holds {name}; choose a new directory")
        (self.path / "left").mkdir(parents=True, exist_ok=True)
        (self.path / "right").mkdir(exist_ok=True)
        self._png = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        self._meta: dict | None = None
        self._index = None
        self._last_seq = -1
        self.frames_written = 0

    def write(self, frame: StereoFrame) -> None:
        frame.validate()
        if self._index is None:
            self._start(frame)
        self._check_same_camera(frame)
        if frame.seq <= self._last_seq:
            raise PerceptionError(f"recording {self.path}: frame seq {frame.seq} after {self._last_seq}; "
                                  "seq must increase")
        names = {side: f"{side}/{frame.seq:08d}.png" for side in ("left", "right")}
        for side, img in (("left", frame.left), ("right", frame.right)):
            self._imwrite(self.path / names[side], img)
        line = {"seq": int(frame.seq), "t_exposure_ns": int(frame.t_exposure_ns), **names}
        self._index.write(json.dumps(line) + "\n")
        self._index.flush()
        self._last_seq = frame.seq
        self.frames_written += 1

    def _start(self, frame: StereoFrame) -> None:
        h, w = frame.shape
        self._meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "camera": frame.camera,
                      "width_px": int(w), "height_px": int(h), "K": np.asarray(frame.K, float).tolist(),
                      "baseline_m": float(frame.baseline_m), "image_format": "png", "created_ns": now_ns()}
        (self.path / "meta.json").write_text(json.dumps(self._meta, indent=1) + "\n")
        self._index = open(self.path / "frames.jsonl", "w", encoding="utf-8")

    def _check_same_camera(self, frame: StereoFrame) -> None:
        m = self._meta
        same = (frame.camera == m["camera"] and frame.shape == (m["height_px"], m["width_px"])
                and np.allclose(frame.K, m["K"], rtol=0, atol=1e-9)
                and abs(frame.baseline_m - m["baseline_m"]) < 1e-12)
        if not same:
            raise PerceptionError(f"recording {self.path}: frame {frame.seq} of camera '{frame.camera}' "
                                  f"({frame.shape}, K, baseline) differs from the recording's meta.json")

    def _imwrite(self, path: Path, rgb: np.ndarray) -> None:
        if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), self._png):
            raise PerceptionError(f"recording {self.path}: cannot write {path}")

    def close(self) -> None:
        if self._index is not None and not self._index.closed:
            self._index.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RecordingSource(StereoSource):
    """Replays a recording. ``speed``: 1.0 keeps the recorded inter-frame timing (a live
    camera: ``read`` returns the newest frame that is due, skipping and counting late ones
    in ``skipped``), 2.0 twice as fast, ``None`` every frame in order at maximum speed.
    ``rebase_timestamps``: shift stamps so the first frame is exposed at the first ``read``
    (bus clock), or keep the recorded ones. Raises RecordingEnded after the last frame."""

    def __init__(self, path: str | Path, *, speed: float | None = 1.0, rebase_timestamps: bool = True):
        if speed is not None and not speed > 0:
            raise PerceptionError(f"RecordingSource speed must be > 0 or None (maximum), got {speed}")
        self.path = Path(path)
        self.speed, self.rebase = speed, rebase_timestamps
        self.meta = _read_meta(self.path / "meta.json")
        self.frames = _read_index(self.path / "frames.jsonl")
        self.K = np.array(self.meta["K"], dtype=np.float64)
        t_first = self.frames[0]["t_exposure_ns"] if self.frames else 0
        self._rel_ns = [f["t_exposure_ns"] - t_first for f in self.frames]  # from the first frame
        self._next = 0
        self._t0_mono_ns: int | None = None
        self._offset_ns = 0
        self.skipped = 0

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, timeout_s: float) -> StereoFrame:
        if self._next >= len(self.frames):
            raise RecordingEnded(f"recording {self.path}: ended after {len(self.frames)} frames")
        if self._t0_mono_ns is None:
            self._t0_mono_ns = timing.monotonic_ns()
            if self.rebase:
                self._offset_ns = now_ns() - self.frames[0]["t_exposure_ns"]
        i = self._next if self.speed is None else self._due_index(timeout_s)
        self.skipped += i - self._next
        self._next = i + 1
        return self._load(i)

    def _due_index(self, timeout_s: float) -> int:
        """Newest frame due now (sleeping until the next one is due, up to ``timeout_s``)."""
        elapsed_rec_ns = (timing.monotonic_ns() - self._t0_mono_ns) * self.speed
        wait_s = (self._rel_ns[self._next] - elapsed_rec_ns) / self.speed / 1e9
        if wait_s > timeout_s:
            timing.sleep_s(max(timeout_s, 0.0))
            raise PerceptionError(f"no frame from recording {self.path} (camera '{self.meta['camera']}') "
                                  f"for {timeout_s} s: the next one is due in {wait_s:.3f} s")
        if wait_s > 0:
            timing.sleep_s(wait_s)
            return self._next
        return max(self._next, bisect.bisect_right(self._rel_ns, elapsed_rec_ns) - 1)

    def _load(self, i: int) -> StereoFrame:
        e = self.frames[i]
        left, right = (self._imread(e[side]) for side in ("left", "right"))
        return StereoFrame(self.meta["camera"], e["seq"], e["t_exposure_ns"] + self._offset_ns, left, right,
                           self.K.copy(), float(self.meta["baseline_m"])).validate()

    def _imread(self, rel: str) -> np.ndarray:
        p = self.path / rel
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise PerceptionError(f"recording {self.path}: image {p} is missing or not a readable PNG")
        shape = (self.meta["height_px"], self.meta["width_px"], 3)
        if img.shape != shape:
            raise PerceptionError(f"recording {self.path}: image {p} is {img.shape}, meta.json says {shape}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


_META_KEYS = {"camera": str, "width_px": int, "height_px": int, "K": list, "baseline_m": (int, float)}


def _read_meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise PerceptionError(f"recording meta {path}: cannot read ({e.strerror or e})") from None
    except ValueError as e:
        raise PerceptionError(f"recording meta {path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise PerceptionError(f"{path}: not an agrt stereo recording (format must be '{FORMAT_NAME}')")
    if meta.get("version") != FORMAT_VERSION:
        raise PerceptionError(f"{path}: format version {meta.get('version')!r}; this build reads {FORMAT_VERSION}")
    for key, typ in _META_KEYS.items():
        if not isinstance(meta.get(key), typ):
            raise PerceptionError(f"{path}: key '{key}' missing or not {typ}")
    try:
        K = np.array(meta["K"], dtype=np.float64)
    except (TypeError, ValueError):
        K = None
    if K is None or K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise PerceptionError(f"{path}: K must be a 3x3 list of numbers, got {meta['K']!r}")
    return meta


def _read_index(path: Path) -> list[dict]:
    try:
        lines = path.read_text(encoding="utf-8").split("\n")
    except OSError as e:
        raise PerceptionError(f"recording index {path}: cannot read ({e.strerror or e})") from None
    torn = lines[-1] if lines[-1] else None  # text after the last newline: a write cut short
    frames: list[dict] = []
    for n, line in enumerate(lines[:-1], start=1):
        if line.strip():
            frames.append(_index_line(path, n, line, frames[-1] if frames else None))
    if torn is not None:
        log.warning("%s: ignoring a torn last line (%d chars)", path, len(torn))
    return frames


def _index_line(path: Path, n: int, line: str, prev: dict | None) -> dict:
    try:
        e = json.loads(line)
    except ValueError as err:
        raise PerceptionError(f"recording index {path} line {n}: not valid JSON ({err})") from None
    ok = (isinstance(e, dict) and all(isinstance(e.get(k), int) for k in ("seq", "t_exposure_ns"))
          and all(isinstance(e.get(k), str) for k in ("left", "right")))
    if not ok:
        raise PerceptionError(f"recording index {path} line {n}: needs int seq/t_exposure_ns and str "
                              f"left/right, got {line[:200]!r}")
    if prev is not None and (e["seq"] <= prev["seq"] or e["t_exposure_ns"] < prev["t_exposure_ns"]):
        raise PerceptionError(f"recording index {path} line {n}: seq/t_exposure_ns go backwards")
    return e


class RecordingTee(StereoSource):
    """Wraps a source and records every frame it returns, on a background thread (PNG
    encoding stays off the reader's path). When the queue is full a frame is not recorded
    (counted in ``dropped``); a write error stops recording (kept in ``error``, logged) but
    never breaks ``read``. ``close()`` flushes the queue, then closes the source."""

    def __init__(self, source: StereoSource, path: str | Path, *, queue_size: int = 16, png_compression: int = 1):
        self.source = source
        self.writer = RecordingWriter(path, png_compression=png_compression)
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="recording-tee", daemon=True)
        self._thread.start()

    def read(self, timeout_s: float) -> StereoFrame:
        frame = self.source.read(timeout_s)
        if self.error is None:
            try:
                self._queue.put_nowait(frame)
            except queue.Full:
                self.dropped += 1
        return frame

    def _run(self) -> None:
        while (frame := self._queue.get()) is not None:
            if self.error is not None:
                continue
            try:
                self.writer.write(frame)
            except Exception as e:  # disk full, permissions: stop recording, keep perceiving
                self.error = e
                log.error("recording to %s stopped: %s", self.writer.path, e)

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self.writer.close()
        self.source.close()
