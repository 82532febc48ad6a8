"""Reference task policies on clouds rendered by the simulator (ground-truth depth, no stereo):
the head searches while the target is hidden, stops once it is seen, the fixed-head variant
never moves it, and the estimated target is where the scene put it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agrt.config import load_rig, load_robot
from agrt.geometry import exp_SO3, make_T
from agrt.policy.loader import load_policy
from agrt.robot.kinematics import ArmKinematics
from agrt.tasks.reference_policy import TaskPolicy, save_task_policy
from agrt.tasks.scene import episode_rig, sample_scene
from agrt.tasks.spec import load_task
from drivers.sim_scene import SimScene


def _setup(name: str, seed: int):
    task = load_task(name)
    sc = sample_scene(task, seed)
    rig = episode_rig(load_rig(None, manipulator="ur5"), task, sc)
    scene = SimScene.from_rig(rig)
    T_obj = rig.task.T_world_obj_start.T().copy()
    T_obj[2, 3] += rig.task.pregrasp.lift_m  # carried, just lifted
    scene.set_object_pose(T_obj)
    neck = ArmKinematics(load_robot("yam"), rig.perception.T_world_base.T())
    T_cam0 = neck.fk(np.asarray(task.neck_home_rad)) @ rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    return task, sc, rig, scene, T_obj, T_cam0


def _cloud(rig, scene, T_world_cam, crop) -> torch.Tensor:
    c = rig.camera
    K = c.K()
    rgb, depth = scene.render(T_world_cam, K, c.width_px, c.height_px, c.depth_min_m, c.depth_max_m)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    p = p_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    keep = np.all((p > crop[0]) & (p < crop[1]), axis=1)
    pts = np.concatenate([p[keep], rgb[v, u][keep] / 255.0], 1)[::2]
    return torch.tensor(pts, dtype=torch.float32)[None]


def _orbit(task, T_cam0, angle_rad: float) -> np.ndarray:
    p = task.policy
    axis = np.asarray(p.orbit_axis_head) / np.linalg.norm(p.orbit_axis_head)
    R, c = exp_SO3(axis * angle_rad), np.array([0.0, 0.0, p.orbit_radius_m])
    lift = axis * p.orbit_lift_m_s * angle_rad / p.orbit_rate_rad_s
    return T_cam0 @ make_T(R, c - R @ c + lift)


def _crop(task):
    return np.asarray(task.policy.crop_min_m), np.asarray(task.policy.crop_max_m)


@pytest.mark.parametrize("name,seed", [("book", 4), ("bread", 1), ("pour", 2)])
def test_hidden_target_makes_the_head_search_and_the_fixed_variant_stay(name, seed):
    task, sc, rig, scene, T_obj, T_cam0 = _setup(name, seed)
    pts = _cloud(rig, scene, T_cam0, _crop(task))
    active, fixed = TaskPolicy(task, True), TaskPolicy(task, False)
    _, head, _ = active(pts)
    assert float(torch.linalg.vector_norm(head[0, -1, :3])) > 0.05  # the head moves to look
    obj_f, head_f, _ = fixed(pts)
    assert torch.allclose(head_f[0, :, :3], torch.zeros(20, 3)) and torch.allclose(head_f[0, :, 3:6], torch.tensor([1.0, 0, 0]))
    p0, seen = active.estimate_object(pts[0, :, :3], pts[0, :, 3:])
    # the carried object is found (its top face, partly seen, biases xy by a few cm; the path
    # starts there, while the target estimate sets where it ends)
    assert bool(seen) and abs(float(p0[2]) - T_obj[2, 3]) < 0.005 and np.linalg.norm(p0.numpy()[:2] - T_obj[:2, 3]) < 0.03
    _, t_seen, _ = active.estimate_target(pts[0, :, :3], pts[0, :, 3:], p0)
    assert not bool(t_seen)  # the start view hides the target (that is the task)


@pytest.mark.parametrize("name,seed,angle", [("book", 0, 0.6), ("bread", 1, 0.5), ("pour", 2, 0.4)])
def test_revealed_target_is_located_and_the_head_stops(name, seed, angle):
    task, sc, rig, scene, T_obj, T_cam0 = _setup(name, seed)
    pts = _cloud(rig, scene, _orbit(task, T_cam0, angle), _crop(task))
    pol = TaskPolicy(task, True)
    xyz, rgb = pts[0, :, :3], pts[0, :, 3:]
    p0, _ = pol.estimate_object(xyz, rgb)
    F, seen, whole = pol.estimate_target(xyz, rgb, p0)
    assert bool(seen)
    assert np.linalg.norm(F.numpy()[:2] - sc.T_world_target[:2, 3]) < 0.012, (F, sc.T_world_target[:3, 3])
    for _ in range(task.policy.reveal_views - 1):  # seen, not yet often enough: still searching
        _, head, _ = pol(pts)
        assert not torch.allclose(head[0, :, :3], torch.zeros(20, 3), atol=1e-6)
    obj, head, term = pol(pts)
    assert torch.allclose(head[0, :, :3], torch.zeros(20, 3), atol=1e-6)  # found: the head holds
    assert float(term) < 0.5  # far from done
    # the object heads for the target: its last step is nearer to it than its first
    d0 = np.linalg.norm(obj[0, 0, :3].numpy() - sc.T_world_target[:3, 3])
    d1 = np.linalg.norm(obj[0, -1, :3].numpy() - sc.T_world_target[:3, 3])
    assert d1 < d0


def test_memory_keeps_the_last_clear_view_while_the_object_hides_the_target():
    task, sc, rig, scene, T_obj, T_cam0 = _setup("book", 0)
    pol = TaskPolicy(task, True)
    pol(_cloud(rig, scene, _orbit(task, T_cam0, 0.6), _crop(task)))  # clear view: remembered
    assert bool(pol.has_mem)
    remembered = pol.mem_target.clone()
    T_in = sc.T_world_target.copy()
    T_in[2, 3] += 0.05  # the book half inserted, covering the patch
    scene.set_object_pose(T_in)
    obj, _, _ = pol(_cloud(rig, scene, _orbit(task, T_cam0, 0.6), _crop(task)))
    assert torch.allclose(pol.mem_target, remembered)
    assert np.linalg.norm(obj[0, -1, :2].numpy() - remembered[:2].numpy()) < 1e-5  # straight down onto it


def test_exported_task_policy_loads_and_predicts(tmp_path):
    task, sc, rig, scene, T_obj, T_cam0 = _setup("pour", 2)
    path = tmp_path / "pour.pt"
    meta = save_task_policy(task, path, active_vision=False)
    pol = load_policy(str(path), device="cpu")
    assert pol.metadata.name == meta.name == "reference-pour-fixed-head"
    out = pol.predict(np.ascontiguousarray(_cloud(rig, scene, T_cam0, _crop(task))[0].numpy()[::3]))
    assert out.obj_pose9.shape == (20, 9) and np.allclose(out.head_pose9[:, :3], 0.0)


def test_pour_tilts_along_the_last_segment_only():
    task = load_task("pour")
    pol = TaskPolicy(task, True)
    F = torch.tensor([0.57, -0.04, 0.24])
    far = pol.orientations(torch.tensor([[0.3, 0.1, 0.32]]), F)
    at = pol.orientations(F[None], F)
    assert torch.allclose(far, torch.tensor([[1.0, 0, 0, 0, 1, 0]]))
    assert abs(float(torch.atan2(at[0, 5], at[0, 4])) - task.policy.tilt_rad) < 1e-6


@pytest.mark.parametrize("name", ["bread", "pour"])
def test_once_at_the_safe_height_the_object_never_goes_back_to_the_approach_point(name):
    """Low height readings after the lift (the gripper hides the object's top) must not send the
    object back to A: that swung it between A and L until the episode timed out (Rizon 4)."""
    task = load_task(name)
    pol = TaskPolicy(task, True)
    A, F = pol.approach.clone(), pol.nominal.clone()
    low = torch.tensor([float(A[0]) + 0.05, float(A[1]) - 0.05, pol.safe_z - 0.03])
    _, wps = pol.phase_start(low, F)
    assert torch.allclose(wps[0], A)  # low and never safe yet: via A
    pol.phase_start(A + torch.tensor([0.0, 0.0, 0.01]), F)  # at A
    _, wps = pol.phase_start(low, F)
    assert not torch.allclose(wps[0], A) and abs(float(wps[0][2] - (F[2] + pol.align_dz))) < 1e-6  # via L


@pytest.mark.parametrize("seed", [0, 8])
def test_book_carried_over_the_shelf_is_located_by_its_near_edge(seed):
    """The head sees the carried book's top obliquely from the shelf's front: the median of its
    top-face points lies 2-7 cm short of the centre (the near part is dense, the far part
    sparse), which sent the book back each chunk; the near edge + half its length is exact."""
    task, sc, rig, scene, T_obj, T_cam0 = _setup("book", seed)
    T = np.eye(4)
    T[:3, 3] = sc.T_world_target[:3, 3] + np.array([-0.08, -0.05, task.policy.align_dz_m])  # in transit
    scene.set_object_pose(T)
    median_task = task.model_copy(update={"policy": task.policy.model_copy(update={"object_edge": (0, 0)})})
    for angle in (0.3, 0.9):
        pts = _cloud(rig, scene, _orbit(task, T_cam0, angle), _crop(task))
        p_edge, seen = TaskPolicy(task, True).estimate_object(pts[0, :, :3], pts[0, :, 3:])
        p_median, _ = TaskPolicy(median_task, True).estimate_object(pts[0, :, :3], pts[0, :, 3:])
        assert bool(seen) and abs(float(p_edge[0]) - T[0, 3]) < 0.003, (angle, p_edge, T[:3, 3])
        assert float(p_median[0]) - T[0, 3] < -0.02  # what the median gave
        assert float(p_edge[1]) == float(p_median[1])  # y still from the median


def test_object_edge_accepts_only_signs():
    from pydantic import ValidationError

    from agrt.tasks.spec import PolicySpec

    spec = load_task("book").policy.model_dump()
    with pytest.raises(ValidationError, match="object_edge entries must be -1, 0 or 1"):
        PolicySpec.model_validate({**spec, "object_edge": (2, 0)})


def test_book_transit_holds_the_align_height_over_the_shelf_until_near_the_slot():
    """An object estimate 8 mm low over the shelf's books (the camera sees the book's top
    obliquely) must not lower the path: restarting each chunk from it sank the book to within
    the planner's padding of book_1, which then rejected every chunk at step 0 (CI, seed 101).
    Near the slot the path starts where the object is (it descends there)."""
    task = load_task("book")
    pol = TaskPolicy(task, True)
    F = pol.nominal.clone()
    L_z = float(F[2]) + pol.align_dz
    pol.phase_start(pol.approach.clone(), F)  # at A: safe from now on
    over_books = torch.tensor([float(F[0]) - 0.2, float(F[1]) - 0.1, L_z - 0.008])
    start, wps = pol.phase_start(over_books, F)
    assert abs(float(start[2]) - L_z) < 1e-6 and torch.allclose(start[:2], over_books[:2])
    assert float(pol.sample(start, wps)[:, 2].min()) >= L_z - 1e-6  # no step below L on the way
    above_slot = torch.tensor([float(F[0]), float(F[1]) + 0.03, L_z - 0.05])  # outside descend_box in y
    start, _ = pol.phase_start(above_slot, F)
    assert torch.allclose(start, above_slot)  # near F: not lifted back up
    pol_free = TaskPolicy(load_task("bread"), True)  # tasks without the flag keep the old start
    A = pol_free.approach.clone()
    pol_free.phase_start(A, pol_free.nominal)
    low = A - torch.tensor([0.0, 0.0, 0.03])
    assert torch.allclose(pol_free.phase_start(low, pol_free.nominal)[0], low)


def test_warm_up_leaves_no_episode_state_behind(tmp_path):
    """The loader's warm-up runs the policy on a synthetic cloud; its buffers (episode memory)
    are restored, so the first real chunk still lifts the bread via A (the warm-up's high
    points had marked it 'already safe': the chunk cut straight into the toaster)."""
    task, sc, rig, scene, T_obj, T_cam0 = _setup("bread", 1)
    path = tmp_path / "bread.pt"
    save_task_policy(task, path, active_vision=True)
    pol = load_policy(str(path), device="cpu")
    out = pol.predict(np.ascontiguousarray(_cloud(rig, scene, T_cam0, _crop(task))[0].numpy()[::3]))
    A = np.asarray(task.policy.approach_m)
    assert np.min(np.linalg.norm(out.obj_pose9[:, :3] - A, axis=1)) < 0.01


@pytest.mark.parametrize("seed", [104, 109])
def test_a_sliver_of_the_slot_keeps_the_head_searching_until_the_whole_patch_is_seen(seed):
    """Slot 1 shows a sliver of its patch past the shelf's side wall in the start view: its
    centre from that sliver is 1.5 cm off (the book then hits its neighbour). The head must
    search on and remember only a whole view."""
    task, sc, rig, scene, T_obj, T_cam0 = _setup("book", seed)
    assert sc.summary()["target_index"] == 1
    pol = TaskPolicy(task, True)
    _, head, _ = pol(_cloud(rig, scene, T_cam0, _crop(task)))
    assert float(torch.linalg.vector_norm(head[0, -1, :3])) > 0.05 and not bool(pol.has_mem)
    _, head, _ = pol(_cloud(rig, scene, _orbit(task, T_cam0, 0.2), _crop(task)))
    assert torch.allclose(head[0, :, :3], torch.zeros(20, 3), atol=1e-6) and bool(pol.has_mem)
    # the policy aims short of the slot's depth (world +x) by its stand-off from the patch
    patch = next(p for p in task.fixture.parts if p.name == "patch_1")
    standoff_x_m = (patch.xyz_m[1] - task.targets[1].xyz_m[1]) + task.policy.target_from_points_m[0]
    assert 0.0 < -standoff_x_m < 0.006
    expected = sc.T_world_target[:2, 3] + np.array([standoff_x_m, 0.0])
    assert np.linalg.norm(pol.mem_target.numpy()[:2] - expected) < 0.005
