"""ZED Mini over UVC: conf parsing, video modes, rectification on rendered views (the
baseline sign), and ZedUvcSource against a fake capture device (the hardware boundary)."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from agrt.timing import now_ns
from agrt.config import load_rig
from agrt.errors import ConfigError, PerceptionError
from agrt.geometry import inv_T, make_T
from agrt.perception.zed import (VIDEO_MODES, ZedCalibration, ZedUvcSource, mode_for_size, rectify_maps,
                                 video_mode)
from drivers.sim_scene import SimScene

W, H = 672, 376  # ZED Mini VGA, per eye
EYE = {"fx": 360.0, "fy": 360.5, "cx": 339.0, "cy": 186.0, "k1": 0, "k2": 0, "p1": 0, "p2": 0, "k3": 0}
EYE_R = {**EYE, "fx": 361.0, "fy": 361.2, "cx": 332.0, "cy": 189.5}
STEREO = {"Baseline": 63.0, "TY_VGA": 0.5, "TZ_VGA": -0.3, "RX_VGA": 0.004, "CV_VGA": -0.006, "RZ_VGA": 0.003}


def conf_text(left=EYE, right=EYE_R, stereo=STEREO, drop=()) -> str:
    """An SN<serial>.conf following facts/drivers.md §4 (plus an HD section and [MISC])."""
    sec = {"LEFT_CAM_VGA": left, "RIGHT_CAM_VGA": right, "LEFT_CAM_HD": {**left, "cx": 640.0, "cy": 360.0},
           "STEREO": stereo, "MISC": {"Sensor_ID": 1}}
    out = []
    for name, keys in sec.items():
        if name in drop:
            continue
        out.append(f"[{name}]")
        out += [f"{k}={v}" for k, v in keys.items() if f"{name}.{k}" not in drop]
        out.append("")
    return "\n".join(out)


def test_conf_parses_intrinsics_and_extrinsics(tmp_path):
    p = tmp_path / "SN12345.conf"
    p.write_text(conf_text())
    c = ZedCalibration.parse(p, "VGA")
    assert c.source == str(p) and c.mode is VIDEO_MODES["VGA"]
    np.testing.assert_allclose(c.K_left, [[360.0, 0, 339.0], [0, 360.5, 186.0], [0, 0, 1]])
    assert c.K_right[0, 2] == 332.0 and c.dist_left.shape == (5,)
    np.testing.assert_allclose(c.T_right_left_mm.ravel(), [-63.0, 0.5, -0.3])  # right eye at +x
    np.testing.assert_allclose(c.R_right_left, cv2.Rodrigues(np.array([0.004, -0.006, 0.003]))[0])
    assert c.defaulted == ()
    # Case-insensitive like the SDK; optional keys default to 0 and are reported.
    low = conf_text(stereo={"baseline": 62.5, "rx_vga": 0, "cv_vga": 0, "rz_vga": 0}, drop=("LEFT_CAM_VGA.p1",))
    c2 = ZedCalibration.parse(low.replace("[STEREO]", "[stereo]"), "vga")
    assert c2.baseline_mm == 62.5 and c2.source == "<calibration text>"
    assert "[LEFT_CAM_VGA] p1" in c2.defaulted and "[STEREO] TY_VGA" in c2.defaulted


@pytest.mark.parametrize("text, mode, needle", [
    (conf_text(drop=("RIGHT_CAM_VGA",)), "VGA", "section [RIGHT_CAM_VGA] missing"),
    (conf_text(), "HD720", "section [RIGHT_CAM_HD] missing"),
    (conf_text(drop=("LEFT_CAM_VGA.fy",)), "VGA", "[LEFT_CAM_VGA] key 'fy' missing"),
    (conf_text(drop=("STEREO.CV_VGA",)), "VGA", "[STEREO] key 'cv_vga' missing"),
    (conf_text(left={**EYE, "cx": "3,5"}), "VGA", "[LEFT_CAM_VGA] cx='3,5' is not a number"),
    (conf_text(stereo={**STEREO, "Baseline": -63}), "VGA", "Baseline=-63.0 must be > 0"),
    (conf_text(left={**EYE, "cx": 1339.0}), "VGA", "principal point (1339.0, 186.0) lies outside"),
])
def test_malformed_conf_names_file_section_and_key(tmp_path, text, mode, needle):
    p = tmp_path / "SN7.conf"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        ZedCalibration.parse(p, mode)
    assert needle in str(e.value) and str(p) in str(e.value)


def test_conf_file_missing_or_not_ini(tmp_path):
    with pytest.raises(ConfigError, match="SN1.conf"):
        ZedCalibration.parse(tmp_path / "SN1.conf", "VGA")
    (tmp_path / "SN2.conf").write_text("<html>301 Moved Permanently</html>")
    with pytest.raises(ConfigError, match="not a ZED calibration"):
        ZedCalibration.parse(tmp_path / "SN2.conf", "VGA")


def test_video_mode_table():
    sizes = {m.name: (m.sbs_width_px, m.height_px, m.fps) for m in VIDEO_MODES.values()}
    assert sizes == {"HD2K": (4416, 1242, (15,)), "HD1080": (3840, 1080, (15, 30)),
                     "HD720": (2560, 720, (15, 30, 60)), "VGA": (1344, 376, (15, 30, 60, 100))}
    assert video_mode("hd") is VIDEO_MODES["HD720"] and video_mode("FHD") is VIDEO_MODES["HD1080"]
    assert mode_for_size(672, 376) is VIDEO_MODES["VGA"]
    with pytest.raises(ConfigError, match="allowed"):
        video_mode("4K")
    with pytest.raises(ConfigError, match="640x480"):
        mode_for_size(640, 480)


# ---------------------------------------------------------------- rectification on rendered views
def look_at(eye, target) -> np.ndarray:
    """T_world_cam (OpenCV axes) at ``eye`` looking at ``target``, image x roughly horizontal."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    return make_T(np.stack([x, np.cross(z, x), z], 1), eye)


