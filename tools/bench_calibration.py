"""Sphere calibration: time and accuracy over random neck poses near the calibration pose.

    .venv/bin/python tools/bench_calibration.py [--n 40] [--seed 0] [--spread 0.12] [--iters 2]

Each trial perturbs every neck joint uniformly by +-spread rad around the calibration pose
(all three spheres 0.40-0.58 m away at the centre pose), renders a rectified 672x376 pair of
the ur5_yam rig scene (baseline 63 mm) and calibrates. Accuracy is the error of
T_world_pbase vs the rig's nominal one (the simulator's ground truth); a pose whose spheres
leave the view is counted with the reason, not scored. Timing wraps ``calibrate`` only.
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

from agrt import timing
from agrt.config import load_rig
from agrt.geometry import make_T, pose_error
from agrt.perception.calibration import CalibrationConfig, CalibrationError, calibrate, camera_in_pbase
from agrt.perception.stereo import StereoFrame
from agrt.runtime.assemble import build_arms
from drivers.sim_scene import SimScene

Q_CALIB_RAD = np.array([0.056, 0.875, 0.705, -0.744, 0.173, -0.107])
BASELINE_M = 0.063


def _stats(a: list[float], scale: float = 1.0) -> dict:
    x = np.asarray(a) * scale
    if x.size == 0:
        return {}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def bench_calibration(n: int = 40, seed: int = 0, spread_rad: float = 0.12, iters: int = 2) -> dict:
    rig = load_rig("ur5_yam")
    neck = build_arms(rig)["neck"]
    scene, K, T_gt = SimScene.from_rig(rig), rig.camera.K(), rig.perception.T_world_base.T()
    cfg = CalibrationConfig(perspective_iters=iters)
    rng = np.random.default_rng(seed)
    times_s, pos_m, rot_deg, fails = [], [], [], collections.Counter()
    for i in range(n):
        q = Q_CALIB_RAD + (rng.uniform(-spread_rad, spread_rad, 6) if i else 0.0)
        T_pbase_cam = camera_in_pbase(neck, q, rig.perception)
        T_world_cam = T_gt @ T_pbase_cam
        imgs = [scene.render(T, K, rig.camera.width_px, rig.camera.height_px)[0]
                for T in (T_world_cam, T_world_cam @ make_T(p=[BASELINE_M, 0, 0]))]
        frame = StereoFrame("head", i, 0, *imgs, K, BASELINE_M)
        t0 = timing.perf_s()
        try:
            res = calibrate(frame, T_pbase_cam, rig.spheres, cfg)
        except CalibrationError as e:
            fails[str(e).split(" (")[0].split(":")[0]] += 1
            continue
        times_s.append(timing.perf_s() - t0)
        dp, dr = pose_error(res.T_world_pbase, T_gt)
        pos_m.append(dp)
        rot_deg.append(float(np.degrees(dr)))
    return {"n": n, "scored": len(pos_m), "perspective_iters": iters, "time_ms": _stats(times_s, 1e3),
            "pos_err_mm": _stats(pos_m, 1e3), "rot_err_deg": _stats(rot_deg), "failures": dict(fails)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spread", type=float, default=0.12, help="joint perturbation, rad")
    ap.add_argument("--iters", type=int, default=2, help="perspective correction iterations")
    a = ap.parse_args()
    print(json.dumps(bench_calibration(a.n, a.seed, a.spread, a.iters), indent=2))


if __name__ == "__main__":
    main()
