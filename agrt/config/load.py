"""YAML -> pydantic with errors that name the file, the key, the bad value and what is allowed."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from agrt.errors import ConfigError
from agrt.geometry import is_rigid, xyz_rpy_to_T

REPO_ROOT = Path(__file__).resolve().parents[2]
M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base of every config model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class Pose(StrictModel):
    """A fixed transform given as translation (m) and URDF rpy (rad)."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("xyz_m", "rpy_rad")
    @classmethod
    def _finite(cls, v):
        if not all(np.isfinite(x) for x in v):
            raise ValueError(f"must be finite numbers, got {v}")
        return v

    def T(self) -> np.ndarray:
        T = xyz_rpy_to_T(self.xyz_m, self.rpy_rad)
        if not is_rigid(T):  # cannot happen for finite inputs; kept as a guard for callers
            raise ConfigError(f"pose {self} is not a rigid transform")
        return T


def format_validation_error(header: str, err: ValidationError) -> str:
    """``header (n problem(s))`` then one line per problem: the key, what is wrong, the value
    given. Shared by config files, policy metadata and stereo-model metadata."""
    lines = [f"{header} ({err.error_count()} problem(s))"]
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        if e["type"] == "missing":
            lines.append(f"  - key '{key}': required key is missing")
            continue
        msg = "unknown key (not allowed here; check spelling)" if e["type"] == "extra_forbidden" else e["msg"]
        value_s = repr(e.get("input"))
        if len(value_s) > 80:
            value_s = value_s[:77] + "..."
        lines.append(f"  - key '{key}': {msg}; got {value_s}")
    return "\n".join(lines)


def load_yaml_model(path: str | Path, model: type[M]) -> M:
    """Load ``path`` as YAML into ``model``; any problem is a ConfigError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    try:
        obj = model.model_validate(data, context={"config_dir": path.parent})
    except ValidationError as e:
        raise ConfigError(format_validation_error(f"{path}: invalid configuration", e)) from None
    if hasattr(obj, "_source"):
        obj._source = path
    return obj


def resolve_path(base_dir: Path, p: str | Path) -> Path:
    """Resolve a path from a config file: absolute, relative to the file, or to the repo root."""
    p = Path(p)
    if p.is_absolute():
        return p
    for cand in (base_dir / p, REPO_ROOT / p):
        if cand.exists():
            return cand.resolve()
    return (base_dir / p).resolve()