@pytest.fixture(scope="module")
def scene() -> SimScene:
    return SimScene.from_rig(load_rig("ur5_yam"))


T_WORLD_LEFT = look_at(np.array([0.12, -0.45, 0.45]), [0.12, 0.08, 0.0])


def render_raw_pair(scene, calib: ZedCalibration):
    """Raw (undistorted: the renderer has no lens model) left/right views of a physical rig
    whose right eye follows the conf file: p_right = R p_left + T with T = (-Baseline, TY, TZ)."""
    T_right_left = make_T(calib.R_right_left, calib.T_right_left_mm.ravel() * 1e-3)
    T_world_right = T_WORLD_LEFT @ inv_T(T_right_left)
    assert T_world_right[:3, 3] @ T_WORLD_LEFT[:3, 0] - T_WORLD_LEFT[:3, 3] @ T_WORLD_LEFT[:3, 0] > 0.06
    left, _ = scene.render(T_WORLD_LEFT, calib.K_left, W, H)
    right, _ = scene.render(T_world_right, calib.K_right, W, H)
    return left, right


def sphere_centroids(rgb) -> np.ndarray:
    """(3, 2) sub-pixel (u, v) centroids of the orange spheres, sorted by u."""
    f = rgb.astype(np.float32) / 255
    mask = ((f[..., 0] > 0.6) & (f[..., 1] > 0.2) & (f[..., 1] < 0.6) & (f[..., 2] < 0.2)).astype(np.uint8)
    n, _, stats, cen = cv2.connectedComponentsWithStats(mask)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] > 30]
    assert len(keep) == 3
    return cen[sorted(keep, key=lambda i: cen[i, 0])]


def test_rectified_rows_align_and_disparity_is_positive(scene):
    calib = ZedCalibration.parse(conf_text(), "VGA")
    rect = rectify_maps(calib)
    assert abs(rect.baseline_m - 0.063) < 1e-4
    raw_l, raw_r = render_raw_pair(scene, calib)
    left = cv2.remap(raw_l, rect.map_lx, rect.map_ly, cv2.INTER_LINEAR)
    right = cv2.remap(raw_r, rect.map_rx, rect.map_ry, cv2.INTER_LINEAR)
    cl, cr = sphere_centroids(left), sphere_centroids(right)
    assert np.abs(cl[:, 1] - cr[:, 1]).max() < 0.15  # same features on the same row
    d_px = cl[:, 0] - cr[:, 0]
    assert np.all(d_px > 20)  # right eye at +x: features move left in the right image
    T_left_world = inv_T(T_WORLD_LEFT)
    centres_cam = np.array(load_rig("ur5_yam").spheres.centres_world_m) @ T_left_world[:3, :3].T + T_left_world[:3, 3]
    z_m = centres_cam[np.argsort(centres_cam[:, 0] / centres_cam[:, 2]), 2]  # in the order of u
    np.testing.assert_allclose(d_px, rect.K_rect[0, 0] * rect.baseline_m / z_m, rtol=0.03)
    # The other sign (T = +Baseline) claims the right eye at -x and leaves rows misaligned.
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        calib.K_left, calib.dist_left, calib.K_right, calib.dist_right, (W, H), calib.R_right_left,
        calib.T_right_left_mm * [[-1], [1], [1]], flags=cv2.CALIB_ZERO_DISPARITY, alpha=0, newImageSize=(W, H))
    assert P2[0, 3] > 0
    wl = cv2.remap(raw_l, *cv2.initUndistortRectifyMap(calib.K_left, calib.dist_left, R1, P1, (W, H), cv2.CV_32FC1),
                   cv2.INTER_LINEAR)
    wr = cv2.remap(raw_r, *cv2.initUndistortRectifyMap(calib.K_right, calib.dist_right, R2, P2, (W, H),
                                                       cv2.CV_32FC1), cv2.INTER_LINEAR)
    assert np.abs(sphere_centroids(wl)[:, 1] - sphere_centroids(wr)[:, 1]).max() > 0.3


