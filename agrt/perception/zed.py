"""ZED Mini as a plain UVC camera through OpenCV (facts/drivers.md §4); no Stereolabs SDK.

The camera streams one **side-by-side** YUYV frame per exposure: left eye = columns
``[0, W)``, right eye = ``[W, 2W)``. Rectification uses the factory file ``SN<serial>.conf``
(INI, one ``[LEFT_CAM_<R>]``/``[RIGHT_CAM_<R>]`` section per resolution ``R`` and a
``[STEREO]`` section; see :meth:`ZedCalibration.parse`).

**Extrinsics convention (the baseline-sign ambiguity).** OpenCV's ``stereoRectify`` takes
``R, T`` with ``p_right = R @ p_left + T``. A camera whose right eye sits at ``+Baseline``
along the left eye's x axis therefore has ``T = (-Baseline, TY, TZ)`` (mm) and
``R = Rodrigues(RX, CV, RZ)``; this is the zed-opencv-native convention (zed-open-capture's
C++ sample passes ``+Baseline``, which places the right eye at -x). With it the rectified
``P2[0, 3] = -fx * baseline`` and disparities ``u_left - u_right`` are positive, which
``tests/test_stereo_sources.py`` checks on rendered images. The signs of TY/TZ follow the
same sample and are not verified on hardware (they are sub-millimetre on real units).

The rectified left camera is agrt's ``cam`` frame (DESIGN §1): the hand-eye calibration
``T_head_cam`` must be done with rectified images from this module.
"""

from __future__ import annotations

import configparser
import logging
import math
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from agrt import timing
from agrt.timing import now_ns
from agrt.errors import ConfigError, PerceptionError
from agrt.perception.stereo import StereoFrame, StereoSource

log = logging.getLogger(__name__)

ZED_MINI_BASELINE_M = 0.063  # nominal; the conf file's Baseline is authoritative
ZED_USB_VENDOR_ID = 0x2B03
ZED_MINI_VIDEO_PRODUCT_ID = 0xF682
CALIBRATION_DIRS = (Path.home() / "zed" / "settings", Path("/usr/local/zed/settings"))


@dataclass(frozen=True)
class VideoMode:
    name: str  # HD2K | HD1080 | HD720 | VGA
    calib_key: str  # suffix in the conf file: 2K | FHD | HD | VGA
    width_px: int  # per eye
    height_px: int
    fps: tuple[int, ...]

    @property
    def sbs_width_px(self) -> int:
        """Width of the side-by-side frame the camera sends (both eyes)."""
        return 2 * self.width_px


VIDEO_MODES: dict[str, VideoMode] = {m.name: m for m in (
    VideoMode("HD2K", "2K", 2208, 1242, (15,)),
    VideoMode("HD1080", "FHD", 1920, 1080, (15, 30)),
    VideoMode("HD720", "HD", 1280, 720, (15, 30, 60)),
    VideoMode("VGA", "VGA", 672, 376, (15, 30, 60, 100)),
)}


def video_mode(mode: str | VideoMode) -> VideoMode:
    """Look a mode up by name (``HD720``) or conf key (``HD``), case-insensitively."""
    if isinstance(mode, VideoMode):
        return mode
    key = str(mode).upper()
    for m in VIDEO_MODES.values():
        if key in (m.name, m.calib_key):
            return m
    allowed = [f"{m.name}/{m.calib_key}" for m in VIDEO_MODES.values()]
    raise ConfigError(f"unknown ZED video mode {mode!r}; allowed: {allowed}")


def mode_for_size(width_px: int, height_px: int) -> VideoMode:
    """The mode whose per-eye size is ``width_px x height_px`` (e.g. the rig's camera size)."""
    for m in VIDEO_MODES.values():
        if (m.width_px, m.height_px) == (width_px, height_px):
            return m
    sizes = [f"{m.width_px}x{m.height_px}" for m in VIDEO_MODES.values()]
    raise ConfigError(f"no ZED video mode has a per-eye size of {width_px}x{height_px}; allowed: {sizes}")


