"""World calibration from three spheres (DESIGN §1) and drift monitoring during the run.

Pipeline: segment both rectified images -> match blobs by epipolar row, disparity and size
-> triangulate the sub-pixel centroids (corrected for the perspective offset of a sphere's
silhouette) -> label b0, b1, b2 -> validate the triangle -> ``T_cam_world`` from the axes
-> ``T_world_pbase = T_world_cam @ inv(T_pbase_cam)`` with the neck's FK at exposure time.

Dense stereo depth is not used: a sphere fit to SGBM depth is biased by ~10 mm, the
centroid triangulation is within ~1-2 mm (DESIGN §1).
"""

from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agrt import timing
from agrt.config.calibration import CalibrationConfig  # re-exported: rig key ``calibration``
from agrt.config.rig import SphereConfig
from agrt.errors import PerceptionError
from agrt.geometry import inv_T, is_rigid, make_T, pose_error, rotation_angle, transform_points
from agrt.perception.segmentation import Blob, SphereSegmenter
from agrt.perception.stereo import StereoFrame

FORMAT = "agrt.world_calibration"
VERSION = 1
MAX_BLOBS = 6  # per image; more is clutter, not three spheres




class CalibrationError(PerceptionError):
    """The spheres could not be found, matched or labelled, or their triangle does not match
    the configuration; nothing may move on this calibration."""


class DriftAlarm(CalibrationError):
    """The spheres are no longer where the calibration predicts them."""

    def __init__(self, msg: str, report: "DriftReport"):
        super().__init__(msg)
        self.report = report


