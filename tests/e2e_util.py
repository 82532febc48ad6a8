"""Helpers for end-to-end tests: a rig copy on free ports, policy files, process launching."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from agrt.config.load import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "tools"))


def rig_copy(tmp: Path, robot: str, base_port: int, rig_id: str, half_res: bool = False, **overrides) -> Path:
    """configs/rigs/<robot>_yam.yaml with its own bus ports (tests may run beside a demo).

    ``half_res``: the camera at 336x188 (same field of view), for experiments on slow machines.
    Off by default: the reference policy then sees too few object points (it falls back to the
    highest points and its chunks are rejected)."""
    d = yaml.safe_load((REPO_ROOT / "configs" / "rigs" / f"{robot}_yam.yaml").read_text())
    d["bus"].update(rig_id=rig_id, base_port=base_port)
    if half_res:
        cam = d["camera"]
        for k in ("width_px", "height_px"):
            cam[k] = cam[k] // 2
        for k in ("fx_px", "fy_px", "cx_px", "cy_px"):
            cam[k] = cam[k] / 2
    for path, value in overrides.items():
        node = d
        keys = path.split(".")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    p = tmp / f"{robot}_rig.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def policy_file(tmp: Path, variant: str = "book") -> Path:
    from build_reference_policy import build_reference_policy

    p = tmp / f"{variant}.pt"
    if not p.exists():
        build_reference_policy(p, variant)
    return p


def agrt(*args: str, timeout_s: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agrt.cli", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=REPO_ROOT)