def find_calibration_file(serial: int, dirs=CALIBRATION_DIRS) -> Path:
    """``SN<serial>.conf`` in the zed-open-capture / SDK settings folders."""
    for d in dirs:
        p = Path(d) / f"SN{int(serial)}.conf"
        if p.is_file():
            return p
    raise ConfigError(f"calibration file SN{serial}.conf not found in {[str(d) for d in dirs]}; download it "
                      f"from https://calib.stereolabs.com/?SN={serial}")


_CAM_REQUIRED = ("fx", "fy", "cx", "cy", "k1", "k2")
_CAM_OPTIONAL = ("p1", "p2", "k3")  # absent -> 0, as the SDK reader does; listed in `defaulted`


@dataclass(frozen=True)
class ZedCalibration:
    """Factory calibration of one video mode. Raw (distorted) eyes; lengths in mm as in the file."""

    source: str  # file path, or "<text>"
    mode: VideoMode
    K_left: np.ndarray  # (3, 3) px
    dist_left: np.ndarray  # (5,) k1 k2 p1 p2 k3
    K_right: np.ndarray  # (3, 3) px
    dist_right: np.ndarray  # (5,)
    rvec_rad: np.ndarray  # (3,) RX, CV, RZ: Rodrigues vector of R (p_right = R @ p_left + T)
    baseline_mm: float  # > 0: right eye at +x of the left eye
    ty_mm: float
    tz_mm: float
    defaulted: tuple[str, ...] = ()  # optional keys absent from the file, taken as 0

    @property
    def R_right_left(self) -> np.ndarray:
        """(3, 3) rotation taking left-eye coordinates to right-eye coordinates."""
        return cv2.Rodrigues(self.rvec_rad.reshape(3, 1))[0]

    @property
    def T_right_left_mm(self) -> np.ndarray:
        """(3, 1) OpenCV stereo translation: (-Baseline, TY, TZ), see the module docstring."""
        return np.array([[-self.baseline_mm], [self.ty_mm], [self.tz_mm]], dtype=np.float64)

    @classmethod
    def parse(cls, source: str | Path, mode: str | VideoMode) -> "ZedCalibration":
        """Parse ``SN<serial>.conf`` for one mode. ``source`` is a path (``Path``, or a ``str``
        without ``[``) or the file's text. Raises ConfigError naming file, section and key."""
        vm = video_mode(mode)
        text, where = _read_source(source)
        ini = _ini_sections(text, where)
        r = vm.calib_key
        defaulted: list[str] = []
        K_l, d_l = _eye(ini, f"LEFT_CAM_{r}", where, vm, defaulted)
        K_r, d_r = _eye(ini, f"RIGHT_CAM_{r}", where, vm, defaulted)
        st = _section(ini, "STEREO", where)
        baseline = _number(st, "STEREO", "baseline", where)
        if baseline <= 0:
            raise ConfigError(f"{where}: [STEREO] Baseline={baseline} must be > 0 mm (right eye at +x)")
        rvec = np.array([_number(st, "STEREO", f"{k}_{r}".lower(), where) for k in ("RX", "CV", "RZ")])
        ty = _translation(st, "TY", r, where, defaulted)
        tz = _translation(st, "TZ", r, where, defaulted)
        if defaulted:
            log.info("%s: keys absent, taken as 0: %s", where, ", ".join(defaulted))
        return cls(where, vm, K_l, d_l, K_r, d_r, rvec, baseline, ty, tz, tuple(defaulted))


def _read_source(source: str | Path) -> tuple[str, str]:
    if isinstance(source, str) and "[" in source:
        return source, "<calibration text>"
    path = Path(source)
    try:
        return path.read_text(encoding="utf-8", errors="replace"), str(path)
    except OSError as e:
        raise ConfigError(f"cannot read ZED calibration file {path}: {e.strerror or e}") from None


def _ini_sections(text: str, where: str) -> dict[str, dict[str, str]]:
    """{SECTION (upper case): {key (lower case): raw value}}; the SDK reads INI case-insensitively."""
    cp = configparser.ConfigParser(interpolation=None, strict=False, delimiters=("=",),
                                   inline_comment_prefixes=(";", "#"))
    try:
        cp.read_string(text, source=where)
    except configparser.Error as e:
        first = str(e).splitlines()[0]
        raise ConfigError(f"{where}: not a ZED calibration (INI) file: {first}") from None
    out: dict[str, dict[str, str]] = {}
    for name in cp.sections():
        out.setdefault(name.upper(), {}).update(cp[name])
    return out


