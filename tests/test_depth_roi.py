"""Depth and cloud only where the policy's crop box is seen: the image region of a world box,
region-bounded stereo matching, row merging / width limit, and the fused back-projection."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from agrt.errors import ConfigError, PerceptionError
from agrt.geometry import make_T, rot_x
from agrt.perception.cloud import PixelGrid, backproject, backproject_in_box, to_world_and_crop
from agrt.perception.depth import SgbmEstimator, make_depth_estimator
from agrt.perception.roi import DepthRoi, crop_roi
from agrt.perception.state_history import JointStateHistory
from agrt.perception.stereo import StereoFrame
from agrt.perception.world_cloud import CloudSpec, QualityGateError, WorldCloudBuilder, depth_roi_for_frames

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from bench_depth import depth_errors, rig_stereo_pair  # noqa: E402

K = np.array([[360.0, 0, 336.0], [0, 360.0, 188.0], [0, 0, 1]])
W, H = 672, 376
T_WORLD_CAM = make_T(rot_x(np.radians(-135)), [0.0, -0.3, 0.4])  # 0.4 m up, looking down at 45 deg


@pytest.fixture(scope="module")
def pair():
    return rig_stereo_pair(672, 376)


def _project(p_world: np.ndarray, T_world_cam=T_WORLD_CAM):
    """World points (N, 3) -> pixel (u, v) and camera depth z."""
    pc = (p_world - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]  # R^T (p - t)
    return pc[:, 0] / pc[:, 2] * K[0, 0] + K[0, 2], pc[:, 1] / pc[:, 2] * K[1, 1] + K[1, 2], pc[:, 2]


# ---------------------------------------------------------------- region of a world box


@pytest.mark.parametrize("box", [
    ([-0.1, 0.0, 0.0], [0.1, 0.2, 0.1]),  # in the middle of the view
    ([0.2, -0.1, 0.0], [0.8, 0.3, 0.2]),  # partly outside the view (right)
    ([-0.2, -0.4, -0.05], [0.2, 0.1, 0.5]),  # around the camera itself
])
def test_region_contains_every_pixel_that_sees_the_box(box):
    lo, hi = np.array(box[0]), np.array(box[1])
    roi = crop_roi(K, W, H, T_WORLD_CAM, lo, hi, 0.2, 2.0, margin_m=0.0)
    pts = np.random.default_rng(0).uniform(lo, hi, (50000, 3))  # independent of the slab test
    u, v, z = _project(pts)
    seen = (z >= 0.2) & (z <= 2.0) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    assert seen.sum() > 1000
    ui, vi = np.rint(u[seen]).astype(int), np.rint(v[seen]).astype(int)
    assert roi.col0 <= ui.min() and ui.max() < roi.col1 and roi.row0 <= vi.min() and vi.max() < roi.row1
    # and it is tight: at most one sampling step (8 px) plus a pixel beyond the seen points
    assert ui.min() - roi.col0 <= 9 and roi.col1 - 1 - ui.max() <= 9
    assert vi.min() - roi.row0 <= 9 and roi.row1 - 1 - vi.max() <= 9


def test_region_of_a_box_partly_outside_the_view_is_clipped_to_the_image():
    roi = crop_roi(K, W, H, T_WORLD_CAM, [0.2, -0.1, 0.0], [0.8, 0.3, 0.2], 0.2, 2.0)
    assert 0 < roi.col0 < W and roi.col1 == W and 0 <= roi.row0 < roi.row1 <= H


@pytest.mark.parametrize("box, z_range", [
    (([-0.1, -0.6, 0.3], [0.1, -0.5, 0.5]), (0.2, 2.0)),  # behind the camera
    (([3.0, -0.1, 0.0], [3.2, 0.1, 0.1]), (0.2, 2.0)),  # far to the side, out of the view
    (([-0.1, 0.0, 0.0], [0.1, 0.2, 0.1]), (0.2, 0.3)),  # in view, but farther than z_max
])
def test_box_out_of_view_gives_no_region(box, z_range):
    assert crop_roi(K, W, H, T_WORLD_CAM, *box, *z_range) is None


def test_malformed_box_is_an_error():
    with pytest.raises(PerceptionError, match="max > min"):
        crop_roi(K, W, H, T_WORLD_CAM, [0, 0, 0], [0.1, -0.1, 0.1], 0.2, 2.0)


# ---------------------------------------------------------------- region-bounded matching


def test_matching_in_a_region_agrees_with_the_whole_frame_inside_and_is_invalid_outside(pair):
    frame, gt, _ = pair
    roi = DepthRoi(100, 260, 200, 500)
    est = SgbmEstimator(lr_check="internal")
    whole, part = est.estimate(frame), est.estimate(frame, roi)
    inside = np.zeros((H, W), bool)
    inside[100:260, 200:500] = True
    assert part.depth_m.shape == (H, W) and not part.valid[~inside].any()
    assert np.all(part.depth_m[~part.valid] == 0)
    both = whole.valid & part.valid
    assert both.sum() >= 0.97 * whole.valid[inside].sum()  # the region's pixels keep their matches
    assert np.median(np.abs(whole.depth_m[both] - part.depth_m[both])) < 1e-4


def test_region_at_the_left_edge_keeps_its_pixels(pair):
    frame, gt, _ = pair
    res = SgbmEstimator(lr_check="internal").estimate(frame, DepthRoi(0, H, 0, 150))
    assert not res.valid[:, 150:].any()
    # columns < 80 cannot be matched (no right-view pixel within the search range), the rest can
    assert res.valid[:, 100:150].mean() > 0.6


def test_merged_rows_keep_the_mid_range_accuracy(pair):
    frame, gt, _ = pair
    res = SgbmEstimator(row_step=2).estimate(frame)
    assert res.depth_m.shape == (H, W) and res.valid.mean() > 0.6
    err = depth_errors(res.depth_m, res.valid, gt, 0.5, 0.8)["median_err_mm"]
    assert err <= 5.0
    assert np.array_equal(res.depth_m[0::2], res.depth_m[1::2])  # one working row -> two rows


def test_width_limit_matches_a_large_frame_at_the_smaller_size(pair):
    frame, gt, _ = pair
    big = StereoFrame("t", 0, 0, cv2.resize(frame.left, (2 * W, 2 * H)), cv2.resize(frame.right, (2 * W, 2 * H)),
                      np.diag([2.0, 2.0, 1.0]) @ frame.K, frame.baseline_m)
    big.K[:2, 2] += 0.5  # pixel centres of the doubled image
    est = SgbmEstimator(lr_check="internal", max_width_px=700)
    res = est.estimate(big)
    assert est.scale_for(2 * W) == 2 and est.search_range(big) == 80  # fx / 2: ceil16(75.6)
    assert res.depth_m.shape == (2 * H, 2 * W)
    gt_big = cv2.resize(gt, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
    assert depth_errors(res.depth_m, res.valid, gt_big, 0.5, 0.8)["median_err_mm"] <= 5.0
    d = res.disparity_px[res.valid]
    np.testing.assert_allclose(res.depth_m[res.valid], big.K[0, 0] * big.baseline_m / d, rtol=1e-5)


@pytest.mark.parametrize("kwargs, words", [
    ({"row_step": 0}, "row_step"), ({"row_step": 1.5}, "row_step"), ({"max_width_px": 10}, "max_width_px"),
])
def test_bad_region_parameters_are_config_errors(kwargs, words):
    with pytest.raises(ConfigError, match=words):
        SgbmEstimator(**kwargs)
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['row_step'\]"):
        make_depth_estimator("bm", row_step=2)  # merged rows break BM (22 % valid instead of 73 %)


# ---------------------------------------------------------------- fused back-projection


def _plane_depth(z_world=0.02):
    g = PixelGrid.from_K(K, W, H)
    d_w = np.stack([g.xn, g.yn, np.ones_like(g.xn)], axis=-1) @ T_WORLD_CAM[:3, :3].T
    t = (z_world - T_WORLD_CAM[2, 3]) / d_w[..., 2]
    return np.where(t > 0, t, 0).astype(np.float32), g


def test_fused_backprojection_equals_backproject_then_crop():
    depth, g = _plane_depth()
    depth[::7, ::5] = 0  # holes
    rgb = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    lo, hi = np.array([-0.2, 0.0, -0.1], np.float32), np.array([0.1, 0.3, 0.1], np.float32)
    p, c = backproject(depth, rgb, g, 0.1, 3.0)
    ref_p, ref_c = to_world_and_crop(p, c, T_WORLD_CAM, lo, hi)
    got_p, got_c, n_valid, n_px = backproject_in_box(depth, rgb, g, T_WORLD_CAM, lo, hi, 0.1, 3.0)
    assert len(ref_p) > 10000 and n_valid == len(p) and n_px == W * H
    np.testing.assert_allclose(got_p, ref_p, atol=1e-6)
    np.testing.assert_array_equal(got_c, ref_c)
    # on a region (and a pixel step) it returns the same points as masking the depth there
    sub = np.zeros_like(depth)
    sub[50:300:2, 100:600:2] = depth[50:300:2, 100:600:2]
    p2, c2 = to_world_and_crop(*backproject(sub, rgb, g, 0.1, 3.0), T_WORLD_CAM, lo, hi)
    got2, col2, _, n2 = backproject_in_box(depth, rgb, g, T_WORLD_CAM, lo, hi, 0.1, 3.0,
                                           slice(50, 300, 2), slice(100, 600, 2))
    assert n2 == 125 * 250
    np.testing.assert_allclose(got2, p2, atol=1e-6)
    np.testing.assert_array_equal(col2, c2)


def _builder(crop_min, crop_max, cloud_width_px=700):
    spec = CloudSpec(np.array(crop_min, np.float32), np.array(crop_max, np.float32), 0.005, 100000, 50,
                     cloud_width_px=cloud_width_px)
    T_pflange_cam = make_T(rot_x(np.radians(-135)), [0, 0, 0])
    return WorldCloudBuilder(lambda q: make_T(np.eye(3), [q[0], -0.3, 0.4]), np.eye(4), T_pflange_cam, spec)


def test_crop_box_out_of_view_is_a_skipped_step_with_the_reason():
    b = _builder([3.0, -0.1, 0.0], [3.2, 0.1, 0.1])
    depth, _ = _plane_depth()
    with pytest.raises(QualityGateError, match=r"crop box .* is not in view"):
        b.build(0, np.zeros((H, W, 3), np.uint8), depth, K, np.array([0.0]))
    with pytest.raises(QualityGateError, match="not in view"):
        b.depth_roi(K, W, H, np.array([0.0]))


def test_builder_works_on_the_region_and_reports_validity_over_it():
    b = _builder([0.2, -0.1, 0.0], [0.8, 0.3, 0.2])  # partly outside the view
    depth, _ = _plane_depth()
    obs = b.build(0, np.full((H, W, 3), 90, np.uint8), depth, K, np.array([0.0]))
    assert 0.05 < obs.stats["roi_fraction"] < 0.8 and obs.stats["valid_ratio"] > 0.99
    assert np.all(obs.points[:, 0] >= 0.2) and np.abs(obs.points[:, 2] - 0.02).max() < 1e-4
    depth_l = depth.copy()
    depth_l[:, : W // 2] = 0  # no depth where the box is not seen: the gate does not notice
    assert b.build(0, np.full((H, W, 3), 90, np.uint8), depth_l, K, np.array([0.0])).stats["valid_ratio"] > 0.99


def test_wide_frames_are_sampled_at_a_pixel_step_with_the_same_cloud():
    depth, _ = _plane_depth(z_world=0.0225)  # mid-voxel: rounding cannot split the plane in two layers
    K2 = np.diag([2.0, 2.0, 1.0]) @ K
    K2[:2, 2] += 0.5
    depth2 = cv2.resize(depth, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
    b = _builder([-0.2, 0.0, -0.1], [0.1, 0.3, 0.1])
    one = b.build(0, np.full((H, W, 3), 90, np.uint8), depth, K, np.array([0.0]))
    two = b.build(0, np.full((2 * H, 2 * W, 3), 90, np.uint8), depth2, K2, np.array([0.0]))
    assert one.stats["pixel_step"] == 1 and two.stats["pixel_step"] == 2
    assert abs(len(two.points) - len(one.points)) <= 0.03 * len(one.points)


def test_depth_region_for_frames_follows_the_neck_history():
    b = _builder([-0.1, 0.0, 0.0], [0.1, 0.2, 0.1])
    hist = JointStateHistory()
    roi_for = depth_roi_for_frames(b, hist, latency_s=0.0)
    frame = StereoFrame("t", 0, 1_000_000_000, np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8), K, 0.063)
    assert roi_for(frame) is None  # no state yet: the whole frame, the cloud step decides
    hist.append(990_000_000, np.array([0.0]))
    hist.append(1_010_000_000, np.array([0.0]))
    roi = roi_for(frame)
    assert isinstance(roi, DepthRoi) and roi.shape[0] * roi.shape[1] < 0.6 * W * H
    far = depth_roi_for_frames(_builder([3.0, -0.1, 0.0], [3.2, 0.1, 0.1]), hist, 0.0)
    assert far(frame) is None  # out of view: no region; the cloud step raises the reason


def test_stereo_depth_input_computes_depth_only_in_the_region(pair):
    from agrt.perception.frames import StereoDepthInput
    from agrt.perception.stereo import StereoSource

    frame, _, _ = pair

    class OneFrame(StereoSource):
        def read(self, timeout_s):
            return frame

    roi = DepthRoi(100, 260, 200, 500)
    fin = StereoDepthInput(OneFrame(), SgbmEstimator(lr_check="internal"), roi_for=lambda fr: roi)
    data = fin.read(1.0, exposed_after_ns=-1)
    has = data.depth_m > 0
    assert has[100:260, 200:500].mean() > 0.6 and not has[:100].any() and not has[:, 500:].any()
