"""RGB-D -> world cloud: state interpolation at exposure time, back-projection, voxels, gates."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.errors import PerceptionError
from agrt.geometry import inv_T, make_T, rot_x
from agrt.perception.cloud import PixelGrid, backproject, subsample, to_world_and_crop, voxel_downsample
from agrt.perception.state_history import JointStateHistory
from agrt.perception.world_cloud import CloudSpec, QualityGateError, WorldCloudBuilder

K = np.array([[360.0, 0, 336.0], [0, 360.0, 188.0], [0, 0, 1]])
W, H = 672, 376


def test_history_interpolates_and_refuses_to_guess():
    h = JointStateHistory(max_extrapolation_s=0.02)
    with pytest.raises(PerceptionError, match="no joint state"):
        h.at(0)
    for i in range(10):
        h.append(i * 10_000_000, np.array([i * 0.1, -i * 0.1]))  # 100 Hz, 10 rad/s
    np.testing.assert_allclose(h.at(25_000_000), [0.25, -0.25])
    np.testing.assert_allclose(h.at(95_000_000), [0.9, -0.9])  # 5 ms past the newest: held
    with pytest.raises(PerceptionError, match="stale"):
        h.at(150_000_000)
    with pytest.raises(PerceptionError, match="older than the joint-state history"):
        h.at(-100_000_000)
    h.append(5, np.zeros(2))  # out of order: ignored
    assert len(h) == 10


def _plane_depth(T_world_cam, z_world=0.0):
    """Depth image of the plane z = z_world seen from T_world_cam (analytic)."""
    g = PixelGrid.from_K(K, W, H)
    d_cam = np.stack([g.xn, g.yn, np.ones_like(g.xn)], axis=-1)  # rays with z = 1
    d_w = d_cam @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    t = (z_world - o[2]) / d_w[..., 2]
    return np.where(t > 0, t, 0).astype(np.float32), g


def test_backprojection_lands_on_the_plane():
    T_world_cam = make_T(rot_x(np.radians(-135)), [0.0, -0.3, 0.4])  # looking down at 45 deg
    depth, g = _plane_depth(T_world_cam)
    rgb = np.full((H, W, 3), 128, np.uint8)
    p, c = backproject(depth, rgb, g, 0.1, 3.0)
    pw, cw = to_world_and_crop(p, c, T_world_cam, np.array([-1, -1, -0.1], np.float32), np.array([1, 1, 0.1], np.float32))
    assert len(pw) > 0.5 * W * H
    assert np.abs(pw[:, 2]).max() < 2e-5
    np.testing.assert_allclose(cw[0], [128 / 255] * 3, atol=1e-6)


def test_voxel_downsample_centroids_and_count():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.1, (20000, 3)).astype(np.float32)
    c = rng.uniform(0, 1, (20000, 3)).astype(np.float32)
    pv, cv = voxel_downsample(p, c, 0.01)
    keys = np.unique(np.floor(p / 0.01).astype(np.int64), axis=0)  # the slow reference
    assert len(pv) == len(keys)
    # A single voxel's output is its points' mean.
    q = np.array([[0.001, 0.001, 0.001], [0.003, 0.005, 0.007]], np.float32)
    pq, _ = voxel_downsample(q, np.zeros_like(q), 0.01)
    np.testing.assert_allclose(pq, [q.mean(0)], atol=1e-7)
    s1, _ = subsample(pv, cv, 100, seed=3)
    s2, _ = subsample(pv, cv, 100, seed=3)
    assert len(s1) == 100 and np.array_equal(s1, s2)


def _builder(min_points=50):
    spec = CloudSpec(np.array([-1, -1, -0.01], np.float32), np.array([1, 1, 0.5], np.float32), 0.005, 8192, min_points)
    T_pflange_cam = make_T(rot_x(np.radians(-135)), [0, 0, 0])
    fk = lambda q: make_T(np.eye(3), [0.0, -0.3 + q[0], 0.4])  # noqa: E731 - a one-joint "neck"
    return WorldCloudBuilder(fk, np.eye(4), T_pflange_cam, spec)


def test_builder_uses_the_camera_pose_at_exposure():
    b = _builder()
    T_world_cam = make_T(rot_x(np.radians(-135)), [0.0, -0.3, 0.4])
    depth, _ = _plane_depth(make_T(T_world_cam[:3, :3], [0, -0.3, 0.4]), z_world=0.02)
    rgb = np.full((H, W, 3), 200, np.uint8)
    obs = b.build(7, rgb, depth, K, np.array([0.0]))
    assert obs.t_obs_ns == 7 and obs.points.dtype == np.float32 and obs.points.shape[1] == 6
    assert np.abs(obs.points[:, 2] - 0.02).max() < 1e-4
    # The same frame posed with a neck state 5 cm off moves the cloud by 5 cm in y.
    shifted = b.build(7, rgb, depth, K, np.array([0.05]))
    assert abs(np.median(shifted.points[:, 1]) - np.median(obs.points[:, 1]) - 0.05) < 0.01
    np.testing.assert_allclose(inv_T(obs.T_world_cam) @ obs.T_world_cam, np.eye(4), atol=1e-12)


def test_quality_gates_skip_with_a_reason():
    b = _builder()
    rgb = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(QualityGateError, match="depth validity 0.0%"):
        b.build(0, rgb, np.zeros((H, W), np.float32), K, np.array([0.0]))
    with pytest.raises(QualityGateError, match="points left in the crop box"):
        far = np.full((H, W), 2.9, np.float32)  # valid depth, all outside the crop
        b.build(0, rgb, far, K, np.array([0.0]))
    with pytest.raises(PerceptionError, match="does not match depth"):
        b.build(0, rgb, np.zeros((H, W - 1), np.float32), K, np.array([0.0]))


def test_fusion_merges_recent_frames_and_forgets_old_ones():
    spec = CloudSpec(np.array([-0.3, -1, -0.01], np.float32), np.array([0.6, 1, 0.5], np.float32), 0.005, 100000,
                     10, fuse_frames=3, fuse_max_age_s=1.0)
    T_pflange_cam = make_T(rot_x(np.radians(-135)), [0, 0, 0])
    b = WorldCloudBuilder(lambda q: make_T(np.eye(3), [q[0], -0.3, 0.4]), np.eye(4), T_pflange_cam, spec)
    T_world_cam = make_T(rot_x(np.radians(-135)), [0.0, -0.3, 0.4])
    depth, _ = _plane_depth(T_world_cam, z_world=0.02)
    rgb = np.full((H, W, 3), 200, np.uint8)
    one = b.build(0, rgb, depth, K, np.array([0.0]))
    two = b.build(100_000_000, rgb, depth, K, np.array([0.3]))  # the camera moved 0.3 m in x
    assert two.stats["n_fused_frames"] == 2
    # The second view overlaps the first only in part: the fused cloud covers more voxels.
    assert len(two.points) > 1.05 * len(one.points)
    late = b.build(5_000_000_000, rgb, depth, K, np.array([0.3]))  # 5 s later: only itself
    assert len(late.points) < len(two.points) and late.stats["n_fused_frames"] == 1
