"""World calibration from the three spheres on rendered 672x376 stereo pairs of the ur5_yam
rig (DESIGN §1): accuracy vs the rig's nominal T_world_pbase, labelling, same-row spheres,
missing / extra / wrong-colour / dim-light cases, the paper's literal formula, drift and the
calibration file."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from agrt.config import load_rig
from agrt.geometry import inv_T, make_T, pose_error, rot_z, transform_points
from agrt.perception.calibration import (
    CalibrationConfig, CalibrationError, CalibrationResult, DriftAlarm, DriftMonitor, calibrate, calibrate_views,
    camera_in_pbase, detect_sphere_centres, label_spheres, validate, world_from_spheres)
from agrt.perception.segmentation import ColourSegmenter
from agrt.perception.stereo import StereoFrame
from agrt.runtime.assemble import build_arms
from drivers.sim_scene import SimScene, Sphere

BASELINE_M = 0.063
# Neck pose that shows all three spheres 0.40-0.58 m away, well inside the image.
Q_CALIB_RAD = np.array([0.056, 0.875, 0.705, -0.744, 0.173, -0.107])
POS_TOL_M, ROT_TOL_DEG = 0.002, 0.3


@pytest.fixture(scope="module")
def rig():
    return load_rig("ur5_yam")


@pytest.fixture(scope="module")
def neck(rig):
    return build_arms(rig)["neck"]


@pytest.fixture(scope="module")
def T_pbase_cam(rig, neck):
    return camera_in_pbase(neck, Q_CALIB_RAD, rig.perception)


def render_pair(rig, T_world_cam, scene=None, scale=1.0, seq=0) -> StereoFrame:
    scene = scene or SimScene.from_rig(rig)
    K, w, h = rig.camera.K(), rig.camera.width_px, rig.camera.height_px
    left, _ = scene.render(T_world_cam, K, w, h)
    right, _ = scene.render(T_world_cam @ make_T(p=[BASELINE_M, 0, 0]), K, w, h)
    if scale != 1.0:
        left, right = ((im * scale).astype(np.uint8) for im in (left, right))
    return StereoFrame("head", seq, 1000 + seq, left, right, K, BASELINE_M)


@pytest.fixture(scope="module")
def frame(rig, T_pbase_cam):
    return render_pair(rig, rig.perception.T_world_base.T() @ T_pbase_cam)


@pytest.fixture(scope="module")
def result(rig, frame, T_pbase_cam):
    return calibrate(frame, T_pbase_cam, rig.spheres, rig=rig.name)


def true_centres_cam(rig, T_world_cam):  # (3, 3) b0, b1, b2
    return transform_points(inv_T(T_world_cam), np.array(rig.spheres.centres_world_m))


def assert_accurate(res: CalibrationResult, rig, pos_m=POS_TOL_M, rot_deg=ROT_TOL_DEG):
    dp, dr = pose_error(res.T_world_pbase, rig.perception.T_world_base.T())
    assert dp <= pos_m and np.degrees(dr) <= rot_deg, (dp, np.degrees(dr))


# ------------------------------------------------------------------ accuracy
def test_calibration_recovers_the_nominal_base_pose(rig, result, frame, T_pbase_cam):
    assert_accurate(result, rig)
    truth = true_centres_cam(rig, rig.perception.T_world_base.T() @ T_pbase_cam)
    assert np.linalg.norm(result.centres_cam_m - truth, axis=1).max() < 1.5e-3
    assert result.max_residual_m < 1.5e-3 and abs(result.angle_error_deg) < 0.5
    assert result.rig == "ur5_yam" and result.camera == "head" and result.frame_seq == frame.seq


def test_perspective_correction_removes_the_silhouette_offset(rig, frame, T_pbase_cam):
    """The centroid of a sphere's image lies outward of its centre's projection; with the
    known radius the offset is predicted and removed (mean centre error drops)."""
    T_world_cam = rig.perception.T_world_base.T() @ T_pbase_cam
    truth = true_centres_cam(rig, T_world_cam)
    seg = CalibrationConfig().segmenter(rig.spheres)

    def mean_err(iters):
        c = detect_sphere_centres(frame, seg, rig.spheres.radius_m, CalibrationConfig(perspective_iters=iters))
        return np.mean([np.linalg.norm(c - t, axis=1).min() for t in truth])

    assert mean_err(2) < 0.7 * mean_err(0)


def test_labelling_does_not_depend_on_blob_order(rig, result):
    b = result.centres_cam_m
    for perm in itertools.permutations(range(3)):
        labelled = np.array(label_spheres(b[list(perm)], rig.spheres))
        assert np.array_equal(labelled, b)


def test_spheres_on_the_same_image_row(rig, T_pbase_cam):
    """Roll the camera about its optical axis until b0 and b1 share a row: row matching alone
    is ambiguous there; disparity consistent with the blob size resolves it."""
    T_world_cam = rig.perception.T_world_base.T() @ T_pbase_cam
    c = true_centres_cam(rig, T_world_cam)
    xy = c[:, :2] / c[:, 2:]  # normalised image coordinates
    d = xy[0] - xy[1]
    T_world_cam = T_world_cam @ make_T(rot_z(np.arctan2(d[1], d[0])))  # image rotates by -angle
    T_pbase_cam_rolled = inv_T(rig.perception.T_world_base.T()) @ T_world_cam
    fr = render_pair(rig, T_world_cam)
    blobs = ColourSegmenter(rig.spheres.colour_rgb).segment(fr.left)
    vs = sorted(b.v_px for b in blobs)
    assert len(blobs) == 3 and min(np.diff(vs)) < 1.0  # two spheres on one row
    assert_accurate(calibrate(fr, T_pbase_cam_rolled, rig.spheres), rig)


# ------------------------------------------------------------------ failures
def test_missing_sphere_is_an_error_with_the_count(rig, T_pbase_cam):
    scene = SimScene.from_rig(rig)
    scene.spheres = scene.spheres[:2]
    fr = render_pair(rig, rig.perception.T_world_base.T() @ T_pbase_cam, scene)
    with pytest.raises(CalibrationError, match=r"only 2 of 3 spheres"):
        calibrate(fr, T_pbase_cam, rig.spheres)


def test_extra_sphere_is_an_error(rig, T_pbase_cam):
    scene = SimScene.from_rig(rig)
    scene.spheres.append(Sphere("extra", np.array([0.12, 0.10, 0.0]), 0.02, np.array(rig.spheres.colour_rgb)))
    fr = render_pair(rig, rig.perception.T_world_base.T() @ T_pbase_cam, scene)
    with pytest.raises(CalibrationError, match=r"4 spheres found, expected 3"):
        calibrate(fr, T_pbase_cam, rig.spheres)


def test_wrong_colour_thresholds_find_no_blobs(rig, frame, T_pbase_cam):
    with pytest.raises(CalibrationError, match=r"no sphere blobs"):
        calibrate(frame, T_pbase_cam, rig.spheres, segmenter=ColourSegmenter((0.0, 1.0, 0.0)))


def test_sphere_seen_by_one_camera_only_is_unmatched(rig, frame, T_pbase_cam):
    right = frame.right.copy()
    b = ColourSegmenter(rig.spheres.colour_rgb).segment(right)[0]
    u0, v0, w, h = b.bbox
    right[v0 - 2:v0 + h + 2, u0 - 2:u0 + w + 2] = right[2, 2]  # paint it out
    fr = StereoFrame("head", 0, 0, frame.left, right, frame.K, frame.baseline_m)
    with pytest.raises(CalibrationError, match=r"unmatched sphere blobs \(3 blob\(s\) left, 2 right, 2 matched\)"):
        calibrate(fr, T_pbase_cam, rig.spheres)


def test_dim_light_keeps_the_accuracy(rig, T_pbase_cam):
    """Documented behaviour: hue/saturation thresholds do not shrink the mask when the
    images are 0.4x as bright, so the same bound holds; with sensor noise on top, a 1.5x
    looser one."""
    T_world_cam = rig.perception.T_world_base.T() @ T_pbase_cam
    assert_accurate(calibrate(render_pair(rig, T_world_cam, scale=0.4), T_pbase_cam, rig.spheres), rig)
    fr = render_pair(rig, T_world_cam)
    rng = np.random.default_rng(3)
    noisy = [np.clip(im * 0.4 + rng.normal(0, 2.0, im.shape), 0, 255).astype(np.uint8) for im in (fr.left, fr.right)]
    fr_noisy = StereoFrame("head", 0, 0, *noisy, fr.K, fr.baseline_m)
    assert_accurate(calibrate(fr_noisy, T_pbase_cam, rig.spheres), rig, 1.5 * POS_TOL_M, 1.5 * ROT_TOL_DEG)


def look_at(eye, target) -> np.ndarray:
    """T_world_cam of an OpenCV camera at ``eye`` looking at ``target`` (image up ~ world +z)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return make_T(np.column_stack([x, np.cross(z, x), z]), np.asarray(eye, float))


