"""Build the shared parts of a rig once: arm kinematics per role and the collision scene."""

from __future__ import annotations

from agrt.config import load_robot
from agrt.config.rig import RigConfig


def build_arms(rig: RigConfig) -> dict:
    """Role -> ArmKinematics placed at the rig's base transforms (``manip``, ``neck``)."""
    from agrt.robot.kinematics import ArmKinematics

    return {role: ArmKinematics(load_robot(p.robot), p.T_world_base.T()) for role, p in rig.arms.items()}


def build_scene(rig: RigConfig, kin: dict, padding_m: float | None = None):
    """Both arms, the table and the rig's static obstacles. Arm bases stand on the table or
    a pedestal, so each base link is excused from those static boxes."""
    from agrt.robot.collision import CollisionScene

    static = [(b.name, b.pose.T(), tuple(b.size_m)) for b in [rig.table, *rig.obstacles]]
    ignore = {role: [k.config.base_link] for role, k in kin.items()}
    pad = rig.planner.collision_padding_m if padding_m is None else padding_m
    return CollisionScene(kin, static, ignore_static=ignore, padding_m=pad)