def _section(ini: dict, name: str, where: str) -> dict[str, str]:
    if name not in ini:
        raise ConfigError(f"{where}: section [{name}] missing; present: {sorted(ini)}")
    return ini[name]


def _number(sec: dict[str, str], section: str, key: str, where: str) -> float:
    if key not in sec:
        raise ConfigError(f"{where}: [{section}] key '{key}' missing")
    raw = sec[key]
    try:
        v = float(raw)
    except ValueError:
        raise ConfigError(f"{where}: [{section}] {key}={raw!r} is not a number "
                          "(decimal point must be '.')") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where}: [{section}] {key}={raw!r} is not finite")
    return v


def _eye(ini, section: str, where: str, vm: VideoMode, defaulted: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), dist (5,)) of one eye, checked against the mode's image size."""
    sec = _section(ini, section, where)
    v = {k: _number(sec, section, k, where) for k in _CAM_REQUIRED}
    for k in _CAM_OPTIONAL:
        if k in sec:
            v[k] = _number(sec, section, k, where)
        else:
            v[k] = 0.0
            defaulted.append(f"[{section}] {k}")
    if v["fx"] <= 0 or v["fy"] <= 0:
        raise ConfigError(f"{where}: [{section}] fx={v['fx']}, fy={v['fy']} must be > 0 px")
    if not (0 < v["cx"] < vm.width_px and 0 < v["cy"] < vm.height_px):
        raise ConfigError(f"{where}: [{section}] principal point ({v['cx']}, {v['cy']}) lies outside the "
                          f"{vm.width_px}x{vm.height_px} image of mode {vm.name}")
    K = np.array([[v["fx"], 0.0, v["cx"]], [0.0, v["fy"], v["cy"]], [0.0, 0.0, 1.0]])
    return K, np.array([v["k1"], v["k2"], v["p1"], v["p2"], v["k3"]])


def _translation(st: dict[str, str], name: str, r: str, where: str, defaulted: list[str]) -> float:
    """TY/TZ: the per-resolution key (``TY_HD``, read by zed-open-capture), else ``TY``, else 0."""
    for key in (f"{name}_{r}".lower(), name.lower()):
        if key in st:
            return _number(st, "STEREO", key, where)
    defaulted.append(f"[STEREO] {name}_{r}")
    return 0.0


class Rectification(NamedTuple):
    map_lx: np.ndarray  # (H, W) float32: raw left x for each rectified pixel
    map_ly: np.ndarray  # (H, W) float32
    map_rx: np.ndarray  # (H, W) float32
    map_ry: np.ndarray  # (H, W) float32
    K_rect: np.ndarray  # (3, 3) intrinsics of both rectified eyes (px)
    baseline_m: float  # > 0, right rectified eye at +baseline_m along x


def rectify_maps(calib: ZedCalibration, mode: str | VideoMode | None = None) -> Rectification:
    """Undistort-and-rectify maps for ``cv2.remap`` (alpha = 0: only valid pixels, same size)."""
    vm = calib.mode if mode is None else video_mode(mode)
    if vm.calib_key != calib.mode.calib_key:
        raise ConfigError(f"{calib.source}: calibration was parsed for mode {calib.mode.name}, not {vm.name}")
    size = (vm.width_px, vm.height_px)
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        calib.K_left, calib.dist_left, calib.K_right, calib.dist_right, size,
        calib.R_right_left, calib.T_right_left_mm, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0, newImageSize=size)
    if abs(P2[1, 3]) > 1e-6 * abs(P2[0, 3]) + 1e-9:
        raise ConfigError(f"{calib.source}: rectification came out vertical (P2 = {P2.tolist()}); "
                          "the extrinsics are not a side-by-side pair")
    baseline_m = float(-P2[0, 3] / P2[0, 0]) * 1e-3
    if not baseline_m > 0:
        raise ConfigError(f"{calib.source}: rectified baseline {baseline_m} m is not > 0 (right eye at -x?)")
    map_lx, map_ly = cv2.initUndistortRectifyMap(calib.K_left, calib.dist_left, R1, P1, size, cv2.CV_32FC1)
    map_rx, map_ry = cv2.initUndistortRectifyMap(calib.K_right, calib.dist_right, R2, P2, size, cv2.CV_32FC1)
    return Rectification(map_lx, map_ly, map_rx, map_ry, P1[:3, :3].copy(), baseline_m)


