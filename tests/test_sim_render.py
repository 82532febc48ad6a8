"""The ray-cast renderer (drivers/sim_scene.py) draws the same pictures, bit for bit, as the
straightforward implementation it replaced (kept in tools/bench_render.py as the benchmark's
baseline, ``_baseline_render``): task scenes from the neck camera, random
viewpoints around the table (boxes beside, behind and straddling the camera, boxes leaving
the image), and renders from two threads at once (scratch buffers are per thread)."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from agrt.config import load_rig, load_robot
from agrt.config.load import REPO_ROOT
from agrt.geometry import make_T
from agrt.robot.kinematics import ArmKinematics
from agrt.tasks.scene import episode_rig, sample_scene
from agrt.tasks.spec import load_task
from drivers import sim_scene
from drivers.sim_scene import SimScene

sys.path.insert(0, str(REPO_ROOT / "tools"))
from bench_render import _baseline_render as _reference_render  # noqa: E402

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