def test_mirrored_layout_is_rejected(rig):
    scene = SimScene.from_rig(rig)
    scene.spheres[0].centre_world_m = np.array([0.0, -0.18, 0.0])  # b0 on -y: left-handed layout
    T_world_cam = look_at([-0.25, -0.05, 0.35], [0.1, -0.07, 0.0])
    with pytest.raises(CalibrationError, match=r"mirrored"):
        calibrate(render_pair(rig, T_world_cam, scene), np.eye(4), rig.spheres)


def test_validation_states_measured_and_expected(rig, result):
    b0, b1, b2 = result.centres_cam_m
    validate(b0, b1, b2, rig.spheres)
    moved = b2 + 0.02 * (b2 - b1) / np.linalg.norm(b2 - b1)  # b2 20 mm too far
    with pytest.raises(CalibrationError, match=r"\|b1-b2\| 2[67]\d\.\d mm vs 250\.0 mm"):
        validate(b0, b1, moved, rig.spheres)
    skew = b1 + (b0 - b1) + 0.03 * (b2 - b1) / np.linalg.norm(b2 - b1)  # angle at b1 ~ 80 deg
    with pytest.raises(CalibrationError, match=r"angle at b1 8\d\.\d+ deg vs 90\.00 deg"):
        validate(skew, b1, b2, rig.spheres, CalibrationConfig(dist_tol_m=0.05))


