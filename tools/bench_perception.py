#!/usr/bin/env python
"""Stereo frame -> policy-ready world cloud at 672x376 (ZED VGA) and 1280x720: per-stage times
and accuracy, against a straightforward baseline measured interleaved in the same run.

    .venv/bin/python tools/bench_perception.py [--n 40] [--sizes 672x376,1280x720] [--crop x0,y0,z0,x1,y1,z1]

Scene: the ur5_yam rig's tabletop rendered from the neck camera at its home pose; crop box and
voxel size of the reference policy (``--crop`` another world box, e.g. a smaller
one that the camera sees only in part of the image). Threads as in ``agrt deploy`` (torch 1, OpenCV 2).

- **agrt** (what the runtime does): ``roi`` = crop box -> image region
  (:meth:`WorldCloudBuilder.depth_roi`); ``depth`` = the rig's default estimator on that region
  (``match`` = the OpenCV matcher alone; the rest is grey, resize, validity, enlarging); ``cloud`` = back-projection fused
  with the crop (``backproj``) and voxels + budget (``voxel``).
- **baseline**: the rig estimator's matcher settings on the whole frame (no region, no row
  merging, no width limit), then ``cv2.reprojectImageTo3D`` + mask + (N, 3) world transform +
  box crop + ``np.unique(axis=0)`` voxels.

``cpu``/``base cpu``: CPU time of the process (all its threads) for the same work, which the
other users of a shared machine inflate far less than wall time; on an idle 2-core machine the
wall time lies between cpu/2 and cpu. The load average is printed with each size.
``err`` is the median world-point error (mm) against the renderer's depth on pixels with true
depth 0.5-0.8 m (tests/test_perception_accuracy.py's measure); ``voxels`` the cloud size.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt import timing  # noqa: E402
from agrt.config import load_rig  # noqa: E402
from agrt.geometry import make_T  # noqa: E402
from agrt.perception.cloud import PixelGrid  # noqa: E402
from agrt.perception.depth import make_depth_estimator  # noqa: E402
from agrt.perception.stereo import StereoFrame  # noqa: E402
from agrt.perception.world_cloud import CloudSpec, WorldCloudBuilder  # noqa: E402
from agrt.runtime.assemble import build_arms  # noqa: E402
from agrt.runtime.deploy import limit_threads  # noqa: E402
from drivers.sim_scene import SimScene  # noqa: E402

CROP_MIN = np.array([-0.2, -0.4, -0.01], np.float32)  # tools/build_reference_policy.py
CROP_MAX = np.array([0.7, 0.5, 0.6], np.float32)
VOXEL_M = 0.005
STAGES = ("roi", "match", "depth", "backproj", "voxel", "total", "base depth", "base cloud", "base total",
          "cpu", "base cpu")


def _pair(rig, kin, w, h):
    s = w / rig.camera.width_px
    K = np.diag([rig.camera.fx_px * s, rig.camera.fy_px * s, 1.0])
    K[0, 2], K[1, 2] = rig.camera.cx_px * s, rig.camera.cy_px * s
    T_pflange_cam = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    q = kin["neck"].config.q_home_rad
    T_world_cam = kin["neck"].fk(q) @ T_pflange_cam
    scene = SimScene.from_rig(rig)
    B = rig.camera.baseline_m
    left, depth_true = scene.render(T_world_cam, K, w, h)
    right, _ = scene.render(T_world_cam @ make_T(None, [B, 0, 0]), K, w, h)
    return StereoFrame("bench", 1, 0, left, right, K, B), T_world_cam, T_pflange_cam, q, depth_true


def _baseline_cloud(disp, K, B, T_world_cam, rgb, crop_min, crop_max):
    Q = np.array([[1, 0, 0, -K[0, 2]], [0, 1, 0, -K[1, 2]], [0, 0, 0, K[0, 0]], [0, 0, 1 / B, 0]], float)
    P = cv2.reprojectImageTo3D(disp.astype(np.float32), Q, handleMissingValues=True)
    m = (disp > 0) & (P[..., 2] < 1e4)
    pts = P[m]
    cols = rgb[m].astype(np.float32) / 255
    pw = pts @ T_world_cam[:3, :3].T.astype(np.float32) + T_world_cam[:3, 3].astype(np.float32)
    keep = np.all((pw >= crop_min) & (pw <= crop_max), axis=1)
    pw, cols = pw[keep], cols[keep]
    _, idx = np.unique(np.floor(pw / VOXEL_M).astype(np.int32), axis=0, return_index=True)
    return pw[idx], cols[idx]


def world_error_mm(depth_m, valid, depth_true, K) -> float:
    """Median distance (mm) between estimated and true camera points of the same pixels, 0.5-0.8 m."""
    h, w = depth_m.shape
    g = PixelGrid.from_K(K, w, h)
    m = valid & (depth_true > 0.5) & (depth_true < 0.8)
    if not m.any():
        return float("nan")
    ray = np.stack([g.xn[m], g.yn[m], np.ones(int(m.sum()), np.float32)], axis=1)
    return float(np.median(np.abs(depth_m[m] - depth_true[m]) * np.linalg.norm(ray, axis=1)) * 1e3)


def _baseline_params(params: dict) -> dict:
    return {k: v for k, v in params.items() if k not in ("max_width_px", "row_step")}


def bench(w: int, h: int, n: int, crop_min=CROP_MIN, crop_max=CROP_MAX) -> dict:
    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    fr, T_world_cam, T_pflange_cam, q, depth_true = _pair(rig, kin, w, h)
    est = make_depth_estimator(rig.depth.kind, **rig.depth.params)  # what the runtime uses
    base = make_depth_estimator(rig.depth.kind, **_baseline_params(rig.depth.params))
    spec = CloudSpec(crop_min, crop_max, VOXEL_M, 8192, 50, 0.05)
    b = WorldCloudBuilder(lambda _q: T_world_cam @ np.linalg.inv(T_pflange_cam), np.eye(4), T_pflange_cam, spec,
                          rig.camera.depth_min_m, rig.camera.depth_max_m)
    rows: dict[str, list[float]] = {k: [] for k in STAGES}
    for i in range(n + 1):  # the first round warms up (matchers are created)
        c0 = timing.cpu_s()
        t0 = timing.perf_s()
        roi = b.depth_roi(fr.K, w, h, q)
        t1 = timing.perf_s()
        d = est.estimate(fr, roi)
        t2 = timing.perf_s()
        obs = b.build(0, fr.left, d.depth_m, fr.K, q)
        t3 = timing.perf_s()
        c3 = timing.cpu_s()
        bd = base.estimate(fr)
        t4 = timing.perf_s()
        pb, _ = _baseline_cloud(bd.disparity_px, fr.K, fr.baseline_m, T_world_cam, fr.left, crop_min, crop_max)
        t5 = timing.perf_s()
        c5 = timing.cpu_s()
        if i == 0:
            continue
        ms = {"roi": t1 - t0, "match": d.timings_ms["match"] / 1e3, "depth": t2 - t1,
              "backproj": obs.stats["backproject_ms"] / 1e3, "voxel": obs.stats["crop_voxel_ms"] / 1e3,
              "total": t3 - t0, "base depth": t4 - t3, "base cloud": t5 - t4, "base total": t5 - t3,
              "cpu": c3 - c0, "base cpu": c5 - c3}
        for k, v in ms.items():
            rows[k].append(v * 1e3)
    out = {k: float(np.median(v)) for k, v in rows.items()}
    ratios = np.array(rows["total"]) / np.array(rows["base total"])  # per interleaved round
    return out | {"ratio": float(np.median(ratios)), "points": len(obs.points), "base points": len(pb),
                  "err": world_error_mm(d.depth_m, d.valid, depth_true, fr.K),
                  "base err": world_error_mm(bd.depth_m, bd.valid, depth_true, fr.K),
                  "roi size": f"{roi.shape[1]}x{roi.shape[0]}"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--sizes", default="672x376,1280x720")
    ap.add_argument("--crop", default=None, help="world crop box x0,y0,z0,x1,y1,z1 (m)")
    a = ap.parse_args()
    box = (CROP_MIN, CROP_MAX)
    if a.crop:
        v = np.array([float(x) for x in a.crop.split(",")], np.float32)
        box = (v[:3], v[3:])
    threads = limit_threads()
    print(f"cv2 {cv2.__version__} threads={cv2.getNumThreads()}, torch threads={threads}; ms, median of {a.n} "
          "interleaved rounds; ratio = median per-round total / baseline total")
    print(f"{'size':<10}" + "".join(f"{k:>11}" for k in STAGES) + f"{'ratio':>7}")
    for w, h in (tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")):
        load = os.getloadavg()[0]
        r = bench(w, h, a.n, *box)
        load = max(load, os.getloadavg()[0])
        print(f"{w}x{h:<6}" + "".join(f"{r[k]:>11.1f}" for k in STAGES) + f"{r['ratio']:>7.2f}")
        print(f"{'':10}region {r['roi size']}; voxels {r['points']} "
              f"(baseline {r['base points']}); err {r['err']:.2f} mm (baseline {r['base err']:.2f} mm); "
              f"load average {load:.1f}")


if __name__ == "__main__":
    main()
