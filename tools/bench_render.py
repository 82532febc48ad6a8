#!/usr/bin/env python
"""Ray-cast renderer timings: drivers/sim_scene.py ``SimScene.render`` against a frozen copy of
the implementation it replaced (``_baseline_render``, below), in the same run.

    .venv/bin/python tools/bench_render.py [--n 50] [--task book] [--seed 0] [--spread 0.05]

Scene: ``configs/rigs/ur5_yam.yaml`` with the task's seeded boxes (``agrt.tasks.scene``, as the
evaluation runs it; ``--task none``: the bare rig), the object lifted as if carried. Frame i:
the neck at the task's home pose with every joint moved by ``spread * sin(i + j)`` rad, and the
stereo pair ``drivers/sim_camera.py`` draws (left at 672x376 with the camera's depth range,
right 63 mm along x). Timing: wall clock per ``render`` call, in alternating blocks (all
views with the new renderer, all with the baseline, ``--rounds`` times) after a warm-up.
Reported: ms per view (median, p90) of each, their ratio, and the largest difference between
the pictures over all views (uint8 RGB, relative depth); exit status 1 if RGB differs by more
than 1 or depth by more than 1e-5 relative. On a shared machine compare the ratio, measured
under the same load, rather than the absolute times.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt import timing  # noqa: E402
from agrt.config import load_rig, load_robot  # noqa: E402
from agrt.geometry import inv_T, make_T  # noqa: E402
from agrt.robot.kinematics import ArmKinematics  # noqa: E402
from agrt.tasks.scene import episode_rig, sample_scene  # noqa: E402
from agrt.tasks.spec import load_task  # noqa: E402
from drivers.sim_camera import STEREO_BASELINE_M  # noqa: E402
from drivers.sim_scene import AMBIENT, BACKGROUND_RGB, LIGHT_DIR_WORLD, NEAR_M, SimScene  # noqa: E402


def bench_scene(task_name: str | None = "book", seed: int = 0):
    """(rig, scene, q_home) as the evaluation builds them; the object lifted as if carried."""
    base = load_rig(None, manipulator="ur5")
    if task_name is None:
        rig = base
        q_home = np.asarray(load_robot("yam").home_rad, float)
    else:
        task = load_task(task_name)
        rig = episode_rig(base, task, sample_scene(task, seed))
        q_home = np.asarray(task.neck_home_rad or load_robot("yam").home_rad, float)
    scene = SimScene.from_rig(rig)
    T_obj = rig.task.T_world_obj_start.T().copy()
    T_obj[2, 3] += rig.task.pregrasp.lift_m
    scene.set_object_pose(T_obj)
    return rig, scene, q_home


def camera_poses(rig, q_home: np.ndarray, n: int, spread_rad: float) -> list[np.ndarray]:
    """n T_world_cam (4, 4) of the left camera, the neck swaying around q_home."""
    neck = ArmKinematics(load_robot(rig.perception.robot), rig.perception.T_world_base.T())
    T_pflange_cam = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    j = np.arange(len(q_home))
    return [neck.fk(q_home + spread_rad * np.sin(i + j)) @ T_pflange_cam for i in range(n)]


def _time_views(render, views, K, width: int, height: int) -> list[float]:
    """ms per view of ``render`` over ``views`` (T_world_cam, depth_min_m, depth_max_m)."""
    ms = []
    for T, lo, hi in views:
        t0 = timing.perf_s()
        render(T, K, width, height, lo, hi)
        ms.append((timing.perf_s() - t0) * 1e3)
    return ms


def _max_difference(scene: SimScene, views, K, width: int, height: int) -> dict:
    """Largest |new - baseline| over the views: uint8 RGB, relative depth, pixels differing."""
    rgb_diff, depth_rel, px = 0, 0.0, 0
    for T, lo, hi in views:
        (rgb, depth), (rgb0, depth0) = (f(T, K, width, height, lo, hi) for f in
                                        (scene.render, lambda *a: _baseline_render(scene, *a)))
        diff = np.abs(rgb.astype(int) - rgb0)
        rgb_diff, px = max(rgb_diff, int(diff.max())), px + int(np.any(diff, axis=-1).sum())
        depth_rel = max(depth_rel, float((np.abs(depth - depth0) / np.maximum(depth0, 1e-6)).max()))
    return {"max_rgb_diff": rgb_diff, "pixels_differing": px, "max_depth_rel_diff": depth_rel}


def bench_render(n: int = 50, task_name: str | None = "book", seed: int = 0, spread_rad: float = 0.05,
                 rounds: int = 2) -> dict:
    """Timings in ``rounds`` alternating blocks (all views new, all views baseline, ...), so
    each renderer runs with its own buffers warm as in the camera process; then the diffs."""
    rig, scene, q_home = bench_scene(task_name, seed)
    c, K = rig.camera, rig.camera.K()
    T_cam_right = make_T(p=[STEREO_BASELINE_M, 0.0, 0.0])
    views = [v for T in camera_poses(rig, q_home, n, spread_rad)
             for v in ((T, c.depth_min_m, c.depth_max_m), (T @ T_cam_right, 0.0, np.inf))]
    renderers = {"new": scene.render, "baseline": lambda *a: _baseline_render(scene, *a)}
    for f in renderers.values():  # warm-up: buffers, caches
        _time_views(f, views[:2], K, c.width_px, c.height_px)
    ms = {name: [] for name in renderers}
    for _ in range(rounds):
        for name, f in renderers.items():
            ms[name] += _time_views(f, views, K, c.width_px, c.height_px)
    stats = {k: {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))} for k, v in ms.items()}
    return {"views": len(views), "size": [c.width_px, c.height_px], "boxes": len(scene.boxes) + 1,
            "spheres": len(scene.spheres), "ms_per_view": stats,
            "speedup_median": stats["baseline"]["median"] / stats["new"]["median"],
            **_max_difference(scene, views, K, c.width_px, c.height_px)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=50, help="stereo frames (2 views each)")
    ap.add_argument("--task", default="book", help="task scene (configs/tasks), or 'none' for the bare rig")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spread", type=float, default=0.05, help="neck sway amplitude (rad)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating timing blocks per renderer")
    args = ap.parse_args(argv)
    task = None if args.task == "none" else args.task
    r = bench_render(args.n, task, args.seed, args.spread, args.rounds)
    print(f"{r['views']} views {r['size'][0]}x{r['size'][1]}, {r['boxes']} boxes, {r['spheres']} spheres "
          f"(task {args.task}, seed {args.seed})")
    for name, s in r["ms_per_view"].items():
        print(f"  {name:9s} {s['median']:7.2f} ms/view median {s['p90']:7.2f} p90")
    print(f"  speed-up {r['speedup_median']:.1f}x (median)")
    print(f"  max |rgb - baseline| {r['max_rgb_diff']} ({r['pixels_differing']} pixels differ), "
          f"max depth relative difference {r['max_depth_rel_diff']:.2e}")
    return 0 if r["max_rgb_diff"] <= 1 and r["max_depth_rel_diff"] <= 1e-5 else 1


# ---------------------------------------------------------------- baseline: the renderer before
# A frozen copy of SimScene.render as it was (full-image window for boxes straddling the camera
# plane, float selects, broadcasting over the colour axis); only the renderer is copied: the
# scene (boxes, spheres, constants) is shared.

def _baseline_render(scene: SimScene, T_world_cam, K, width, height, depth_min_m=0.0, depth_max_m=np.inf):
    u = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    v = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    T_cam_world = inv_T(T_world_cam)
    t_best = np.full((height, width), np.inf, dtype=np.float32)
    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[:] = BACKGROUND_RGB
    for b in [*scene.boxes, scene.obj]:
        _b_draw_box(b, T_cam_world, K, u, v, t_best, rgb)
    for s in scene.spheres:
        _b_draw_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb)
    t_best[~np.isfinite(t_best) | (t_best < depth_min_m) | (t_best > depth_max_m)] = 0.0
    np.clip(rgb, 0.0, 1.0, out=rgb)
    rgb *= 255.0
    rgb += 0.5
    return rgb.astype(np.uint8), t_best


def _b_draw_box(b, T_cam_world, K, u, v, t_best, rgb) -> None:
    half = (0.5 * b.size_m).astype(np.float32)
    T_cam_box = T_cam_world @ b.T_world_box
    win = _b_window(T_cam_box, _B_CUBE * half, K, t_best.shape)
    if win is None:
        return
    sl = np.s_[win[0]:win[1], win[2]:win[3]]
    uw, vw = u[:, win[2]:win[3]], v[win[0]:win[1]]
    T_box_cam = inv_T(T_cam_box)
    R, o = T_box_cam[:3, :3].astype(np.float32), T_box_cam[:3, 3].astype(np.float32)
    d = [R[k, 0] * uw + R[k, 1] * vw + R[k, 2] for k in range(3)]
    near, t_out = [], None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(3):
            inv = 1.0 / d[k]
            ta, tb = (-half[k] - o[k]) * inv, (half[k] - o[k]) * inv
            near.append(np.minimum(ta, tb))
            far = np.maximum(ta, tb)
            t_out = far if t_out is None else np.minimum(t_out, far)
        t_in = np.maximum(np.maximum(near[0], near[1]), near[2])
        hit = (t_in <= t_out) & (t_in > NEAR_M) & (t_in < t_best[sl])
    if not np.any(hit):
        return
    t = np.where(hit, t_in, np.float32(0.0))
    L = (b.T_world_box[:3, :3].T @ LIGHT_DIR_WORLD).astype(np.float32)
    ndl = np.zeros_like(t)
    for k in range(3):
        ndl = np.where(near[k] == t_in, -np.sign(d[k]) * L[k], ndl)
    shade = AMBIENT + (1.0 - AMBIENT) * np.clip(ndl, 0.0, 1.0)
    p_b = [o[k] + t * d[k] for k in range(3)]
    gain = (_b_texture(b.texture, p_b) * shade)[..., None]
    np.copyto(t_best[sl], t_in, where=hit)
    np.copyto(rgb[sl], gain * b.colour_rgb.astype(np.float32), where=hit[..., None])


def _b_draw_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb) -> None:
    c = T_cam_world[:3, :3] @ s.centre_world_m + T_cam_world[:3, 3]
    T_cam_s = np.eye(4)
    T_cam_s[:3, 3] = c
    win = _b_window(T_cam_s, _B_CUBE * s.radius_m, K, t_best.shape)
    if win is None:
        return
    sl = np.s_[win[0]:win[1], win[2]:win[3]]
    uw, vw = u[:, win[2]:win[3]], v[win[0]:win[1]]
    a = uw * uw + vw * vw + 1.0
    bq = -(uw * c[0] + vw * c[1] + c[2])
    disc = bq * bq - a * (c @ c - s.radius_m ** 2)
    with np.errstate(invalid="ignore"):
        t = (-bq - np.sqrt(disc)) / a
    hit = (disc >= 0) & (t > NEAR_M) & (t < t_best[sl])
    if not np.any(hit):
        return
    th = t[hit]
    ub, vb = np.broadcast_to(uw, hit.shape)[hit], np.broadcast_to(vw, hit.shape)[hit]
    n_cam = (np.stack([th * ub, th * vb, th], axis=-1) - c) / s.radius_m
    t_best[sl][hit] = th
    n_world = n_cam @ T_world_cam[:3, :3].T
    shade = AMBIENT + (1.0 - AMBIENT) * np.clip(n_world @ LIGHT_DIR_WORLD, 0.0, 1.0)
    rgb[sl][hit] = s.colour_rgb * (0.75 + 0.25 * shade)[:, None]


_B_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _b_window(T_cam_prim, corners, K, shape):
    h, w = shape
    p = corners @ T_cam_prim[:3, :3].T + T_cam_prim[:3, 3]
    z = p[:, 2]
    if np.all(z <= NEAR_M):
        return None
    if np.any(z <= NEAR_M):
        return 0, h, 0, w
    u = K[0, 0] * p[:, 0] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, w)
    v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, h)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


_B_NOISE = np.random.default_rng(20240611).random((256 * 256,), dtype=np.float32)


def _b_cell_noise(p, cell_m):
    i, j, k = (np.floor(x * np.float32(1.0 / cell_m)).astype(np.int32) for x in p)
    return _B_NOISE.take(((i + 7919 * k) & 255) << 8 | ((j + 104729 * k) & 255))


def _b_texture(kind, p_b):
    if kind == "plain":
        return 1.0
    fine = _b_cell_noise(p_b, 0.003)
    if kind == "fine":
        return 0.9 + 0.2 * fine
    c5, c14 = (_b_checker(p_b[0], p_b[1], cells_per_m) for cells_per_m in (20.0, 7.0))
    return 0.65 + 0.12 * c5 + 0.06 * c14 + 0.3 * fine


def _b_checker(x, y, cells_per_m):
    s = np.float32(cells_per_m)
    return ((np.floor(x * s).astype(np.int32) + np.floor(y * s).astype(np.int32)) & 1).astype(np.float32)


if __name__ == "__main__":
    sys.exit(main())