def test_a_positive_baseline_translation_is_rejected():
    calib = ZedCalibration.parse(conf_text(), "VGA")
    flipped = ZedCalibration(calib.source, calib.mode, calib.K_left, calib.dist_left, calib.K_right,
                             calib.dist_right, calib.rvec_rad, -calib.baseline_mm, calib.ty_mm, calib.tz_mm)
    with pytest.raises(ConfigError, match="not > 0"):
        rectify_maps(flipped)


# ---------------------------------------------------------------- ZedUvcSource with a fake device
EYE_IDEAL = {**EYE, "fx": 360.0, "fy": 360.0, "cx": 336.0, "cy": 188.0}
IDEAL = conf_text(EYE_IDEAL, EYE_IDEAL, {"Baseline": 63.0, "RX_VGA": 0, "CV_VGA": 0, "RZ_VGA": 0})  # rectified already


class FakeCapture:
    """cv2.VideoCapture stand-in streaming like a live camera: every ``period_s`` it returns the
    frame last given to ``serve``; after ``unplug`` read() fails."""

    def __init__(self, frame: np.ndarray, *, period_s: float = 0.005, size=(2 * W, H), opened: bool = True):
        self.frame, self.period_s, self.size, self.opened = frame, period_s, size, opened
        self.props: dict[int, float] = {}
        self.unplugged = self.released = False
        self.reads = 0

    def isOpened(self):  # noqa: N802 - cv2 API
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def get(self, prop):
        sizes = {cv2.CAP_PROP_FRAME_WIDTH: self.size[0], cv2.CAP_PROP_FRAME_HEIGHT: self.size[1]}
        return float(sizes.get(prop, self.props.get(prop, 0.0)))

    def read(self):
        time.sleep(self.period_s)
        if self.unplugged:
            return False, None
        self.reads += 1
        return True, self.frame.copy()

    def serve(self, frame):
        self.frame = frame

    def release(self):
        self.released = True