# ---------------------------------------------------------------- detection and triangulation
def _project(c_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.array([K[0, 0] * c_cam[0] / c_cam[2] + K[0, 2], K[1, 1] * c_cam[1] / c_cam[2] + K[1, 2]])


def silhouette_ellipse(c_cam: np.ndarray, radius_m: float, K: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre (2,) in pixels, equivalent radius sqrt(area / pi) in pixels) of the image of a
    sphere. The outline is the cone ``(a . X)^2 = cos^2(alpha) |X|^2`` cut by z = 1; its
    ellipse centre lies ~ f alpha^2 tan(theta) / cos^2(theta) outward of the projected centre."""
    n = float(np.linalg.norm(c_cam))
    if c_cam[2] <= radius_m or n <= radius_m:
        raise CalibrationError(f"sphere at {np.round(c_cam, 3).tolist()} m is not in front of the camera")
    a = c_cam / n
    M = np.outer(a, a) - (1.0 - (radius_m / n) ** 2) * np.eye(3)  # X^T M X = 0 on the outline
    A, b, c = M[:2, :2], M[:2, 2], M[2, 2]
    x0 = -np.linalg.solve(A, b)  # conic centre, normalised coordinates
    k = b @ x0 + c  # (x - x0)^T A (x - x0) = -k
    area_n = np.pi * abs(k) / np.sqrt(np.linalg.det(A))
    centre_px = np.array([K[0, 0] * x0[0] + K[0, 2], K[1, 1] * x0[1] + K[1, 2]])
    return centre_px, float(np.sqrt(area_n * K[0, 0] * K[1, 1] / np.pi))


def triangulate(uv_left: np.ndarray, uv_right: np.ndarray, K: np.ndarray, baseline_m: float) -> np.ndarray:
    """Point (3,) in the left camera frame from a rectified pixel pair (u, v) each."""
    d = uv_left[0] - uv_right[0]
    if d <= 0:
        raise CalibrationError(f"non-positive disparity {d:.2f} px")
    z = K[0, 0] * baseline_m / d
    v = 0.5 * (uv_left[1] + uv_right[1])
    return np.array([(uv_left[0] - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def sphere_centre(bl: Blob, br: Blob, K: np.ndarray, baseline_m: float, radius_m: float, iters: int) -> np.ndarray:
    """Sphere centre (3,) in the left camera frame from its left/right blobs: triangulate the
    centroids, then remove the silhouette's perspective offset predicted at that centre."""
    uv_l, uv_r = np.array([bl.u_px, bl.v_px]), np.array([br.u_px, br.v_px])
    c = triangulate(uv_l, uv_r, K, baseline_m)
    shift = np.array([baseline_m, 0.0, 0.0])  # left camera frame -> right camera frame
    for _ in range(iters):
        off_l = silhouette_ellipse(c, radius_m, K)[0] - _project(c, K)
        off_r = silhouette_ellipse(c - shift, radius_m, K)[0] - _project(c - shift, K)
        c = triangulate(uv_l - off_l, uv_r - off_r, K, baseline_m)
    return c


def _pair_cost(bl: Blob, br: Blob, K, baseline_m, radius_m, cfg: CalibrationConfig) -> float:
    """Matching cost of a left/right blob pair, inf when a gate fails (row, disparity range,
    blob sizes vs the size a sphere at the disparity's depth must have)."""
    dv, d = abs(bl.v_px - br.v_px), bl.u_px - br.u_px
    if dv > cfg.row_tol_px or d <= 0:
        return np.inf
    c = triangulate(np.array([bl.u_px, bl.v_px]), np.array([br.u_px, br.v_px]), K, baseline_m)
    if not cfg.depth_min_m <= c[2] <= cfg.depth_max_m:
        return np.inf
    shift = np.array([baseline_m, 0.0, 0.0])
    r_l = silhouette_ellipse(c, radius_m, K)[1]
    r_r = silhouette_ellipse(c - shift, radius_m, K)[1]
    err_l, err_r = np.log(bl.radius_px / r_l), np.log(br.radius_px / r_r)
    if max(abs(err_l), abs(err_r)) > np.log1p(cfg.size_tol):
        return np.inf
    return dv / cfg.row_tol_px + (abs(err_l) + abs(err_r)) / np.log1p(cfg.size_tol)


def _best_matching(cost: np.ndarray) -> list[tuple[int, int]]:
    """Most pairs first, then least total cost; cost (nL, nR) with inf = forbidden."""
    nL, nR = cost.shape
    best: tuple[int, float, list] = (-1, np.inf, [])
    for perm in itertools.permutations(range(max(nL, nR)), nL):
        pairs = [(i, j) for i, j in enumerate(perm) if j < nR and np.isfinite(cost[i, j])]
        total = float(sum(cost[i, j] for i, j in pairs))
        if len(pairs) > best[0] or (len(pairs) == best[0] and total < best[1]):
            best = (len(pairs), total, pairs)
    return best[2]


def _describe(blobs: list[Blob], limit: int = 4) -> str:
    return "; ".join(b.describe() for b in blobs[:limit]) + (" ..." if len(blobs) > limit else "")


def _segment(segmenter: SphereSegmenter, rgb: np.ndarray, side: str) -> tuple[list[Blob], list[Blob]]:
    """(candidates, rejected components of at least 20 px) of one image."""
    all_blobs = segmenter.segment_all(rgb)
    ok = [b for b in all_blobs if b.ok]
    rejected = [b for b in all_blobs if not b.ok and b.area_px >= 20]
    if len(ok) > MAX_BLOBS:
        raise CalibrationError(f"{len(ok)} sphere-like blobs in the {side} image (expected 3, at most "
                               f"{MAX_BLOBS} are examined): clutter of the sphere colour? {_describe(ok)}")
    return ok, rejected


def _rejected_note(rej_l: list[Blob], rej_r: list[Blob]) -> str:
    if not rej_l and not rej_r:
        return ""
    return f"; rejected components: left [{_describe(rej_l)}], right [{_describe(rej_r)}]"


def detect_sphere_centres(frame: StereoFrame, segmenter: SphereSegmenter, radius_m: float,
                          cfg: CalibrationConfig | None = None) -> np.ndarray:
    """Centres (3, 3) of the three spheres in the left camera frame (metres), unlabelled
    (rows in left-image blob order). Raises CalibrationError with the counts."""
    cfg = cfg or CalibrationConfig()
    frame.validate()
    (left, rej_l), (right, rej_r) = _segment(segmenter, frame.left, "left"), _segment(segmenter, frame.right, "right")
    note = _rejected_note(rej_l, rej_r)
    if not left and not right:
        raise CalibrationError(f"no sphere blobs found in either image ({segmenter.describe()}); check the colour "
                               f"thresholds and the light{note}")
    cost = np.array([[_pair_cost(bl, br, frame.K, frame.baseline_m, radius_m, cfg) for br in right] for bl in left])
    pairs = _best_matching(cost.reshape(len(left), len(right)))
    counts = f"{len(left)} blob(s) left, {len(right)} right, {len(pairs)} matched"
    if len(pairs) > 3:
        raise CalibrationError(f"{len(pairs)} spheres found, expected 3 ({counts}): an extra object of the "
                               f"sphere colour is in view{note}")
    un_l = [b for i, b in enumerate(left) if i not in {p[0] for p in pairs}]
    un_r = [b for j, b in enumerate(right) if j not in {p[1] for p in pairs}]
    if un_l or un_r:
        raise CalibrationError(f"unmatched sphere blobs ({counts}): left [{_describe(un_l)}], right "
                               f"[{_describe(un_r)}]; occluded in one view, out of the depth range "
                               f"[{cfg.depth_min_m}, {cfg.depth_max_m}] m or not a {radius_m * 1e3:.0f} mm "
                               f"sphere{note}")
    if len(pairs) < 3:
        raise CalibrationError(f"only {len(pairs)} of 3 spheres found ({counts}): a sphere is missing, "
                               f"occluded or out of view{note}")
    it = cfg.perspective_iters
    return np.array([sphere_centre(left[i], right[j], frame.K, frame.baseline_m, radius_m, it) for i, j in pairs])


# ---------------------------------------------------------------- labelling and the world frame
def _angle_deg(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> float:
    """Angle at p1 of the triangle (degrees)."""
    a, b = p0 - p1, p2 - p1
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def _configured(spec: SphereConfig) -> np.ndarray:
    return np.array(spec.centres_world_m, dtype=float)  # (3, 3): b0, b1, b2 in world


def label_spheres(centres_cam: np.ndarray, spec: SphereConfig, dist_tol_m: float = 0.005) -> tuple:
    """(b0, b1, b2) from unordered centres (3, 3) in the camera frame: b1 is the vertex whose
    angle is nearest the configured one at b1; b0/b2 make z = (b2-b1) x (b0-b1) point towards
    the camera. Where the configured |b0-b1| and |b2-b1| differ, they must agree with that
    choice, else the layout is mirrored and CalibrationError is raised."""
    P = np.asarray(centres_cam, dtype=float)
    if P.shape != (3, 3) or not np.all(np.isfinite(P)):
        raise CalibrationError(f"need 3 finite sphere centres (3, 3), got shape {P.shape}")
    c0, c1, c2 = _configured(spec)
    ang = [_angle_deg(P[(i + 1) % 3], P[i], P[(i + 2) % 3]) for i in range(3)]
    i1 = int(np.argmin(np.abs(np.array(ang) - _angle_deg(c0, c1, c2))))
    j, k = (i1 + 1) % 3, (i1 + 2) % 3
    b1 = P[i1]
    z_jk = np.cross(P[k] - b1, P[j] - b1)  # z for b0 = P[j], b2 = P[k]
    if np.linalg.norm(z_jk) < 1e-9:
        raise CalibrationError(f"sphere centres are collinear: {np.round(P, 4).tolist()}")
    b0, b2 = (P[j], P[k]) if z_jk @ -b1 > 0 else (P[k], P[j])
    d01, d21 = np.linalg.norm(c0 - c1), np.linalg.norm(c2 - c1)
    if abs(d01 - d21) > 2 * dist_tol_m:
        err_kept = abs(np.linalg.norm(b0 - b1) - d01) + abs(np.linalg.norm(b2 - b1) - d21)
        err_swap = abs(np.linalg.norm(b2 - b1) - d01) + abs(np.linalg.norm(b0 - b1) - d21)
        if err_swap < err_kept:
            raise CalibrationError(
                f"sphere layout is mirrored: with z towards the camera |b0-b1| = "
                f"{np.linalg.norm(b0 - b1) * 1e3:.1f} mm "
                f"and |b2-b1| = {np.linalg.norm(b2 - b1) * 1e3:.1f} mm, configured {d01 * 1e3:.1f} and "
                f"{d21 * 1e3:.1f} mm; check the placement (b0 on +y, b2 on +x of b1) or the camera is below the table")
    return b0, b1, b2


def world_from_spheres(b0: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """T_cam_world (4, 4) of DESIGN §1: x = n(b2-b1), y0 = n(b0-b1), z = n(x × y0),
    y = z × x; columns are the world axes in camera coordinates, origin b1."""
    ex, ey0 = np.asarray(b2, float) - b1, np.asarray(b0, float) - b1
    nx, ny = np.linalg.norm(ex), np.linalg.norm(ey0)
    if nx < 1e-6 or ny < 1e-6:
        raise CalibrationError("coincident sphere centres: the world axes are undefined")
    x, y0 = ex / nx, ey0 / ny
    z = np.cross(x, y0)
    if np.linalg.norm(z) < 1e-6:
        raise CalibrationError("collinear sphere centres: the world axes are undefined")
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), np.asarray(b1, float))


def T_world_spheres(spec: SphereConfig) -> np.ndarray:
    """Frame of the configured sphere triangle in world (identity for the canonical layout
    b1 = 0, b2 on +x, b0 in the +y half-plane). Raises when it is mirrored (z down)."""
    c0, c1, c2 = _configured(spec)
    T = world_from_spheres(c0, c1, c2)
    if T[2, 2] <= 0:
        raise CalibrationError(f"configured sphere centres {spec.centres_world_m} give a world z axis pointing "
                               f"down: (b2-b1) x (b0-b1) must point up")
    return T


def validate(b0: np.ndarray, b1: np.ndarray, b2: np.ndarray, spec: SphereConfig,
             cfg: CalibrationConfig | None = None) -> dict:
    """Angle at b1 and distances vs configured; returns the errors, raises CalibrationError
    (measured vs expected) beyond tolerance."""
    cfg = cfg or CalibrationConfig()
    c0, c1, c2 = _configured(spec)
    ang, ang_cfg = _angle_deg(b0, b1, b2), _angle_deg(c0, c1, c2)
    names = ("b0-b1", "b1-b2", "b0-b2")
    meas = [np.linalg.norm(b0 - b1), np.linalg.norm(b1 - b2), np.linalg.norm(b0 - b2)]
    want = [np.linalg.norm(c0 - c1), np.linalg.norm(c1 - c2), np.linalg.norm(c0 - c2)]
    bad = [f"|{n}| {m * 1e3:.1f} mm vs {w * 1e3:.1f} mm" for n, m, w in zip(names, meas, want)
           if abs(m - w) > cfg.dist_tol_m]
    if abs(ang - ang_cfg) > cfg.angle_tol_deg:
        bad.insert(0, f"angle at b1 {ang:.2f} deg vs {ang_cfg:.2f} deg (tol {cfg.angle_tol_deg})")
    if bad:
        raise CalibrationError(f"sphere triangle does not match the configuration (distance tol "
                               f"{cfg.dist_tol_m * 1e3:.1f} mm): " + "; ".join(bad))
    return {"angle_error_deg": ang - ang_cfg, "distance_error_m": [float(m - w) for m, w in zip(meas, want)]}


# ---------------------------------------------------------------- calibration result
@dataclass
class CalibrationResult:
    T_world_pbase: np.ndarray  # (4, 4) perception arm base in world
    T_world_cam: np.ndarray  # (4, 4) camera at the calibration frame
    centres_cam_m: np.ndarray  # (3, 3) b0, b1, b2 in that camera frame
    sphere_residual_m: np.ndarray  # (3,) |T_world_cam @ b_i - configured b_i|
    angle_error_deg: float  # angle at b1, measured - configured
    distance_error_m: np.ndarray  # (3,) |b0-b1|, |b1-b2|, |b0-b2|, measured - configured
    rig: str = ""
    camera: str = ""
    frame_seq: int = -1
    t_exposure_ns: int = 0
    created_unix_s: float = field(default_factory=lambda: timing.wall_ns() / 1e9)  # wall, on any clock
    n_views: int = 1  # frames (neck poses) averaged into T_world_pbase

    @property
    def max_residual_m(self) -> float:
        return float(np.max(self.sphere_residual_m))

    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION, "rig": self.rig, "camera": self.camera,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.created_unix_s)),
            "created_unix_s": self.created_unix_s, "frame_seq": self.frame_seq, "t_exposure_ns": self.t_exposure_ns,
            "T_world_pbase": self.T_world_pbase.tolist(), "T_world_cam": self.T_world_cam.tolist(),
            "centres_cam_m": self.centres_cam_m.tolist(), "n_views": self.n_views,
            "residuals": {"sphere_m": self.sphere_residual_m.tolist(), "angle_deg": self.angle_error_deg,
                          "distance_m": self.distance_error_m.tolist()},
        }

    def save(self, path: str | Path) -> Path:
        """Write JSON atomically (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path, rig: str | None = None) -> "CalibrationResult":
        """Read a file written by ``save``; CalibrationError naming the file for anything wrong
        (missing, not JSON, other format or version, bad transforms, another rig)."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"{path}: calibration file not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CalibrationError(f"{path}: not a readable JSON calibration file: {e}") from None
        try:
            return cls._from_json(d, rig)
        except (KeyError, TypeError, ValueError, CalibrationError) as e:
            raise CalibrationError(f"{path}: malformed calibration file: {type(e).__name__}: {e}") from None

    @classmethod
    def _from_json(cls, d: dict, rig: str | None) -> "CalibrationResult":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"format must be '{FORMAT}'")
        if d.get("version") != VERSION:
            raise ValueError(f"version {d.get('version')!r} is not supported (this build reads {VERSION})")
        if rig is not None and d["rig"] != rig:
            raise ValueError(f"calibration is for rig '{d['rig']}', not '{rig}'")
        T_wp, T_wc = (np.array(d[k], dtype=float) for k in ("T_world_pbase", "T_world_cam"))
        for name, T in (("T_world_pbase", T_wp), ("T_world_cam", T_wc)):
            if not is_rigid(T, tol=1e-6):
                raise ValueError(f"{name} is not a finite rigid 4x4 transform")
        centres = np.array(d["centres_cam_m"], dtype=float)
        res = d["residuals"]
        sph, dist = np.array(res["sphere_m"], dtype=float), np.array(res["distance_m"], dtype=float)
        if centres.shape != (3, 3) or sph.shape != (3,) or dist.shape != (3,):
            raise ValueError("centres_cam_m must be (3, 3), residuals.sphere_m and distance_m (3,)")
        return cls(T_wp, T_wc, centres, sph, float(res["angle_deg"]), dist, str(d["rig"]), str(d["camera"]),
                   int(d["frame_seq"]), int(d["t_exposure_ns"]), float(d["created_unix_s"]), int(d["n_views"]))


