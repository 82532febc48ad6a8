"""The ray-cast renderer (drivers/sim_scene.py) draws the same pictures, bit for bit, as the
straightforward implementation it replaced (kept below as ``_reference_render``; the same
copy is the baseline of tools/bench_render.py): task scenes from the neck camera, random
viewpoints around the table (boxes beside, behind and straddling the camera, boxes leaving
the image), and renders from two threads at once (scratch buffers are per thread)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from agrt.config import load_rig, load_robot
from agrt.geometry import inv_T, make_T
from agrt.robot.kinematics import ArmKinematics
from agrt.tasks.scene import episode_rig, sample_scene
from agrt.tasks.spec import load_task
from drivers import sim_scene
from drivers.sim_scene import AMBIENT, BACKGROUND_RGB, LIGHT_DIR_WORLD, NEAR_M, SimScene

B_M = 0.063  # stereo baseline of drivers/sim_camera.py


def _task_scene(task_name: str, seed: int = 0):
    task = load_task(task_name)
    rig = episode_rig(load_rig(None, manipulator="ur5"), task, sample_scene(task, seed))
    scene = SimScene.from_rig(rig)
    neck = ArmKinematics(load_robot("yam"), rig.perception.T_world_base.T())
    T_pflange_cam = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    q0 = np.asarray(task.neck_home_rad or load_robot("yam").home_rad, float)
    poses = [neck.fk(q0 + 0.08 * np.sin(i + np.arange(q0.size))) @ T_pflange_cam for i in range(2)]
    return rig, scene, poses


def _assert_same(scene: SimScene, T_world_cam, K, w, h, lo=0.0, hi=np.inf) -> None:
    rgb, depth = scene.render(T_world_cam, K, w, h, lo, hi)
    rgb0, depth0 = _reference_render(scene, T_world_cam, K, w, h, lo, hi)
    assert rgb.dtype == np.uint8 and rgb.shape == (h, w, 3) and rgb.flags.c_contiguous
    assert depth.dtype == np.float32 and depth.shape == (h, w)
    np.testing.assert_array_equal(rgb, rgb0)
    np.testing.assert_array_equal(depth, depth0)


@pytest.mark.parametrize("task_name", ["book", "bread"])
def test_task_scene_stereo_pairs_match_the_reference(task_name):
    rig, scene, poses = _task_scene(task_name)
    c = rig.camera
    for T in poses:
        _assert_same(scene, T, c.K(), c.width_px, c.height_px, c.depth_min_m, c.depth_max_m)
        _assert_same(scene, T @ make_T(p=[B_M, 0.0, 0.0]), c.K(), c.width_px, c.height_px)


def _look_at(eye, target) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    down = np.array([0.0, 0.0, -1.0])
    y = down - (down @ z) * z  # image down: world down, made orthogonal to the optical axis
    y /= np.linalg.norm(y)
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), eye)


def test_random_viewpoints_match_the_reference():
    rig, scene, _ = _task_scene("pour")
    w, h = 224, 126
    K = rig.camera.K().copy()
    K[:2] *= w / rig.camera.width_px
    rng = np.random.default_rng(7)
    centres = [b.T_world_box[:3, 3] for b in [*scene.boxes, scene.obj]]
    for i in range(14):
        target = centres[i % len(centres)] + rng.normal(0, 0.05, 3)
        eye = target + rng.normal(0, 1, 3) * [0.4, 0.4, 0.2] + [0, 0, 0.25]  # some inside/beside boxes
        _assert_same(scene, _look_at(eye, target), K, w, h, 0.1, 1.5)


def test_box_behind_the_camera_gets_no_window():
    """The neck pedestal's case: a box straddling the camera plane, beside the view, is
    clipped at the near plane instead of covering the whole image."""
    K = np.array([[300.0, 0.0, 320.0], [0.0, 300.0, 180.0], [0.0, 0.0, 1.0]])
    corners = sim_scene._CUBE * np.array([0.06, 0.06, 0.1])
    assert sim_scene._window(make_T(p=[0.3, 0.2, 0.0]), corners, K, (360, 640)) is None
    assert sim_scene._window(make_T(p=[0.0, 0.0, 0.0]), corners, K, (360, 640)) == (0, 360, 0, 640)


def test_renders_from_two_threads_at_once_match():
    rig, scene, poses = _task_scene("book")
    c = rig.camera
    expected = [scene.render(T, c.K(), c.width_px, c.height_px) for T in poses]
    got = {}

    def run(i):
        got[i] = [scene.render(T, c.K(), c.width_px, c.height_px) for T in poses * 3]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        for k, (rgb, depth) in enumerate(got[i]):
            np.testing.assert_array_equal(rgb, expected[k % 2][0])
            np.testing.assert_array_equal(depth, expected[k % 2][1])


# ------------------------------------------------------------------ reference implementation
# The renderer before its speed-up, verbatim but for names: dense float32 slab test per axis
# on each primitive's window (the whole image for one straddling the camera plane), float
# selects for the entry face, textures evaluated per pixel, interleaved RGB.

def _reference_render(scene, T_world_cam, K, width, height, depth_min_m=0.0, depth_max_m=np.inf):
    u = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    v = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    T_cam_world = inv_T(T_world_cam)
    t_best = np.full((height, width), np.inf, dtype=np.float32)
    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[:] = BACKGROUND_RGB
    for b in [*scene.boxes, scene.obj]:
        _ref_box(b, T_cam_world, K, u, v, t_best, rgb)
    for s in scene.spheres:
        _ref_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb)
    t_best[~np.isfinite(t_best) | (t_best < depth_min_m) | (t_best > depth_max_m)] = 0.0
    np.clip(rgb, 0.0, 1.0, out=rgb)
    rgb *= 255.0
    rgb += 0.5
    return rgb.astype(np.uint8), t_best


def _ref_box(b, T_cam_world, K, u, v, t_best, rgb) -> None:
    half = (0.5 * b.size_m).astype(np.float32)
    T_cam_box = T_cam_world @ b.T_world_box
    win = _ref_window(T_cam_box, _REF_CUBE * half, K, t_best.shape)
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
    gain = (_ref_texture(b.texture, p_b) * shade)[..., None]
    np.copyto(t_best[sl], t_in, where=hit)
    np.copyto(rgb[sl], gain * b.colour_rgb.astype(np.float32), where=hit[..., None])


def _ref_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb) -> None:
    c = T_cam_world[:3, :3] @ s.centre_world_m + T_cam_world[:3, 3]
    T_cam_s = np.eye(4)
    T_cam_s[:3, 3] = c
    win = _ref_window(T_cam_s, _REF_CUBE * s.radius_m, K, t_best.shape)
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
    shade = AMBIENT + (1.0 - AMBIENT) * np.clip((n_cam @ T_world_cam[:3, :3].T) @ LIGHT_DIR_WORLD, 0.0, 1.0)
    rgb[sl][hit] = s.colour_rgb * (0.75 + 0.25 * shade)[:, None]


_REF_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _ref_window(T_cam_prim, corners, K, shape):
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


_REF_NOISE = np.random.default_rng(20240611).random((256 * 256,), dtype=np.float32)


def _ref_texture(kind, p_b):
    if kind == "plain":
        return 1.0
    i, j, k = (np.floor(x * np.float32(1.0 / 0.003)).astype(np.int32) for x in p_b)
    fine = _REF_NOISE.take(((i + 7919 * k) & 255) << 8 | ((j + 104729 * k) & 255))
    if kind == "fine":
        return 0.9 + 0.2 * fine
    c5, c14 = (_ref_checker(p_b[0], p_b[1], cells_per_m) for cells_per_m in (20.0, 7.0))
    return 0.65 + 0.12 * c5 + 0.06 * c14 + 0.3 * fine


def _ref_checker(x, y, cells_per_m):
    s = np.float32(cells_per_m)
    return ((np.floor(x * s).astype(np.int32) + np.floor(y * s).astype(np.int32)) & 1).astype(np.float32)
