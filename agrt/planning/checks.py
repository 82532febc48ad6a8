"""Whole-trajectory feasibility checks shared by the chunk planner and scripted motions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StepFailure:
    arm: str
    step: int  # index into the kept steps
    kind: str  # ik | limits | speed | collision
    detail: str

    def __str__(self) -> str:
        return f"{self.arm} {self.kind} at step {self.step}: {self.detail}"


def first_speed_violation(q_start: np.ndarray, qs: np.ndarray, dts_s: np.ndarray, v_max: np.ndarray,
                          margin: float) -> tuple[int, str] | None:
    """First waypoint whose joint speed from the previous one exceeds ``margin * v_max``.

    qs (K, n); dts_s (K,) time from the previous waypoint (the first from ``q_start``).
    """
    prev = np.vstack([q_start[None], qs[:-1]])
    v = np.abs(qs - prev) / dts_s[:, None]
    ratio = v / (margin * v_max)
    bad = np.argwhere(ratio > 1.0)
    if len(bad) == 0:
        return None
    k, j = int(bad[0, 0]), int(bad[0, 1])
    return k, (f"joint {j} needs {v[k, j]:.3f} rad/s over {dts_s[k] * 1e3:.0f} ms, allowed "
               f"{margin * v_max[j]:.3f} rad/s ({margin:.0%} of the limit)")


def first_limit_violation(qs: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> tuple[int, str] | None:
    bad = np.argwhere((qs < q_min) | (qs > q_max))
    if len(bad) == 0:
        return None
    k, j = int(bad[0, 0]), int(bad[0, 1])
    return k, f"joint {j} = {qs[k, j]:.4f} rad outside [{q_min[j]:.4f}, {q_max[j]:.4f}]"