def camera_in_pbase(kin_neck, q_rad: np.ndarray, perception) -> np.ndarray:
    """T_pbase_cam (4, 4) = FK_neck(q) @ T_pflange_head @ T_head_cam in the neck's base frame
    (``kin_neck`` is an ArmKinematics, ``perception`` the rig's PerceptionArm)."""
    T_pbase_pflange = inv_T(kin_neck.T_world_base) @ kin_neck.fk(np.asarray(q_rad, dtype=float))
    return T_pbase_pflange @ perception.T_pflange_head.T() @ perception.T_head_cam.T()


def measure_T_cam_world(frame: StereoFrame, spec: SphereConfig, cfg: CalibrationConfig,
                        segmenter: SphereSegmenter) -> tuple[np.ndarray, np.ndarray]:
    """(T_cam_world (4, 4), labelled centres (3, 3) b0, b1, b2 in the camera frame)."""
    centres = detect_sphere_centres(frame, segmenter, spec.radius_m, cfg)
    b = np.array(label_spheres(centres, spec, cfg.dist_tol_m))
    return world_from_spheres(*b) @ inv_T(T_world_spheres(spec)), b


def calibrate(frame: StereoFrame, T_pbase_cam: np.ndarray, spec: SphereConfig, cfg: CalibrationConfig | None = None,
              *, segmenter: SphereSegmenter | None = None, rig: str = "") -> CalibrationResult:
    """Solve T_world_pbase from one frame and the camera pose in the neck base frame at the
    frame's exposure time. Raises CalibrationError; a result is validated."""
    cfg = cfg or CalibrationConfig()
    T_cam_world, b = measure_T_cam_world(frame, spec, cfg, segmenter or cfg.segmenter(spec))
    errs = validate(*b, spec, cfg)
    T_world_cam = inv_T(T_cam_world)
    residual = np.linalg.norm(transform_points(T_world_cam, b) - _configured(spec), axis=1)
    return CalibrationResult(T_world_cam @ inv_T(T_pbase_cam), T_world_cam, b, residual, errs["angle_error_deg"],
                             np.array(errs["distance_error_m"]), rig, frame.camera, frame.seq, frame.t_exposure_ns)


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Mean translation and chordal mean rotation (sum of rotations projected onto SO(3))."""
    U, _, Vt = np.linalg.svd(np.sum([T[:3, :3] for T in Ts], axis=0))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def calibrate_views(frames: list[StereoFrame], Ts_pbase_cam: list[np.ndarray], spec: SphereConfig,
                    cfg: CalibrationConfig | None = None, *, segmenter: SphereSegmenter | None = None,
                    rig: str = "") -> CalibrationResult:
    """Calibrate on several neck poses and average T_world_pbase: the views' errors are
    independent, so the error shrinks ~1/sqrt(N). Views that disagree beyond the spread
    tolerance point at an FK, hand-eye or timing error and raise CalibrationError.
    Residuals are the worst over the views, mapped through the mean."""
    cfg = cfg or CalibrationConfig()
    if not frames or len(frames) != len(Ts_pbase_cam):
        raise CalibrationError(f"need one camera pose per frame, got {len(frames)} frames, {len(Ts_pbase_cam)} poses")
    views = []
    for i, (f, T) in enumerate(zip(frames, Ts_pbase_cam)):
        try:
            views.append(calibrate(f, T, spec, cfg, segmenter=segmenter, rig=rig))
        except CalibrationError as e:
            raise CalibrationError(f"view {i} (frame {f.seq}): {e}") from None
    T_mean = _mean_pose([v.T_world_pbase for v in views])
    for i, v in enumerate(views):
        dp, dr = pose_error(v.T_world_pbase, T_mean)
        if dp > cfg.view_spread_tol_m or np.degrees(dr) > cfg.view_spread_tol_deg:
            raise CalibrationError(f"view {i} disagrees with the mean of {len(views)} views by {dp * 1e3:.1f} mm, "
                                   f"{np.degrees(dr):.2f} deg (tol {cfg.view_spread_tol_m * 1e3:.1f} mm, "
                                   f"{cfg.view_spread_tol_deg} deg): check FK, T_head_cam and the frame timing")
    world = _configured(spec)
    residual = np.max([np.linalg.norm(transform_points(T_mean @ T, v.centres_cam_m) - world, axis=1)
                       for v, T in zip(views, Ts_pbase_cam)], axis=0)
    v0 = views[0]
    return CalibrationResult(T_mean, T_mean @ Ts_pbase_cam[0], v0.centres_cam_m, residual,
                             float(np.mean([v.angle_error_deg for v in views])),
                             np.mean([v.distance_error_m for v in views], axis=0), rig, v0.camera, v0.frame_seq,
                             v0.t_exposure_ns, n_views=len(views))


# ---------------------------------------------------------------- drift monitoring
@dataclass
class DriftReport:
    seq: int
    t_exposure_ns: int
    sphere_residual_m: np.ndarray  # (3,) world position of b0, b1, b2: measured vs configured
    rotation_error_deg: float  # camera orientation: measured from the spheres vs predicted by FK
    T_world_pbase_measured: np.ndarray  # (4, 4) what a fresh calibration on this frame gives
    alarm: bool

    @property
    def max_residual_mm(self) -> float:
        return 1e3 * float(np.max(self.sphere_residual_m))


class DriftMonitor:
    """Checks a calibration against frames that show the spheres; frames without them (or
    with an unusable detection) are counted, not judged."""

    def __init__(self, T_world_pbase: np.ndarray, spec: SphereConfig, cfg: CalibrationConfig | None = None,
                 *, segmenter: SphereSegmenter | None = None, raise_on_alarm: bool = True):
        self.T_world_pbase = np.asarray(T_world_pbase, dtype=float)
        self.spec, self.cfg = spec, cfg or CalibrationConfig()
        self.segmenter = segmenter or self.cfg.segmenter(spec)
        self.raise_on_alarm = raise_on_alarm
        self.n_checked = self.n_not_in_view = self.n_alarms = 0
        self.last_reason = ""
        self.last_report: DriftReport | None = None

    def check(self, frame: StereoFrame, T_pbase_cam: np.ndarray) -> DriftReport | None:
        """DriftReport when the spheres are measured, None when not (counted). Raises DriftAlarm
        above the thresholds (or flags ``alarm`` with ``raise_on_alarm=False``)."""
        try:
            T_cam_world_meas, b = measure_T_cam_world(frame, self.spec, self.cfg, self.segmenter)
        except CalibrationError as e:
            self.n_not_in_view += 1
            self.last_reason = str(e)
            return None
        self.n_checked += 1
        T_world_cam = self.T_world_pbase @ T_pbase_cam  # predicted by the calibration and FK
        residual = np.linalg.norm(transform_points(T_world_cam, b) - _configured(self.spec), axis=1)
        T_world_cam_meas = inv_T(T_cam_world_meas)
        rot_deg = float(np.degrees(rotation_angle(T_world_cam[:3, :3].T @ T_world_cam_meas[:3, :3])))
        alarm = bool(residual.max() > self.cfg.drift_pos_tol_m or rot_deg > self.cfg.drift_rot_tol_deg)
        report = DriftReport(frame.seq, frame.t_exposure_ns, residual, rot_deg,
                             T_world_cam_meas @ inv_T(T_pbase_cam), alarm)
        self.last_report = report
        if alarm:
            self.n_alarms += 1
            if self.raise_on_alarm:
                raise DriftAlarm(f"calibration drift on frame {frame.seq}: sphere residual "
                                 f"{report.max_residual_mm:.1f} mm "
                                 f"(tol {self.cfg.drift_pos_tol_m * 1e3:.1f}), rotation {rot_deg:.2f} deg "
                                 f"(tol {self.cfg.drift_rot_tol_deg}); recalibrate", report)
        return report