# ------------------------------------------------------------------ the frame formula
def test_world_axes_are_reorthogonalised():
    b1, b2 = np.array([0.1, 0.0, 0.5]), np.array([0.3, 0.0, 0.5])
    b0 = np.array([0.12, -0.15, 0.55])  # not perpendicular to b2 - b1
    T = world_from_spheres(b0, b1, b2)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 0], [1, 0, 0]) and np.allclose(T[:3, 3], b1)
    assert transform_points(inv_T(T), b0[None])[0, 2] == pytest.approx(0.0, abs=1e-12)  # b0 in the x-y plane


def test_paper_literal_formula_gives_a_wrong_pose(rig, result, T_pbase_cam):
    """The paper writes T = [[x y z]^T, b1]: transposed rotation next to an untransposed
    translation. Ours maps the configured centres onto the measured ones; the literal one
    does not, and its base pose is off by decimetres."""
    b0, b1, b2 = result.centres_cam_m
    T_cam_world = world_from_spheres(b0, b1, b2)
    T_paper = make_T(T_cam_world[:3, :3].T, b1)
    world = np.array(rig.spheres.centres_world_m)
    assert np.abs(transform_points(T_cam_world, world) - result.centres_cam_m).max() < 1e-3  # = residuals
    assert np.abs(transform_points(T_paper, world) - result.centres_cam_m).max() > 0.05
    dp, dr = pose_error(inv_T(T_paper) @ inv_T(T_pbase_cam), rig.perception.T_world_base.T())
    assert dp > 0.1 and np.degrees(dr) > 10


# ------------------------------------------------------------------ drift
def test_drift_monitor_alarms_on_a_1cm_error(rig, result, frame, T_pbase_cam):
    ok = DriftMonitor(result.T_world_pbase, rig.spheres).check(frame, T_pbase_cam)
    assert ok is not None and not ok.alarm and ok.max_residual_mm < 2.0 and ok.rotation_error_deg < 0.3
    bad = make_T(p=[0.01, 0.0, 0.0]) @ result.T_world_pbase
    with pytest.raises(DriftAlarm, match=r"residual 1\d\.\d mm") as e:
        DriftMonitor(bad, rig.spheres).check(frame, T_pbase_cam)
    assert 8.0 < e.value.report.max_residual_mm < 12.0
    mon = DriftMonitor(bad, rig.spheres, raise_on_alarm=False)
    rep = mon.check(frame, T_pbase_cam)
    assert rep.alarm and mon.n_alarms == 1
    assert pose_error(rep.T_world_pbase_measured, result.T_world_pbase)[0] < 1e-6  # what recalibration gives
    tilted = make_T(rot_z(np.radians(1.5))) @ result.T_world_pbase  # 1.5 deg about world z
    assert DriftMonitor(tilted, rig.spheres, raise_on_alarm=False).check(frame, T_pbase_cam).alarm


