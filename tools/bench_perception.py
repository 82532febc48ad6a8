#!/usr/bin/env python
"""Frame -> policy-ready world cloud: per-stage times at 672x376 (ZED VGA) and 1280x720,
against a straightforward baseline measured in the same run (same depth map, then
``cv2.reprojectImageTo3D`` + mask + world transform + ``np.unique(axis=0)`` voxels).

    .venv/bin/python tools/bench_perception.py [--n 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt.config import load_rig  # noqa: E402
from agrt.geometry import make_T  # noqa: E402
from agrt.perception.depth import make_depth_estimator  # noqa: E402
from agrt.perception.stereo import StereoFrame  # noqa: E402
from agrt.perception.world_cloud import CloudSpec, WorldCloudBuilder  # noqa: E402
from agrt.runtime.assemble import build_arms  # noqa: E402
from drivers.sim_scene import SimScene  # noqa: E402

CROP_MIN = np.array([-0.2, -0.4, -0.01], np.float32)
CROP_MAX = np.array([0.7, 0.5, 0.6], np.float32)
VOXEL_M = 0.005


def _pair(rig, kin, w, h):
    s = w / rig.camera.width_px
    K = np.diag([rig.camera.fx_px * s, rig.camera.fy_px * s, 1.0])
    K[0, 2], K[1, 2] = rig.camera.cx_px * s, rig.camera.cy_px * s
    T_pflange_cam = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    q = kin["neck"].config.q_home_rad
    T_world_cam = kin["neck"].fk(q) @ T_pflange_cam
    scene = SimScene.from_rig(rig)
    B = rig.camera.baseline_m
    left, _ = scene.render(T_world_cam, K, w, h)
    right, _ = scene.render(T_world_cam @ make_T(None, [B, 0, 0]), K, w, h)
    return StereoFrame("bench", 1, 0, left, right, K, B), T_world_cam, T_pflange_cam, q


def _baseline(disp, K, B, T_world_cam, rgb):
    Q = np.array([[1, 0, 0, -K[0, 2]], [0, 1, 0, -K[1, 2]], [0, 0, 0, K[0, 0]], [0, 0, 1 / B, 0]], float)
    P = cv2.reprojectImageTo3D(disp.astype(np.float32), Q, handleMissingValues=True)
    m = (disp > 0) & (P[..., 2] < 1e4)
    pts = P[m]
    cols = rgb[m].astype(np.float32) / 255
    pw = pts @ T_world_cam[:3, :3].T.astype(np.float32) + T_world_cam[:3, 3].astype(np.float32)
    keep = np.all((pw >= CROP_MIN) & (pw <= CROP_MAX), axis=1)
    pw, cols = pw[keep], cols[keep]
    _, idx = np.unique(np.floor(pw / VOXEL_M).astype(np.int32), axis=0, return_index=True)
    return pw[idx], cols[idx]


def bench(w: int, h: int, n: int) -> dict:
    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    fr, T_world_cam, T_pflange_cam, q = _pair(rig, kin, w, h)
    est = make_depth_estimator(rig.depth.kind, **rig.depth.params)  # what the runtime uses
    spec = CloudSpec(CROP_MIN, CROP_MAX, VOXEL_M, 8192, 50, 0.05)
    b = WorldCloudBuilder(lambda _q: T_world_cam @ np.linalg.inv(T_pflange_cam), np.eye(4), T_pflange_cam, spec)
    rows = {"depth": [], "backproject": [], "crop+voxel": [], "total": [], "baseline cloud": [], "baseline total": []}
    for _ in range(n):
        t0 = time.perf_counter()
        d = est.estimate(fr)
        t1 = time.perf_counter()
        obs = b.build(0, fr.left, d.depth_m, fr.K, q)
        t2 = time.perf_counter()
        _baseline(d.disparity_px, fr.K, fr.baseline_m, T_world_cam, fr.left)
        t3 = time.perf_counter()
        rows["depth"].append((t1 - t0) * 1e3)
        rows["backproject"].append(obs.stats["backproject_ms"])
        rows["crop+voxel"].append(obs.stats["crop_voxel_ms"])
        rows["total"].append((t2 - t0) * 1e3)
        rows["baseline cloud"].append((t3 - t2) * 1e3)
        rows["baseline total"].append((t1 - t0 + t3 - t2) * 1e3)
    return {k: float(np.median(v)) for k, v in rows.items()} | {"points": len(obs.points),
                                                                 "valid": d.valid_ratio}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20)
    a = ap.parse_args()
    print(f"{'size':<10}{'depth':>8}{'backproj':>10}{'crop+vox':>10}{'total':>8}{'baseline':>10}{'ratio':>7}  (ms, median of {a.n})")
    for w, h in ((672, 376), (1280, 720)):
        r = bench(w, h, a.n)
        print(f"{w}x{h:<6}{r['depth']:>8.1f}{r['backproject']:>10.1f}{r['crop+voxel']:>10.1f}{r['total']:>8.1f}"
              f"{r['baseline total']:>10.1f}{r['total'] / r['baseline total']:>7.2f}   points {r['points']}, "
              f"valid {r['valid']:.0%}")


if __name__ == "__main__":
    main()
