"""Small, slow joint motions for the scenarios, and what they imply (durations, stop bounds).

All plans are ``t_s -> (q_rad, dq_rad_s, ddq_rad_s2)`` with ``t_s`` since the stream started,
zero velocity at both ends (a cosine profile: bounded acceleration, finite jerk).
"""

from __future__ import annotations

import math

import numpy as np

from agrt.errors import ConfigError

MAX_AMPLITUDE_RAD = 0.1  # the harness never moves a joint further than this from where it started
LIMIT_MARGIN_RAD = 0.05  # motions keep this far from the position limits
MIN_SEGMENT_S = 0.2


def cosine(q0: np.ndarray, delta: np.ndarray, T_s: float):
    """q0 -> q0 + delta in ``T_s``, then hold."""
    w = math.pi / T_s

    def plan(t: float):
        if t >= T_s:
            z = np.zeros_like(q0)
            return q0 + delta, z, z
        c, s = math.cos(w * t), math.sin(w * t)
        return q0 + delta * 0.5 * (1 - c), delta * 0.5 * w * s, delta * 0.5 * w * w * c

    return plan


def out_and_back(q0: np.ndarray, delta: np.ndarray, T_s: float, pause_s: float = 0.1):
    """q0 -> q0 + delta -> q0, each leg ``T_s``, with ``pause_s`` at the far end."""
    out, back = cosine(q0, delta, T_s), cosine(q0 + delta, -delta, T_s)

    def plan(t: float):
        return out(t) if t < T_s + pause_s else back(t - T_s - pause_s)

    return plan


def excursion(q0: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, amplitude_rad: float,
              joints: list[int] | None = None) -> np.ndarray:
    """Per-joint displacement of ``amplitude_rad`` (capped at MAX_AMPLITUDE_RAD) towards the
    farther limit, shrunk where the margin to that limit is smaller; (n,) rad."""
    amp = min(float(amplitude_rad), MAX_AMPLITUDE_RAD)
    room_up = q_max - LIMIT_MARGIN_RAD - q0
    room_dn = q0 - (q_min + LIMIT_MARGIN_RAD)
    sign = np.where(room_up >= room_dn, 1.0, -1.0)
    delta = sign * np.clip(np.maximum(room_up, room_dn), 0.0, amp)
    if joints is not None:
        mask = np.zeros(len(q0), dtype=bool)
        mask[joints] = True
        delta = np.where(mask, delta, 0.0)
    if not np.any(np.abs(delta) > 1e-4):
        raise ConfigError(f"no joint can move {amp} rad from q = {np.round(q0, 3).tolist()} while keeping "
                          f"{LIMIT_MARGIN_RAD} rad from its limits")
    return delta


def duration_s(delta: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, speed_scale: float) -> float:
    """Shortest cosine duration whose peak speed and acceleration stay within
    ``speed_scale`` of the limits: v_peak = |d| pi / 2T, a_peak = |d| pi^2 / 2T^2."""
    d = np.abs(delta)
    T_v = d * math.pi / (2 * speed_scale * v_max)
    T_a = np.sqrt(d * math.pi**2 / (2 * speed_scale * a_max))
    return max(MIN_SEGMENT_S, float(np.max(np.maximum(T_v, T_a))))


def stop_bound_s(dq_rad_s: np.ndarray, a_max: np.ndarray, j_max: np.ndarray | None) -> float:
    """Upper bound of a jerk-limited stop from ``dq`` at zero acceleration: |v|/a + a/j per
    joint (>= 2 sqrt(|v|/j), the short-stop case); without jerk limits |v|/a."""
    v = np.abs(dq_rad_s)
    t = v / a_max + (a_max / j_max if j_max is not None else 0.0)
    return float(np.max(np.where(v > 0, t, 0.0)))


def tracking_errors(t_meas_ns: np.ndarray, q_meas: np.ndarray, plan, t0_ns: int,
                    max_lag_s: float = 0.3) -> dict[str, float]:
    """Measured (M, n) vs the plan at the measurement times: max/RMS error, and the delay
    (1 ms grid up to ``max_lag_s``) that best explains the difference, with its RMS."""
    if len(t_meas_ns) == 0:
        return {"err_max_rad": math.nan, "err_rms_rad": math.nan, "lag_s": math.nan, "err_rms_at_lag_rad": math.nan}
    t_s = (t_meas_ns - t0_ns) / 1e9  # (M,)
    grid = np.arange(0.0, max(float(t_s.max()), 0.0) + 0.001, 0.0005)  # the plan sampled once
    q_grid = np.array([plan(t)[0] for t in grid])  # (G, n)

    def cmd_at(lag: float) -> np.ndarray:  # (M, n): the plan at t - lag (t < 0: its start)
        tt = np.clip(t_s - lag, 0.0, None)
        return np.stack([np.interp(tt, grid, q_grid[:, j]) for j in range(q_grid.shape[1])], axis=1)

    err = q_meas - cmd_at(0.0)
    best = (float(np.sqrt(np.mean(err**2))), 0.0)
    for lag in np.arange(0.001, max_lag_s, 0.001):
        rms = float(np.sqrt(np.mean((q_meas - cmd_at(lag)) ** 2)))
        best = min(best, (rms, float(lag)))
        if rms > 3 * best[0] + 1e-3:  # far past the optimum: stop searching
            break
    return {"err_max_rad": float(np.max(np.abs(err))), "err_rms_rad": float(np.sqrt(np.mean(err**2))),
            "lag_s": best[1], "err_rms_at_lag_rad": best[0]}