def default_capture_factory(device: int | str):
    """``cv2.VideoCapture`` on V4L2 (Linux) or the default backend elsewhere."""
    api = cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
    return cv2.VideoCapture(device, api)


class ZedUvcSource(StereoSource):
    """Rectified pairs from a ZED Mini on a UVC device.

    A grabber thread reads the device continuously and keeps only the newest raw frame, so
    V4L2's buffer queue never hands out stale images; ``read`` converts, splits and remaps
    the newest one. ``t_exposure_ns`` = host receive time (``now_ns()`` right after
    ``VideoCapture.read`` returns) minus ``latency_s`` (measure it per rig: it covers
    exposure-to-USB-transfer-end; the camera's own clock is not used). Stamps strictly
    increase. A failed ``read()`` of the device (disconnect, driver timeout) ends the
    source: every later ``read`` raises PerceptionError; close and reopen it.

    ``capture_factory(device)`` returns an object with the ``cv2.VideoCapture`` methods
    ``isOpened/read/set/get/release`` (tests inject a fake; the default opens V4L2).
    """

    def __init__(self, calib: ZedCalibration, *, device: int | str = 0, fps: int | None = None,
                 camera: str = "head", latency_s: float = 0.0, capture_factory=default_capture_factory,
                 black_level: int = 8):
        vm = calib.mode
        self.fps = max(vm.fps) if fps is None else int(fps)
        if self.fps not in vm.fps:
            raise ConfigError(f"ZED mode {vm.name} runs at {list(vm.fps)} fps, not {fps}")
        if not 0.0 <= latency_s < 1.0:
            raise ConfigError(f"camera '{camera}': latency_s={latency_s} outside [0, 1) s")
        self.mode, self.camera, self.device = vm, camera, device
        self.latency_ns = int(round(latency_s * 1e9))
        self.black_level = black_level
        self.rect = rectify_maps(calib)
        self._maps_l = cv2.convertMaps(self.rect.map_lx, self.rect.map_ly, cv2.CV_16SC2)  # ~2x faster remap
        self._maps_r = cv2.convertMaps(self.rect.map_rx, self.rect.map_ry, cv2.CV_16SC2)
        self._cap = _open_capture(capture_factory, device, vm, self.fps, camera)
        self._cond = threading.Condition()
        self._raw: tuple[np.ndarray, int, int] | None = None  # (image, t_receive_ns, grab count)
        self._grabbed, self._taken, self._failure = 0, 0, ""
        self._seq, self._last_t_ns = 0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name=f"zed-{camera}", daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        while not self._stop.is_set():
            why = "read() returned no frame"
            try:
                ok, img = self._cap.read()
            except cv2.error as e:
                ok, img, why = False, None, f"read() failed: {e}".strip()
            t_receive_ns = now_ns()
            with self._cond:
                if not ok or not isinstance(img, np.ndarray):
                    self._failure = (f"camera '{self.camera}' (device {self.device!r}): {why} after "
                                     f"{self._grabbed} frames; disconnected?")
                    self._cond.notify_all()
                    return
                self._grabbed += 1
                self._raw = (img, t_receive_ns, self._grabbed)
                self._cond.notify_all()

    def read(self, timeout_s: float) -> StereoFrame:
        deadline = timing.wall_monotonic_s() + timeout_s
        with self._cond:
            while self._raw is None or self._raw[2] == self._taken:
                if self._failure:
                    raise PerceptionError(self._failure)
                left_s = deadline - timing.wall_monotonic_s()
                if left_s <= 0:
                    raise PerceptionError(f"no frame from camera '{self.camera}' for {timeout_s} s "
                                          f"(device {self.device!r}, {self._grabbed} frames so far)")
                self._cond.wait(left_s)
            img, t_receive_ns, self._taken = self._raw
        return self._frame(img, t_receive_ns)

    def _frame(self, img: np.ndarray, t_receive_ns: int) -> StereoFrame:
        sbs = self._to_rgb(img)  # (H, 2W, 3) RGB
        where = f"camera '{self.camera}' frame {self._seq + 1}"
        if int(sbs[::4, ::4].max()) < self.black_level:
            raise PerceptionError(f"{where}: black frame (max level < {self.black_level}; lens covered or "
                                  "sensor not streaming yet)")
        if _uniform_bottom(sbs):
            raise PerceptionError(f"{where}: truncated frame (bottom rows are empty; partial USB transfer?)")
        w = self.mode.width_px
        left = cv2.remap(sbs[:, :w], *self._maps_l, cv2.INTER_LINEAR)
        right = cv2.remap(sbs[:, w:], *self._maps_r, cv2.INTER_LINEAR)
        t_ns = max(t_receive_ns - self.latency_ns, self._last_t_ns + 1)
        self._seq, self._last_t_ns = self._seq + 1, t_ns
        return StereoFrame(self.camera, self._seq, t_ns, left, right, self.rect.K_rect.copy(),
                           self.rect.baseline_m).validate()

    def _to_rgb(self, img: np.ndarray) -> np.ndarray:
        """BGR (OpenCV-converted) or raw YUYV, as (H, 2W, 3)/(H, 2W, 2)/flat -> (H, 2W, 3) RGB."""
        h, w2 = self.mode.height_px, self.mode.sbs_width_px
        if img.dtype == np.uint8:
            if img.shape == (h, w2, 3):
                return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            if img.shape == (h, w2, 2) or (img.ndim <= 2 and img.size == h * w2 * 2):
                return cv2.cvtColor(img.reshape(h, w2, 2), cv2.COLOR_YUV2RGB_YUYV)
        raise PerceptionError(f"camera '{self.camera}': truncated or malformed frame {img.shape} {img.dtype}; "
                              f"expected ({h}, {w2}, 3) BGR or ({h}, {w2}, 2) YUYV uint8 (mode {self.mode.name})")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)  # a blocked V4L2 read returns within its own timeout
        try:
            self._cap.release()
        except Exception:  # releasing a vanished device must not mask the caller's error
            log.debug("release of %r failed", self.device, exc_info=True)


