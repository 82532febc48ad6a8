"""Simulator logs: a JSONL writer that flushes every 0.2 s, and readers/checks for tests.

Arm log (``python -m drivers.sim_arm --log X``), one JSON object per line:

- ``{"type": "header", "arm", "robot", "driver_kind", "joint_names", "period_s", "q_min_rad",
  "q_max_rad", "v_max_rad_s", "a_max_rad_s2", "t0_ns"}``
- ``{"type": "cmd", "t_ns", "tick", "seq", "plan_id", "src", "t_sp_ns", "q_cmd", "dq_cmd",
  "ddq_cmd", "gripper_cmd", "t_meas_ns", "q_meas", "dq_meas", "gripper_meas", "mode",
  "clamped"}``: one per applied command. ``t_ns`` is the tick's scheduled time (bus time
  base), ``tick`` its index on the loop's grid (``t = tick * period_s`` is the schedule),
  ``src`` is ``setpoint|ramp|hold``, ``seq`` -1 for commands the driver generated,
  ``t_sp_ns`` the sampled setpoint's ``t_ns`` (0 if none; ``t_ns - t_sp_ns`` is how far it
  was extrapolated); ``*_meas`` were measured at ``t_meas_ns`` at the start of that tick;
  ``gripper_*`` null = none.
- ``{"type": "event", "t_ns", "text"}``: rejections, clamps, faults, mode changes, control.
- ``{"type": "summary", ...}``: counters and loop timing, written on a clean exit.

A crash loses at most the last 0.2 s; a truncated last line is skipped by the reader.
"""

from __future__ import annotations

import json
import threading
from agrt import timing
from pathlib import Path
from typing import Any

import numpy as np

from agrt.config.robot import RobotConfig
from agrt.errors import DriverError

FLUSH_S = 0.2


