"""One seeded episode of a task: fixture and target poses, the scene's boxes, and the rig file
the normal runtime path runs with (the task's boxes become rig obstacles, so the simulator
renders them and the planner checks the arms and the carried object against them)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from agrt.config import load_rig
from agrt.config.rig import BoxObstacle, RigConfig, TaskConfig
from agrt.errors import ConfigError
from agrt.geometry import make_T, matrix_to_rpy, rot_z
from agrt.tasks.spec import TaskSpec


SIM_FRAME_AGE_S = 1.5


@dataclass
class EpisodeScene:
    task: str
    seed: int
    T_world_fixture: np.ndarray  # (4, 4)
    target_index: int
    T_world_target: np.ndarray  # (4, 4) where the object's centre must go
    boxes: list[BoxObstacle]  # world frame

    def summary(self) -> dict:
        return {"task": self.task, "seed": self.seed, "target_index": self.target_index,
                "fixture_xyz_m": self.T_world_fixture[:3, 3].round(4).tolist(),
                "target_xyz_m": self.T_world_target[:3, 3].round(4).tolist()}


def _pose_dict(T: np.ndarray) -> dict:
    return {"xyz_m": [float(v) for v in T[:3, 3]], "rpy_rad": [float(v) for v in matrix_to_rpy(T[:3, :3])]}


def sample_scene(task: TaskSpec, seed: int) -> EpisodeScene:
    """Fixture offset, target choice and jitter drawn from ``seed`` (same seed, same scene)."""
    rng = np.random.default_rng(seed)
    fr, tr = task.fixture.random, task.target_random
    T_fix = task.fixture.pose.T().copy()
    T_fix[:2, 3] += rng.uniform(-1, 1, 2) * (fr.x_m, fr.y_m)
    idx = int(rng.integers(len(task.targets)))
    T_fix_target = task.targets[idx].T().copy()
    T_fix_target[:2, 3] += rng.uniform(-1, 1, 2) * (tr.x_m, tr.y_m)
    T_world_target = T_fix @ T_fix_target
    boxes = []
    for p in task.fixture.parts:
        if p.absent_at_target is not None and p.absent_at_target == idx:
            continue
        T_frame = T_fix if p.frame == "fixture" else T_world_target
        T_part = T_frame @ make_T(rot_z(p.yaw_rad), np.asarray(p.xyz_m, float))
        boxes.append(BoxObstacle(name=p.name, pose=_pose_dict(T_part), size_m=p.size_m, colour_rgb=p.colour_rgb))
    return EpisodeScene(task.name, seed, T_fix, idx, T_world_target, boxes)


def episode_rig(base: RigConfig, task: TaskSpec, scene: EpisodeScene) -> RigConfig:
    """The base rig with the task's boxes as obstacles and its object, grasp and time limit."""
    o = task.object
    tcfg = TaskConfig(name=o.name, object_size_m=o.size_m, object_colour_rgb=o.colour_rgb,
                      T_world_obj_start=o.start, T_obj_ee=o.T_obj_ee, pregrasp=o.pregrasp,
                      max_duration_s=task.max_duration_s, termination_debounce_steps=2,
                      neck_home_rad=task.neck_home_rad)
    # A task scene has 10-15 boxes: the simulated stereo pair takes up to ~0.5 s to render on
    # two shared cores, so a frame may be older than the 0.5 s a real camera is held to.
    camera = base.camera.model_copy(update={"max_frame_age_s": max(base.camera.max_frame_age_s, SIM_FRAME_AGE_S)})
    return base.model_copy(update={"obstacles": [*base.obstacles, *scene.boxes], "task": tcfg, "camera": camera,
                                   "name": f"{base.name}-{task.name}-{scene.seed}"})


def write_rig(rig: RigConfig, path: Path) -> Path:
    """Save ``rig`` as YAML that :func:`agrt.config.load_rig` reads back identically."""
    data = rig.model_dump(mode="json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    back = load_rig(path)
    if back.model_dump(mode="json") != data:  # a lossy dump would run another scene than reported
        raise ConfigError(f"{path}: rig does not round-trip through YAML")
    return path
