"""Task definitions for the simulated task suite (``configs/tasks/<name>.yaml``).

A task is a *fixture* (shelf, toaster, cabinet + screen) made of boxes given in the fixture
frame, placed in ``world`` at ``fixture.pose`` plus a seeded random offset; one *target* (the
pose the carried object must reach, in the fixture frame: an empty slot, a toaster slot, the
point above a cup), drawn from ``targets`` and jittered; parts that move with the target
(the cup) or vanish at the chosen target (the book that is not on the shelf); the carried
object with its fixed grasp; the three stages of the paper (Table I) as regions around the
target; and the reference policy's parameters. Units are metres and radians; ``world`` is the
rig's table frame (z up, table top at z = -0.02 m).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from agrt.config.load import REPO_ROOT, Pose, StrictModel, load_yaml_model
from agrt.config.rig import PregraspConfig
from agrt.errors import ConfigError

TASKS_DIR = REPO_ROOT / "configs" / "tasks"
Vec3 = tuple[float, float, float]


class PartSpec(StrictModel):
    """One box of the scene, in the fixture frame (or the target frame: ``frame: target``)."""

    name: str
    xyz_m: Vec3
    size_m: Vec3
    colour_rgb: Vec3 = (0.6, 0.6, 0.6)
    yaw_rad: float = 0.0
    frame: Literal["fixture", "target"] = "fixture"
    absent_at_target: int | None = None  # part left out when this target index is chosen


class RandomRange(StrictModel):
    """Uniform offsets +-x_m, +-y_m (world axes)."""

    x_m: float = Field(default=0.0, ge=0, le=0.3)
    y_m: float = Field(default=0.0, ge=0, le=0.3)


class FixtureSpec(StrictModel):
    pose: Pose  # nominal T_world_fixture
    random: RandomRange = Field(default_factory=RandomRange)
    parts: list[PartSpec]


class ObjectSpec(StrictModel):
    """The carried object: a box standing on the table at ``start`` (world), grasped on top."""

    name: str
    size_m: Vec3
    colour_rgb: Vec3
    start: Pose  # T_world_obj at the start (box centre)
    T_obj_ee: Pose  # grasp transform
    pregrasp: PregraspConfig = Field(default_factory=PregraspConfig)
    spout_obj_m: Vec3 | None = None  # pour: the point the liquid leaves from, object frame


class StageSpec(StrictModel):
    """Stage ``k`` of Table I is reached when the object (its centre, or the spout for
    ``point: spout``) comes within ``radius_m`` (xy) / ``dz_m`` (z) of ``offset_m`` from the
    target, with the object tilted at least ``min_tilt_rad``; ``final`` stages must hold at the
    end of the episode and, with ``no_contact``, without any contact of the carried object."""

    name: str
    offset_m: Vec3 = (0.0, 0.0, 0.0)  # world axes, from the target position
    radius_m: float = Field(gt=0, le=1.0)
    dz_m: float = Field(default=1.0, gt=0, le=2.0)
    point: Literal["centre", "spout"] = "centre"
    min_tilt_rad: float = Field(default=0.0, ge=0, le=3.2)
    beyond_x_m: float | None = None  # also require the object centre's world x > this: past a screen
    final: bool = False
    no_contact: bool = False


class PolicySpec(StrictModel):
    """Parameters of the reference policy (agrt.tasks.reference_policy)."""

    target_colour_rgb: Vec3  # what only the revealed target shows (slot lining, cup)
    target_z_band_m: tuple[float, float]  # world z range of target points
    target_min_points: int = Field(default=25, ge=1)
    target_from_points_m: Vec3 = (0.0, 0.0, 0.0)  # target = (mean x, mean y, z0) + this; z0 below
    target_width_m: float = Field(default=0.0, ge=0, le=0.5)  # y extent of the target patch (0: unknown)
    target_top_m: float = Field(default=0.0, ge=0, le=0.1)  # > 0: xy from the points this close to the top
    target_x_quantile: float = Field(default=0.5, ge=0, le=1)  # of the target points' x (0.5: median)
    target_z_m: float  # world z of the target object centre
    nominal_target_m: Vec3  # the prior (used while the target is unseen)
    approach_m: Vec3  # stage-1 waypoint (world), reached before the target is needed
    align_dz_m: float  # align waypoint = target + (0, 0, align_dz_m)
    safe_z_m: float | None = None  # object centre above this: moves over the fixture are safe (None: L - 2 cm)
    tilt_rad: float = 0.0  # rotation about the object x axis along the last segment (pour)
    speed_m_s: float = Field(default=0.08, gt=0, le=0.5)
    tol_m: float = Field(default=0.012, gt=0, le=0.1)
    # below L within (|dx|, |dy|) of F: only descend (loose along a slot's depth, tight across it)
    descend_box_m: tuple[float, float] = (0.025, 0.025)
    # Once at the safe height and away from F (outside 2 x descend_box), move at no lower than
    # L: the object estimate reads up to ~1 cm low, and a path restarted from it each chunk
    # sinks towards what it passes over (the shelf's books)
    hold_align_height: bool = False
    # Per world axis (x, y) of the carried object's centre: 0 = the median of its top-face
    # points; -1 / +1 = its low / high edge there (5th / 95th percentile) + / - half the object's
    # size. For an object carried upright without yaw that the camera sees from that side: the
    # near edge is sharp, while the far part of the top is sparse and smeared by stereo (the
    # book seen from the shelf's front: median 6-7 cm short, near edge within 3 mm).
    object_edge: tuple[int, int] = (0, 0)

    @field_validator("object_edge")
    @classmethod
    def _edge_sign(cls, v):
        if any(e not in (-1, 0, 1) for e in v):
            raise ValueError(f"object_edge entries must be -1, 0 or 1, got {v}")
        return v
    # Head search: orbit about an axis through a point radius_m ahead of the camera (head
    # frame), at rate_rad_s, while the target is unseen.
    orbit_axis_head: Vec3 = (0.0, 1.0, 0.0)
    orbit_radius_m: float = Field(default=0.4, gt=0, le=2.0)
    orbit_rate_rad_s: float = Field(default=0.5, gt=0, le=3.0)
    orbit_lift_m_s: float = Field(default=0.0, ge=-0.3, le=0.3)  # translation along the axis, m/s
    # The head goes on searching until the target was seen in this many observations: a view
    # that just grazes the target can leave the carried object's top outside the image.
    reveal_views: int = Field(default=1, ge=1, le=50)
    crop_min_m: Vec3 = (-0.2, -0.4, -0.01)
    crop_max_m: Vec3 = (0.7, 0.5, 0.6)


class TaskSpec(StrictModel):
    name: str
    description: str
    fixture: FixtureSpec
    targets: list[Pose] = Field(min_length=1)  # target object poses, fixture frame
    target_random: RandomRange = Field(default_factory=RandomRange)
    object: ObjectSpec
    stages: list[StageSpec] = Field(min_length=3, max_length=3)
    policy: PolicySpec
    max_duration_s: float = Field(default=45.0, gt=0, le=600)
    neck_home_rad: list[float] | None = None  # the head's start pose (default: the YAM's home)


def load_task(name_or_path: str | Path) -> TaskSpec:
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = TASKS_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        known = sorted(x.stem for x in TASKS_DIR.glob("*.yaml"))
        raise ConfigError(f"task file not found: {p}; known tasks: {known}")
    return load_yaml_model(p, TaskSpec)
