#!/usr/bin/env python
"""Depth estimator timings and accuracy on rendered rectified pairs of the rig's tabletop.

    .venv/bin/python tools/bench_depth.py [--runs 20] [--sizes 672x376,1280x720] [--device cpu]

Scene: ``configs/rigs/ur5_yam.yaml`` rendered by drivers/sim_scene.py from the neck camera at
the YAM's home pose (left view at ``T_world_cam``, right view at ``T_world_cam @ trans(+B, 0,
0)``, B = 63 mm, the ZED Mini's). Intrinsics are the rig's 672x376 ones scaled per axis.
Estimators at their defaults (search range from fx * B / 0.3 m, explicit left-right check):
SGBM 3-way, full SGBM, BM, and the tiny weight-free torch model of tools/build_tiny_stereo.py
(max disparity sized to the resolution); plus 3-way variants: the matcher's internal
left-right check, with it two merged rows (``row_step=2``) and matching at most 700 px wide
(the rig default's settings, here on the whole frame; tools/bench_perception.py adds the crop
region), downscale 2, and nd 64 without left-right check (the facts/apis.md §6 set-up, a
reference for how loaded the machine is). Timings wrap ``estimate()`` (grey conversion, matching, left-right check, depth)
after one warm-up call, round-robin over the estimators. Validity: valid pixels / pixels with ground truth in [0.3, 2.0] m.
Errors: |z - z_gt| over valid pixels with ground truth. Also importable: :func:`bench_depth`.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agrt import timing  # noqa: E402
from agrt.config import load_rig  # noqa: E402
from agrt.geometry import make_T  # noqa: E402
from agrt.perception.depth import DepthEstimator, make_depth_estimator  # noqa: E402
from agrt.perception.stereo import StereoFrame  # noqa: E402
from agrt.runtime.assemble import build_arms  # noqa: E402
from drivers.sim_scene import SimScene  # noqa: E402

ZED_MINI_BASELINE_M = 0.063
BASE_SIZE = (672, 376)  # (w, h) of the rig's camera config
MIN_DEPTH_M, MAX_DEPTH_M = 0.3, 2.0


def neck_home_camera(rig) -> np.ndarray:
    """T_world_cam (4, 4) of the left rectified camera with the neck at its home pose."""
    neck = build_arms(rig)["neck"]
    T_world_pflange = neck.fk(np.asarray(neck.config.home_rad, dtype=float))
    return T_world_pflange @ rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()


def scaled_K(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Rig intrinsics (at 672x376) scaled per axis to width x height (pixel centres kept)."""
    sx, sy = width / BASE_SIZE[0], height / BASE_SIZE[1]
    out = K.astype(float).copy()
    out[0, 0], out[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
    out[1, 1], out[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
    return out


def rig_stereo_pair(width: int = 672, height: int = 376, rig_name: str = "ur5_yam",
                    baseline_m: float = ZED_MINI_BASELINE_M) -> tuple[StereoFrame, np.ndarray, np.ndarray]:
    """(frame, depth_gt_m (H, W) float32 with 0 = no hit, table_mask (H, W) bool: the table is
    the visible surface) of the rig scene seen from the neck home pose."""
    rig = load_rig(rig_name)
    scene = SimScene.from_rig(rig)
    T_world_cam = neck_home_camera(rig)
    K = scaled_K(rig.camera.K(), width, height)
    left, depth_gt = scene.render(T_world_cam, K, width, height)
    right, _ = scene.render(T_world_cam @ make_T(p=[baseline_m, 0.0, 0.0]), K, width, height)
    table_only = SimScene([scene.boxes[0]], [], scene.boxes[0])  # the table alone, drawn twice
    _, depth_table = table_only.render(T_world_cam, K, width, height)
    table = (depth_table > 0) & (np.abs(depth_table - depth_gt) < 1e-4)
    frame = StereoFrame("head", 0, 0, left, right, K, baseline_m)
    return frame, depth_gt, table


def depth_errors(depth_m: np.ndarray, valid: np.ndarray, depth_gt_m: np.ndarray,
                 z_lo_m: float = MIN_DEPTH_M, z_hi_m: float = MAX_DEPTH_M) -> dict:
    """Validity over ground-truth pixels in [z_lo, z_hi] and |z - z_gt| statistics (mm)."""
    has_gt = (depth_gt_m >= z_lo_m) & (depth_gt_m <= z_hi_m)
    m = valid & has_gt
    err_mm = np.abs(depth_m[m] - depth_gt_m[m]) * 1e3
    none = float("nan")
    return {
        "valid_ratio": float(m.sum() / max(1, has_gt.sum())),
        "median_err_mm": float(np.median(err_mm)) if err_mm.size else none,
        "p90_err_mm": float(np.percentile(err_mm, 90)) if err_mm.size else none,
        "outliers_pct": float((err_mm > 20.0).mean() * 100) if err_mm.size else none,  # > 2 cm
    }


def time_estimators(ests: dict[str, DepthEstimator], frame: StereoFrame, runs: int) -> tuple[dict, dict]:
    """Round-robin timing (one call of each estimator per round, so background load hits them
    alike) after one warm-up call each; returns ({name: stats}, {name: last DepthResult})."""
    ts_ms: dict[str, list[float]] = {name: [] for name in ests}
    last = {name: est.estimate(frame) for name, est in ests.items()}  # warm-up
    for _ in range(runs):
        for name, est in ests.items():
            t0 = timing.perf_s()
            last[name] = est.estimate(frame)
            ts_ms[name].append((timing.perf_s() - t0) * 1e3)
    stats = {name: {"median_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)), "n": runs}
             for name, t in ts_ms.items()}
    return stats, last


def _estimators(width: int, fx_px: float, tmp: Path, device: str) -> dict[str, DepthEstimator]:
    from build_tiny_stereo import build_tiny_stereo

    rng = dict(min_depth_m=MIN_DEPTH_M, max_depth_m=MAX_DEPTH_M)
    max_disp = int(np.ceil(fx_px * ZED_MINI_BASELINE_M / MIN_DEPTH_M / 16.0) * 16)
    tiny = tmp / f"tiny_{width}.pt"
    build_tiny_stereo(tiny, max_disparity_px=max_disp, scale=2)
    return {
        "sgbm_3way": make_depth_estimator("sgbm", mode="3way", **rng),
        "sgbm_full": make_depth_estimator("sgbm", mode="sgbm", **rng),
        "sgbm_3way_internal_lr": make_depth_estimator("sgbm", mode="3way", lr_check="internal", **rng),
        "sgbm_3way_int_rows2_w700": make_depth_estimator("sgbm", mode="3way", lr_check="internal", row_step=2,
                                                         max_width_px=700, **rng),
        "sgbm_3way_down2": make_depth_estimator("sgbm", mode="3way", downscale=2, **rng),
        # the facts/apis.md §6 set-up (nd 64, no left-right check): compare with its 12.6 ms
        "sgbm_3way_nd64_nolr": make_depth_estimator("sgbm", num_disparities=64, lr_check=False, **rng),
        "bm": make_depth_estimator("bm", **rng),
        "torch_tiny": make_depth_estimator("torch", path=tiny, device=device, **rng),
    }


def bench_depth(sizes=((672, 376), (1280, 720)), runs: int = 20, device: str = "cpu") -> dict:
    """{"WxH": {estimator: {median_ms, p90_ms, n, valid_ratio, median_err_mm, ...}}}."""
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as td:
        for w, h in sizes:
            frame, gt, _ = rig_stereo_pair(w, h)
            ests = _estimators(w, frame.K[0, 0], Path(td), device)
            stats, results = time_estimators(ests, frame, runs)
            row = out.setdefault(f"{w}x{h}", {})
            for name, est in ests.items():
                res = results[name]
                nd = est.search_range(frame) if hasattr(est, "search_range") else None
                row[name] = {**stats[name], **depth_errors(res.depth_m, res.valid, gt), "num_disparities": nd}
    return out


def print_table(results: dict) -> None:
    print(f"{'size':>9} {'estimator':<24} {'nd':>4} {'med ms':>8} {'p90 ms':>8} {'valid':>6} "
          f"{'med err mm':>10} {'p90 err mm':>10} {'>2cm %':>7}")
    for size, row in results.items():
        for name, r in row.items():
            nd = "-" if r["num_disparities"] is None else str(r["num_disparities"])
            print(f"{size:>9} {name:<24} {nd:>4} {r['median_ms']:8.1f} {r['p90_ms']:8.1f} {r['valid_ratio']:6.1%} "
                  f"{r['median_err_mm']:10.2f} {r['p90_err_mm']:10.2f} {r['outliers_pct']:7.2f}")


def main(argv: list[str] | None = None) -> int:
    import cv2
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--sizes", default="672x376,1280x720")
    ap.add_argument("--device", default="cpu", help="torch device for the tiny model")
    a = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    print(f"cv2 {cv2.__version__} threads={cv2.getNumThreads()}, torch {torch.__version__} "
          f"threads={torch.get_num_threads()}, runs={a.runs}")
    print_table(bench_depth(sizes, a.runs, a.device))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
