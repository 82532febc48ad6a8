"""Typed configuration: robots (configs/robots), rigs (configs/rigs)."""

from agrt.config.load import REPO_ROOT, load_yaml_model
from agrt.config.robot import JointLimits, RobotConfig, load_robot
from agrt.config.rig import RigConfig, load_rig

__all__ = [
    "REPO_ROOT",
    "load_yaml_model",
    "JointLimits",
    "RobotConfig",
    "load_robot",
    "RigConfig",
    "load_rig",
]