def _open_capture(factory, device, vm: VideoMode, fps: int, camera: str):
    cap = factory(device)
    if cap is None or not cap.isOpened():
        raise PerceptionError(f"camera '{camera}': cannot open video device {device!r} (ZED Mini plugged into "
                              "USB3? udev rule installed? another process using it?)")
    cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"YUYV"))
    cap.set(cv2.CAP_PROP_FRAME_WIDTH, vm.sbs_width_px)
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, vm.height_px)
    cap.set(cv2.CAP_PROP_FPS, fps)
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 1)  # BGR out; raw YUYV is handled too where a backend ignores it
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    if got != (vm.sbs_width_px, vm.height_px):
        cap.release()
        raise PerceptionError(f"camera '{camera}': device {device!r} streams {got[0]}x{got[1]}, mode {vm.name} "
                              f"needs {vm.sbs_width_px}x{vm.height_px} (USB2 ports allow VGA only)")
    return cap


_EMPTY_RGB = {(0, 0, 0), tuple(int(x) for x in cv2.cvtColor(np.zeros((1, 2, 2), np.uint8),
                                                               cv2.COLOR_YUV2RGB_YUYV)[0, 0])}


def _uniform_bottom(sbs: np.ndarray, rows: int = 2) -> bool:
    """True if the last rows are one colour that an unfilled buffer has (black, or zero-YUYV green)."""
    tail = sbs[-rows:].reshape(-1, 3)
    first = tuple(int(x) for x in tail[0])
    return first in _EMPTY_RGB and bool(np.all(tail == tail[0]))