class JsonlWriter:
    """Append JSON lines; flushes at least every ``flush_s`` while written to. Thread-safe."""

    def __init__(self, path: str | Path, flush_s: float = FLUSH_S):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", buffering=1 << 16)
        self._flush_s = flush_s
        self._t_flush = timing.wall_monotonic_s()
        self._lock = threading.Lock()

    def write(self, obj: dict[str, Any]) -> None:
        line = json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n"
        with self._lock:
            if self._f.closed:
                return
            self._f.write(line)
            self._maybe_flush()

    def maybe_flush(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._maybe_flush()

    def _maybe_flush(self) -> None:
        t = timing.wall_monotonic_s()
        if t - self._t_flush >= self._flush_s:
            self._f.flush()
            self._t_flush = t

    def flush(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """All complete lines of a JSONL file; a truncated final line is ignored."""
    p = Path(path)
    if not p.is_file():
        raise DriverError(f"log file not found: {p}")
    out = []
    lines = p.read_text().splitlines()
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i != len(lines) - 1:
                raise DriverError(f"{p}: line {i + 1} is not valid JSON") from None
    return out


def _col(rows, key, dtype=float, none=np.nan) -> np.ndarray:
    return np.array([none if r[key] is None else r[key] for r in rows], dtype=dtype)


def load_sim_log(path: str | Path) -> dict[str, Any]:
    """Arm log -> ``{"header": dict, "events": [(t_ns, text)], "summary": dict | None,
    "t_ns"/"tick"/"seq"/"plan_id"/"t_sp_ns"/"t_meas_ns": (N,) int64, "q_cmd"/"dq_cmd"/"ddq_cmd"/
    "q_meas"/"dq_meas": (N, n), "gripper_cmd"/"gripper_meas": (N,) NaN = none,
    "src"/"mode": (N,) str, "clamped": (N,) bool}``."""
    rows = read_jsonl(path)
    header = next((r for r in rows if r.get("type") == "header"), None)
    if header is None:
        raise DriverError(f"{path}: no header line; not an agrt sim arm log")
    cmds = [r for r in rows if r.get("type") == "cmd"]
    n = len(header["joint_names"])
    out: dict[str, Any] = {
        "header": header,
        "events": [(r["t_ns"], r["text"]) for r in rows if r.get("type") == "event"],
        "summary": next((r for r in rows if r.get("type") == "summary"), None),
    }
    for k in ("t_ns", "tick", "seq", "plan_id", "t_sp_ns", "t_meas_ns"):
        out[k] = np.array([r[k] for r in cmds], dtype=np.int64)
    for k in ("q_cmd", "dq_cmd", "ddq_cmd", "q_meas", "dq_meas"):
        out[k] = np.array([r[k] for r in cmds], dtype=float).reshape(len(cmds), n)
    for k in ("gripper_cmd", "gripper_meas"):
        out[k] = _col(cmds, k)
    out["src"] = np.array([r["src"] for r in cmds], dtype=str)
    out["mode"] = np.array([r["mode"] for r in cmds], dtype=str)
    out["clamped"] = np.array([r["clamped"] for r in cmds], dtype=bool)
    return out


def _worst(kind: str, x: np.ndarray, lim: np.ndarray, names: list[str], t_s: np.ndarray, seq) -> list[str]:
    """One message per joint that exceeds ``lim`` (x: (M, n), lim: (n,))."""
    out = []
    for j in np.nonzero(np.any(np.abs(x) > lim, axis=0))[0]:
        i = int(np.argmax(np.abs(x[:, j])))
        cnt = int(np.sum(np.abs(x[:, j]) > lim[j]))
        out.append(f"{kind} of joint '{names[j]}' reaches {x[i, j]:+.4f} (limit {lim[j]:.4f}) at "
                   f"t = {t_s[i]:.4f} s (seq {int(seq[i])}); {cnt} sample(s) over")
    return out


def check_limits(log: dict[str, Any], robot: RobotConfig, *, q_tol_rad: float = 1e-6,
                 v_tol: float = 0.03, a_tol: float = 0.10, a_sources: tuple[str, ...] | None = None) -> list[str]:
    """Violations of the robot's limits by the commanded positions, their finite-difference
    velocity and acceleration at the applied ticks' scheduled times (relative tolerances
    ``v_tol``/``a_tol``). ``a_sources`` restricts the acceleration check to command sources
    (e.g. ``("ramp", "hold")``: the driver's own stop); None checks all. [] = no violation."""
    q = log["q_cmd"]
    names = robot.joint_names
    if q.shape[1] != robot.dof:
        raise DriverError(f"log has {q.shape[1]} joints, robot '{robot.name}' has {robot.dof}")
    t_s = log["tick"] * float(log["header"]["period_s"])
    out = []
    lo, hi = robot.q_min_rad - q_tol_rad, robot.q_max_rad + q_tol_rad
    bad = np.any((q < lo) | (q > hi), axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        out.append(f"position outside limits in {int(bad.sum())} command(s), first at t = {t_s[i]:.4f} s "
                   f"(seq {int(log['seq'][i])}): {np.round(q[i], 4).tolist()}")
    if len(q) < 2:
        return out
    dt = np.diff(t_s)  # (N-1,)
    ok = (dt > 0) & (np.diff(log["tick"]) <= 5)  # consecutive ticks (not across a disable)
    v = np.diff(q, axis=0) / np.where(ok, dt, 1.0)[:, None]  # (N-1, n) at interval midpoints
    out += _worst("velocity", v[ok], robot.v_max_rad_s * (1 + v_tol), names, t_s[1:][ok], log["seq"][1:][ok])
    if len(q) < 3:
        return out
    ok2 = ok[1:] & ok[:-1]
    if a_sources is not None:
        ok2 &= np.isin(log["src"][1:-1], a_sources)
    a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]  # (N-2, n) at the inner samples
    out += _worst("acceleration", a[ok2], robot.a_max_rad_s2 * (1 + a_tol), names, t_s[1:-1][ok2],
                  log["seq"][1:-1][ok2])
    return out
