"""The run's report: ``hil_report.json`` (scenarios, numbers, thresholds, environment) and the
compact table printed at the end."""

from __future__ import annotations

import json
import math
import os
import platform
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agrt import __version__
from agrt.bus.messages import DriverInfo
from agrt.hil.result import ScenarioResult

REPORT_VERSION = 1


def environment() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    import cv2

    def ver(pkg: str) -> str:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return "not installed"

    return {"agrt": __version__, "python": sys.version.split()[0], "platform": platform.platform(),
            "host": socket.gethostname(), "cpu_count": os.cpu_count(), "numpy": np.__version__,
            "eclipse-zenoh": ver("eclipse-zenoh"), "opencv": cv2.__version__, "ruckig": ver("ruckig"),
            "argv": sys.argv}


def info_json(info: DriverInfo | None) -> dict[str, Any] | None:
    if info is None:
        return None
    return {"arm": info.arm, "robot": info.robot, "driver_kind": info.driver_kind, "joint_names": info.joint_names,
            "native_rate_hz": info.native_rate_hz, "setpoint_timeout_s": info.setpoint_timeout_s,
            "q_min_rad": info.q_min_rad.tolist(), "q_max_rad": info.q_max_rad.tolist(),
            "v_max_rad_s": info.v_max_rad_s.tolist(), "a_max_rad_s2": info.a_max_rad_s2.tolist(),
            "has_gripper": info.has_gripper}


def _clean(x: Any) -> Any:
    """JSON-safe: numpy scalars/arrays to Python, non-finite floats to None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_report(path: Path, header: dict[str, Any], results: list[ScenarioResult]) -> dict[str, Any]:
    doc = {"version": REPORT_VERSION, **header, "passed": all(r.passed for r in results),
           "scenarios": [r.to_json() for r in results], "environment": environment()}
    doc = _clean(doc)
    path.write_text(json.dumps(doc, indent=2, allow_nan=False))
    return doc


def table(results: list[ScenarioResult]) -> str:
    """One line per scenario: status, duration and every check (failed ones marked '!')."""
    rows = [("scenario", "result", "time", "checks (measured op threshold)")]
    for r in results:
        shown = [c for c in r.checks if c.kind == "limit" or not c.ok]  # met expectations: counted only
        met = sum(c.ok for c in r.checks if c.kind == "expect")
        checks = "; ".join(("" if c.ok else "!") + c.text() for c in shown)
        checks += f"; {met} expectation(s) met" if met else ""
        if r.status in ("error", "skip") and r.notes:
            checks = r.notes[0][:160]
        rows.append((r.name, r.status.upper(), f"{(r.t_end_ns - r.t_start_ns) / 1e9:.1f}s", checks))
    w = [max(len(row[i]) for row in rows) for i in range(3)]
    return "\n".join(f"{a:<{w[0]}}  {b:<{w[1]}}  {c:>{w[2]}}  {d}" for a, b, c, d in rows)
