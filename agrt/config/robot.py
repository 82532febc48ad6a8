"""Robot description config: ``configs/robots/<name>.yaml``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from agrt.config.load import REPO_ROOT, Pose, StrictModel, load_yaml_model, resolve_path
from agrt.errors import ConfigError

ROBOTS_DIR = REPO_ROOT / "configs" / "robots"


class JointLimits(StrictModel):
    """Limits of one joint. Acceleration/jerk are agrt's conservative choices where vendors
    publish none (see the comment next to each value in the robot file)."""

    name: str
    position_rad: tuple[float, float]
    velocity_rad_s: float = Field(gt=0, le=20)
    acceleration_rad_s2: float = Field(gt=0, le=200)
    jerk_rad_s3: float = Field(gt=0, le=20000)

    @field_validator("position_rad")
    @classmethod
    def _ordered(cls, v):
        lo, hi = v
        if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
            raise ValueError(f"needs finite lower < upper, got [{lo}, {hi}]")
        if hi - lo > 4 * math.pi + 1e-9:
            raise ValueError(f"range {hi - lo:.3f} rad exceeds the allowed 4*pi")
        return v


class GripperConfig(StrictModel):
    """Gripper on the flange. Width in metres; ``kind: none`` for a bare flange (the neck)."""

    kind: str = "none"  # none | sim | robotiq_2f85 | flexiv | yam_linear
    open_width_m: float = Field(default=0.085, ge=0, le=0.3)
    max_speed_m_s: float = Field(default=0.15, gt=0, le=1.0)


class DriverConfig(StrictModel):
    """Which driver adapter serves this robot, and its own parameters (validated by the driver)."""

    kind: str  # a key of drivers.registry (sim, ur_rtde, flexiv, yam_can)
    params: dict[str, Any] = Field(default_factory=dict)


class CollisionConfig(StrictModel):
    """Link pairs that never need checking beyond adjacent links (e.g. by construction)."""

    ignore_pairs: list[tuple[str, str]] = Field(default_factory=list)
    padding_m: float = Field(default=0.01, ge=0, le=0.1)


class RobotConfig(StrictModel):
    """One arm. Joint order everywhere (bus, plans, logs) is the order of ``joints``."""

    name: str
    urdf: str
    base_link: str
    flange_link: str
    joints: list[JointLimits] = Field(min_length=1, max_length=12)
    home_rad: list[float]
    tcp: Pose = Field(default_factory=Pose)  # T_flange_ee
    gripper: GripperConfig = Field(default_factory=GripperConfig)
    driver: DriverConfig
    native_rate_hz: float = Field(gt=0, le=2000)
    collision: CollisionConfig = Field(default_factory=CollisionConfig)

    _source: Path | None = PrivateAttr(default=None)
    _config_dir: Path = PrivateAttr(default=ROBOTS_DIR)

    @model_validator(mode="after")
    def _home_within_limits(self, info: ValidationInfo):
        if len(self.home_rad) != len(self.joints):
            raise ValueError(
                f"home_rad has {len(self.home_rad)} values but there are {len(self.joints)} joints"
            )
        for j, q in zip(self.joints, self.home_rad):
            lo, hi = j.position_rad
            if not lo <= q <= hi:
                raise ValueError(f"home_rad for {j.name} = {q} is outside [{lo}, {hi}]")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joint names must be unique, got {names}")
        if info.context and "config_dir" in info.context:
            self._config_dir = Path(info.context["config_dir"])
        return self

    # Convenience arrays, joint order of ``joints``.
    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def q_min_rad(self) -> np.ndarray:
        return np.array([j.position_rad[0] for j in self.joints])

    @property
    def q_max_rad(self) -> np.ndarray:
        return np.array([j.position_rad[1] for j in self.joints])

    @property
    def v_max_rad_s(self) -> np.ndarray:
        return np.array([j.velocity_rad_s for j in self.joints])

    @property
    def a_max_rad_s2(self) -> np.ndarray:
        return np.array([j.acceleration_rad_s2 for j in self.joints])

    @property
    def j_max_rad_s3(self) -> np.ndarray:
        return np.array([j.jerk_rad_s3 for j in self.joints])

    @property
    def q_home_rad(self) -> np.ndarray:
        return np.array(self.home_rad, dtype=float)

    @property
    def T_flange_ee(self) -> np.ndarray:
        return self.tcp.T()

    @property
    def urdf_path(self) -> Path:
        return resolve_path(self._config_dir, self.urdf)


def load_robot(name_or_path: str | Path) -> RobotConfig:
    """Load a robot by name (``configs/robots/<name>.yaml``) or by path; checks the URDF exists."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = ROBOTS_DIR / f"{name_or_path}.yaml"
        if not p.is_file():
            known = sorted(x.stem for x in ROBOTS_DIR.glob("*.yaml"))
            raise ConfigError(f"unknown robot '{name_or_path}': no {p}; known robots: {known}")
    cfg = load_yaml_model(p, RobotConfig)
    if not cfg.urdf_path.is_file():
        raise ConfigError(f"{p}: key 'urdf': file not found: {cfg.urdf_path}")
    return cfg