def test_drift_monitor_counts_frames_without_spheres(rig, result, frame, T_pbase_cam):
    blank = StereoFrame("head", 5, 0, np.zeros_like(frame.left), np.zeros_like(frame.right), frame.K, frame.baseline_m)
    mon = DriftMonitor(result.T_world_pbase, rig.spheres)
    assert mon.check(blank, T_pbase_cam) is None
    assert mon.n_not_in_view == 1 and mon.n_checked == 0 and "no sphere blobs" in mon.last_reason


# ------------------------------------------------------------------ calibration file
def test_save_load_round_trip(tmp_path, result):
    p = result.save(tmp_path / "calib" / "ur5_yam.json")
    back = CalibrationResult.load(p, rig="ur5_yam")
    assert np.array_equal(back.T_world_pbase, result.T_world_pbase)
    assert np.array_equal(back.centres_cam_m, result.centres_cam_m)
    assert np.array_equal(back.sphere_residual_m, result.sphere_residual_m)
    assert back.rig == result.rig and back.created_unix_s == result.created_unix_s
    assert json.loads(p.read_text())["version"] == 1
    with pytest.raises(CalibrationError, match=r"for rig 'ur5_yam', not 'flexiv_yam'"):
        CalibrationResult.load(p, rig="flexiv_yam")


@pytest.mark.parametrize("mutate, why", [
    (lambda d: "{not json", "not a readable JSON"),
    (lambda d: {**d, "version": 99}, "version 99"),
    (lambda d: {**d, "T_world_pbase": (2 * np.eye(4)).tolist()}, "not a finite rigid"),
    (lambda d: {k: v for k, v in d.items() if k != "residuals"}, "KeyError"),
])
def test_malformed_calibration_file_names_the_file(tmp_path, result, mutate, why):
    p = tmp_path / "bad.json"
    d = mutate(result.to_json())
    p.write_text(d if isinstance(d, str) else json.dumps(d))
    with pytest.raises(CalibrationError, match=why) as e:
        CalibrationResult.load(p)
    assert str(p) in str(e.value)
    with pytest.raises(CalibrationError, match="not found"):
        CalibrationResult.load(tmp_path / "missing.json")


# ------------------------------------------------------------------ several views
DQ_VIEWS_RAD = [np.zeros(6), np.array([0.06, -0.05, 0.04, 0.0, -0.06, 0.0]),
                np.array([-0.06, 0.04, -0.03, 0.05, 0.05, 0.0]), np.array([0.0, 0.05, 0.05, -0.06, 0.0, 0.3])]


@pytest.fixture(scope="module")
def views(rig, neck):
    Ts = [camera_in_pbase(neck, Q_CALIB_RAD + dq, rig.perception) for dq in DQ_VIEWS_RAD]
    return [render_pair(rig, rig.perception.T_world_base.T() @ T, seq=i) for i, T in enumerate(Ts)], Ts


def test_averaging_views_improves_accuracy(rig, views):
    frames, Ts = views
    res = calibrate_views(frames, Ts, rig.spheres, rig=rig.name)
    assert res.n_views == 4 and res.max_residual_m < 2e-3
    assert_accurate(res, rig, 0.5 * POS_TOL_M, 0.5 * ROT_TOL_DEG)


def test_views_that_disagree_are_rejected(rig, views):
    frames, Ts = views
    Ts = [*Ts[:3], make_T(p=[0.0, 0.02, 0.0]) @ Ts[3]]  # e.g. a stale joint state for the last view
    with pytest.raises(CalibrationError, match=r"view 3 disagrees with the mean of 4 views by 1\d\.\d mm"):
        calibrate_views(frames, Ts, rig.spheres)