def rgb_to_yuyv(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB -> (H, W, 2) YUYV, BT.601 video range (the inverse of COLOR_YUV2RGB_YUYV)."""
    f = rgb.astype(np.float32)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    y = 16 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128 + 0.439 * r - 0.368 * g - 0.071 * b
    out = np.empty(rgb.shape[:2] + (2,), np.float32)
    out[..., 0] = y
    out[:, 0::2, 1] = 0.5 * (u[:, 0::2] + u[:, 1::2])
    out[:, 1::2, 1] = 0.5 * (v[:, 0::2] + v[:, 1::2])
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def sbs_rgb(scene) -> np.ndarray:
    """(H, 2W, 3) side-by-side RGB of the ideal rig (no distortion, pure 63 mm x offset)."""
    left, right = render_raw_pair(scene, ZedCalibration.parse(IDEAL, "VGA"))
    return np.hstack([left, right])


def open_source(fake, **kw) -> ZedUvcSource:
    kw = {"device": "/dev/video9", "fps": 30, **kw}
    return ZedUvcSource(ZedCalibration.parse(IDEAL, "VGA"), capture_factory=lambda dev: fake, **kw)


@pytest.mark.parametrize("fmt", ["bgr", "yuyv"])
def test_uvc_source_splits_converts_and_requests_the_mode(sbs_rgb, fmt):
    raw = cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR) if fmt == "bgr" else rgb_to_yuyv(sbs_rgb)
    fake = FakeCapture(raw)
    with open_source(fake, latency_s=0.02) as src:
        t_before = now_ns()
        f = src.read(2.0)
    assert fake.props[cv2.CAP_PROP_FRAME_WIDTH] == 1344 and fake.props[cv2.CAP_PROP_FPS] == 30
    assert fake.props[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"YUYV") and fake.released
    assert f.left.shape == (H, W, 3) and f.right.shape == (H, W, 3) and f.baseline_m == pytest.approx(0.063)
    tol = 1.0 if fmt == "bgr" else 3.0  # YUYV: chroma is shared by pixel pairs
    assert np.abs(f.left.astype(int) - sbs_rgb[:, :W]).mean() < tol
    assert np.abs(f.right.astype(int) - sbs_rgb[:, W:]).mean() < tol
    assert f.t_exposure_ns < now_ns() - 20_000_000 and f.t_exposure_ns > t_before - 40_000_000


def test_uvc_source_timestamps_increase_and_frames_are_new(sbs_rgb):
    fake = FakeCapture(cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR))
    with open_source(fake) as src:
        frames = [src.read(2.0) for _ in range(5)]
    t = [f.t_exposure_ns for f in frames]
    assert np.all(np.diff(t) > 0) and [f.seq for f in frames] == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("bad, needle", [
    ("short", "truncated or malformed frame (300, 1344, 3)"),
    ("bottom", "truncated frame"),
    ("black", "black frame"),
])
def test_uvc_source_rejects_truncated_and_black_frames(sbs_rgb, bad, needle):
    yuyv = rgb_to_yuyv(sbs_rgb)
    if bad == "short":
        raw = cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR)[:300]
    elif bad == "bottom":
        raw = yuyv.copy()
        raw[H // 2:] = 0  # buffer filled only half-way
    else:
        raw = np.zeros_like(yuyv)
        raw[..., 1] = 128  # YUYV black
    fake = FakeCapture(raw)
    with open_source(fake) as src:
        with pytest.raises(PerceptionError, match=re.escape(needle)):
            src.read(2.0)
        fake.serve(yuyv)  # the source recovers with the next good frame
        for _ in range(10):
            try:
                assert src.read(2.0).left.shape == (H, W, 3)
                break
            except PerceptionError:
                continue
        else:
            pytest.fail("no good frame after the bad one")


def test_uvc_source_disconnect_and_timeout(sbs_rgb):
    fake = FakeCapture(cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR))
    with open_source(fake) as src:
        src.read(2.0)
        fake.unplugged = True
        with pytest.raises(PerceptionError, match="disconnected"):
            for _ in range(10):
                src.read(2.0)
        with pytest.raises(PerceptionError, match="disconnected"):  # stays dead
            src.read(0.1)
    slow = FakeCapture(cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR), period_s=0.5)
    with open_source(slow, camera="head") as src:
        with pytest.raises(PerceptionError, match="no frame from camera 'head' for 0.1 s"):
            src.read(0.1)


def test_uvc_source_open_errors(sbs_rgb):
    frame = cv2.cvtColor(sbs_rgb, cv2.COLOR_RGB2BGR)
    with pytest.raises(PerceptionError, match="cannot open video device '/dev/video9'"):
        open_source(FakeCapture(frame, opened=False))
    usb2 = FakeCapture(frame, size=(1280, 480))
    with pytest.raises(PerceptionError, match="streams 1280x480.*needs 1344x376"):
        open_source(usb2)
    assert usb2.released
    with pytest.raises(ConfigError, match="not 25"):
        open_source(FakeCapture(frame), fps=25)


# ---------------------------------------------------------------- hardware (never in CI)
def row_alignment(left, right) -> tuple[float, float, int]:
    """(median |v_l - v_r| px, fraction of u_l - u_r > 0, matches) of ORB matches of a pair."""
    orb = cv2.ORB_create(2000)
    kl, dl = orb.detectAndCompute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), None)
    kr, dr = orb.detectAndCompute(cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dl, dr)
    pl = np.array([kl[m.queryIdx].pt for m in matches])
    pr = np.array([kr[m.trainIdx].pt for m in matches])
    near_row = np.abs(pl[:, 1] - pr[:, 1]) < 4  # drop gross mismatches
    return (float(np.median(np.abs(pl[near_row, 1] - pr[near_row, 1]))),
            float(np.mean(pl[near_row, 0] - pr[near_row, 0] > 0)), int(near_row.sum()))


@pytest.mark.hardware
def test_real_zed_mini_rows_align_with_positive_disparity():
    """AGRT_ZED_CONF=~/zed/settings/SN<serial>.conf [AGRT_ZED_DEVICE=/dev/video0] pytest -m hardware
    with a textured scene 0.5-2 m in front of the camera."""
    conf = os.environ.get("AGRT_ZED_CONF")
    if not conf:
        pytest.skip("set AGRT_ZED_CONF to the camera's SN<serial>.conf")
    calib = ZedCalibration.parse(Path(conf).expanduser(), os.environ.get("AGRT_ZED_MODE", "VGA"))
    with ZedUvcSource(calib, device=os.environ.get("AGRT_ZED_DEVICE", 0)) as src:
        frames = [src.read(3.0) for _ in range(10)]
    assert np.all(np.diff([f.t_exposure_ns for f in frames]) > 0)
    dv_px, positive, n = row_alignment(frames[-1].left, frames[-1].right)
    assert n > 50 and dv_px < 0.5 and positive > 0.9, (dv_px, positive, n)
