"""Stereo depth estimators on a rendered rectified pair of the rig's tabletop (672x376, B = 63 mm):
accuracy against the renderer's ground truth, validity masks, and the learned-model file contract."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from agrt.errors import ConfigError, PerceptionError
from agrt.perception.depth import (
    STEREO_META_ENTRY,
    BmEstimator,
    SgbmEstimator,
    TorchStereoEstimator,
    lr_consistent,
    make_depth_estimator,
    save_stereo_model,
)
from agrt.perception.stereo import StereoFrame
from agrt.policy.loader import quiet_jit

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import build_tiny_stereo as tiny  # noqa: E402
from bench_depth import depth_errors, rig_stereo_pair  # noqa: E402


@pytest.fixture(scope="module")
def pair():
    """(frame, depth_gt_m, table_mask) at 672x376 from the neck home pose."""
    return rig_stereo_pair(672, 376)


@pytest.fixture(scope="module")
def tiny_pt(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("stereo") / "tiny.pt"
    tiny.build_tiny_stereo(path, max_disparity_px=96, scale=2)
    return path


def _with(frame: StereoFrame, left=None, right=None) -> StereoFrame:
    return StereoFrame(frame.camera, frame.seq, frame.t_exposure_ns,
                       frame.left if left is None else left, frame.right if right is None else right,
                       frame.K, frame.baseline_m)


def _mid_range_error_mm(res, gt) -> float:
    return depth_errors(res.depth_m, res.valid, gt, 0.5, 0.8)["median_err_mm"]


def _check_result_contract(res, frame):
    h, w = frame.shape
    assert res.depth_m.shape == res.valid.shape == res.disparity_px.shape == (h, w)
    assert res.depth_m.dtype == res.disparity_px.dtype == np.float32 and res.valid.dtype == bool
    assert np.all(res.depth_m[~res.valid] == 0) and np.all(res.disparity_px[~res.valid] == 0)
    d = res.disparity_px[res.valid]
    np.testing.assert_allclose(res.depth_m[res.valid], frame.K[0, 0] * frame.baseline_m / d, rtol=1e-5)
    assert res.timings_ms["total"] > 0


# ---------------------------------------------------------------- OpenCV matchers


def test_sgbm_3way_is_accurate_and_dense_on_the_table(pair):
    frame, gt, table = pair
    est = SgbmEstimator()  # defaults: 3-way, explicit left-right check, range from 0.3 m
    res = est.estimate(frame)
    _check_result_contract(res, frame)
    assert est.search_range(frame) == 80  # ceil16(360 * 0.063 / 0.3 = 75.6)
    assert _mid_range_error_mm(res, gt) <= 5.0
    assert res.valid[table].mean() >= 0.60
    assert {"prepare", "match", "lr_check", "depth", "total"} <= set(res.timings_ms)


def test_bm_is_weaker_but_valid(pair):
    frame, gt, table = pair
    sgbm, bm = SgbmEstimator().estimate(frame), BmEstimator().estimate(frame)
    _check_result_contract(bm, frame)
    assert 0.5 <= bm.valid[table].mean() < sgbm.valid[table].mean()
    assert _mid_range_error_mm(bm, gt) <= 5.0


@pytest.mark.parametrize("mode", ["sgbm", "hh"])
def test_other_sgbm_modes_agree(pair, mode):
    frame, gt, _ = pair
    assert _mid_range_error_mm(SgbmEstimator(mode=mode).estimate(frame), gt) <= 5.0


def test_downscale_keeps_full_resolution_output(pair):
    frame, gt, table = pair
    est = SgbmEstimator(downscale=2)
    res = est.estimate(frame)
    _check_result_contract(res, frame)
    assert est.search_range(frame) == 48  # fx halves: ceil16(37.8)
    assert _mid_range_error_mm(res, gt) <= 8.0 and res.valid[table].mean() >= 0.6


@pytest.mark.parametrize("est", [SgbmEstimator(), BmEstimator()], ids=["sgbm", "bm"])
@pytest.mark.parametrize("grey", [0, 128])
def test_textureless_pair_gives_few_valid_pixels(pair, est, grey):
    frame, _, _ = pair
    flat = np.full_like(frame.left, grey)
    res = est.estimate(_with(frame, flat, flat.copy()))
    assert res.valid_ratio < 0.02
    assert np.all(res.depth_m[~res.valid] == 0)


def test_left_right_check_rejects_unrelated_views(pair):
    frame, _, _ = pair
    rng = np.random.default_rng(0)
    left = rng.integers(60, 200, frame.left.shape, dtype=np.uint8)
    right = rng.integers(60, 200, frame.left.shape, dtype=np.uint8)  # no correspondence at all
    unchecked = SgbmEstimator(lr_check=False).estimate(_with(frame, left, right)).valid_ratio
    checked = SgbmEstimator().estimate(_with(frame, left, right)).valid_ratio
    assert checked < 0.05 and checked < unchecked


def test_lr_consistent_on_constructed_disparities():
    d_l = np.full((2, 10), 3.0, np.float32)
    d_r = np.full((2, 10), 3.0, np.float32)
    d_r[1, 4] = 6.0  # the right pixel seen by left u = 7 in row 1 disagrees
    ok = lr_consistent(d_l, d_r)
    assert not ok[:, :3].any()  # u - d < 0: no right-view match
    assert ok[0, 3:].all() and not ok[1, 7] and ok[1, 3:7].all() and ok[1, 8:].all()


def test_depth_range_is_enforced(pair):
    frame, _, _ = pair
    res = SgbmEstimator(min_depth_m=0.45, max_depth_m=0.6).estimate(frame)
    z = res.depth_m[res.valid]
    assert z.size > 1000 and z.min() >= 0.45 - 1e-6 and z.max() <= 0.6 + 1e-6


def test_mismatched_shapes_raise(pair):
    frame, _, _ = pair
    bad = _with(frame, right=frame.right[:-8])
    for est in (SgbmEstimator(), BmEstimator()):
        with pytest.raises(PerceptionError, match="does not match left"):
            est.estimate(bad)


def test_search_range_wider_than_the_image_raises(pair):
    frame, _, _ = pair
    small = _with(frame, frame.left[:40, :64].copy(), frame.right[:40, :64].copy())
    with pytest.raises(PerceptionError, match="not narrower than the 64 px wide image"):
        SgbmEstimator().estimate(small)  # 80 disparities


@pytest.mark.parametrize("kwargs, words", [
    ({"num_disparities": 50}, "multiple of 16"),
    ({"mode": "fast"}, "mode must be one of"),
    ({"min_depth_m": 1.0, "max_depth_m": 0.5}, "depth range"),
    ({"downscale": 0}, "downscale"),
    ({"lr_check": "yes"}, "lr_check"),
])
def test_bad_parameters_are_config_errors(kwargs, words):
    with pytest.raises(ConfigError, match=words):
        SgbmEstimator(**kwargs)


def test_factory_kinds_and_parameters(tiny_pt):
    assert isinstance(make_depth_estimator("sgbm", mode="sgbm"), SgbmEstimator)
    assert isinstance(make_depth_estimator("bm", block_size=9), BmEstimator)
    assert isinstance(make_depth_estimator("torch", path=tiny_pt, device="cpu"), TorchStereoEstimator)
    with pytest.raises(ConfigError, match=r"kinds: \['bm', 'sgbm', 'torch'\]"):
        make_depth_estimator("raft")
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['blocksize'\]"):
        make_depth_estimator("sgbm", blocksize=5)
    with pytest.raises(ConfigError, match=r"missing \['path'\]"):
        make_depth_estimator("torch")


# ---------------------------------------------------------------- learned stereo model


def _disparity_error_px(res, frame, gt) -> float:
    m = res.valid & (gt > 0)
    d_gt = frame.K[0, 0] * frame.baseline_m / gt[m]
    return float(np.median(np.abs(res.disparity_px[m] - d_gt)))


def test_tiny_torch_model_matches_ground_truth(pair, tiny_pt):
    frame, gt, table = pair
    est = TorchStereoEstimator(tiny_pt, device="cpu")
    assert est.format == "torchscript" and est.metadata.output.max_disparity_px == 96
    res = est.estimate(frame)
    _check_result_contract(res, frame)
    assert _disparity_error_px(res, frame, gt) <= 0.5
    assert _mid_range_error_mm(res, gt) <= 10.0 and res.valid[table].mean() >= 0.8


def test_fixed_size_pt2_is_resized_and_rescaled(pair, tmp_path):
    frame, gt, _ = pair
    path = tmp_path / "tiny_fixed.pt2"
    tiny.build_tiny_stereo(path, max_disparity_px=48, scale=2, size_hw=(188, 336))  # half the frame
    est = TorchStereoEstimator(path, device="cpu")
    assert est.format == "export"
    res = est.estimate(frame)
    _check_result_contract(res, frame)
    assert _disparity_error_px(res, frame, gt) <= 1.5  # frame pixels: model pixels x 2


def test_dynamic_model_is_padded_to_its_multiple(pair, tmp_path):
    frame, gt, _ = pair
    meta = tiny.tiny_metadata(96, None, 2)
    meta = meta.model_copy(update={"input": meta.input.model_copy(update={"multiple_of": 32})})
    path = tmp_path / "tiny32.pt"
    save_stereo_model(tiny.TinyStereo(96, 5, 2), path, meta)  # 376 rows -> 384, cropped back
    res = TorchStereoEstimator(path, device="cpu").estimate(frame)
    _check_result_contract(res, frame)
    assert _disparity_error_px(res, frame, gt) <= 0.5


class _HalfSize(torch.nn.Module):
    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return left[:, :1, ::2, ::2]


class _Swapped(torch.nn.Module):
    """The tiny network fed right-as-left: a wiring bug the load-time sanity check must catch."""

    def __init__(self):
        super().__init__()
        self.net = tiny.TinyStereo(64, 5, 2)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.net(right, left)


def test_sanity_check_catches_swapped_views(tmp_path):
    path = tmp_path / "swapped_views.pt"
    save_stereo_model(_Swapped(), path, tiny.tiny_metadata(64, None, 2))
    with pytest.raises(PerceptionError, match="sanity check failed"):
        TorchStereoEstimator(path, device="cpu", warmup_size_px=(96, 160))
    TorchStereoEstimator(path, device="cpu", warmup_size_px=(96, 160), sanity_check=False)  # opt-out


def _save_with_raw_metadata(path: Path, raw: str) -> Path:
    with quiet_jit():
        torch.jit.save(torch.jit.script(_HalfSize()), str(path), _extra_files={STEREO_META_ENTRY: raw})
    return path


def test_wrong_output_shape_is_named(tmp_path):
    path = tmp_path / "half.pt"
    save_stereo_model(_HalfSize(), path, tiny.tiny_metadata(64, None, 1))
    with pytest.raises(PerceptionError, match=r"warm-up output shape \(1, 1, 188, 336\); expected"):
        TorchStereoEstimator(path, device="cpu")


def test_files_that_are_not_stereo_models(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a zip archive at all")
    with pytest.raises(PerceptionError, match="not a stereo model"):
        TorchStereoEstimator(junk)
    pickle_file = tmp_path / "weights.pt"
    torch.save({"w": torch.zeros(3)}, pickle_file)
    with pytest.raises(PerceptionError, match=r"torch.save\(\) pickle"):
        TorchStereoEstimator(pickle_file)
    bare = tmp_path / "bare.pt"
    with quiet_jit():
        torch.jit.save(torch.jit.script(_HalfSize()), str(bare))
    with pytest.raises(PerceptionError, match=f"no stereo metadata entry '{STEREO_META_ENTRY}'"):
        TorchStereoEstimator(bare)
    with pytest.raises(PerceptionError, match="not found"):
        TorchStereoEstimator(tmp_path / "missing.pt")


def _meta_dict(**changes) -> dict:
    d = tiny.tiny_metadata(64, None, 1).model_dump(mode="json")
    d.update(changes)
    return d


@pytest.mark.parametrize("raw, words", [
    ("{not json", "is not valid JSON"),
    (json.dumps(_meta_dict(format_version=7)), "'format_version' is 7"),
    (json.dumps({k: v for k, v in _meta_dict().items() if k != "output"}), "key 'output': required key is missing"),
    (json.dumps(_meta_dict(output={"max_disparity_px": -1})), "'output.max_disparity_px'"),
    (json.dumps(_meta_dict(input={"height_px": 100})), "both set"),
    (json.dumps(_meta_dict(task="segmentation")), "'task'"),
    (json.dumps(_meta_dict()), "'content_hash' None does not match"),  # valid keys, no hash
])
def test_wrong_metadata_is_named(tmp_path, raw, words):
    path = _save_with_raw_metadata(tmp_path / "m.pt", raw)
    with pytest.raises(PerceptionError, match=words):
        TorchStereoEstimator(path, device="cpu")


def test_modified_model_fails_the_content_hash(tmp_path, tiny_pt):
    meta = json.loads(tiny.tiny_metadata(96, None, 2).model_dump_json())
    meta["content_hash"] = "0" * 64
    path = _save_with_raw_metadata(tmp_path / "swapped.pt", json.dumps(meta))
    with pytest.raises(PerceptionError, match="was modified"):
        TorchStereoEstimator(path, device="cpu")


def test_cuda_requested_but_missing(tiny_pt):
    if torch.cuda.is_available():
        with pytest.raises(PerceptionError, match="CUDA device"):
            TorchStereoEstimator(tiny_pt, device=f"cuda:{torch.cuda.device_count()}")
    else:
        with pytest.raises(PerceptionError, match="CUDA is not available"):
            TorchStereoEstimator(tiny_pt, device="cuda")
    with pytest.raises(PerceptionError, match="not supported"):
        TorchStereoEstimator(tiny_pt, device="tpu")
