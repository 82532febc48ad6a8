"""PNG of commanded vs measured joint positions, one panel per joint, drawn with OpenCV
(matplotlib is not a dependency). Scenario time spans are shaded and labelled on top."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from agrt.errors import AgrtError

W_PX, PANEL_H_PX, LEFT_PX, RIGHT_PX, TOP_PX, BOTTOM_PX = 1400, 150, 90, 20, 50, 40
CMD_BGR, MEAS_BGR, AXIS_BGR, SHADE_BGR = (40, 40, 220), (200, 110, 0), (60, 60, 60), (235, 235, 235)
FONT = cv2.FONT_HERSHEY_SIMPLEX
GAP_S = 0.2  # a longer gap between samples breaks the line (stream ended, driver restarted)


def _segments(t_s: np.ndarray) -> list[slice]:
    cuts = np.nonzero(np.diff(t_s) > GAP_S)[0] + 1
    edges = [0, *cuts.tolist(), len(t_s)]
    return [slice(a, b) for a, b in zip(edges, edges[1:]) if b - a > 1]


def _thin(t: np.ndarray, q: np.ndarray, n_max: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    step = max(1, len(t) // n_max)
    return t[::step], q[::step]


def plot_joints(path: Path, joint_names: list[str], meas: tuple[np.ndarray, np.ndarray],
                cmd: list[tuple[np.ndarray, np.ndarray]], spans: list[tuple[str, int, int]], t0_ns: int) -> None:
    """``meas`` = (t_ns (M,), q_rad (M, n)); ``cmd`` = [(t_ns (K,), q_rad (K, n))] per stream;
    ``spans`` = [(name, t_start_ns, t_end_ns)] of the scenarios; times relative to ``t0_ns``."""
    n = len(joint_names)
    H = TOP_PX + n * PANEL_H_PX + BOTTOM_PX
    img = np.full((H, W_PX, 3), 255, np.uint8)
    t_m, q_m = (meas[0] - t0_ns) / 1e9, meas[1]
    t_end = max([float(t_m.max()) if t_m.size else 1.0] + [(b - t0_ns) / 1e9 for _, _, b in spans])
    sx = (W_PX - LEFT_PX - RIGHT_PX) / max(t_end, 1e-3)

    def x_px(t):
        return (LEFT_PX + np.asarray(t) * sx).astype(np.int32)

    for i, (name, a, b) in enumerate(spans):  # scenario bands, alternating shade
        xa, xb = int(x_px((a - t0_ns) / 1e9)), int(x_px((b - t0_ns) / 1e9))
        if i % 2 == 0:
            cv2.rectangle(img, (xa, TOP_PX), (xb, H - BOTTOM_PX), SHADE_BGR, -1)
        cv2.putText(img, name, (xa + 2, TOP_PX - 8 - 14 * (i % 2)), FONT, 0.4, AXIS_BGR, 1, cv2.LINE_AA)
    for j, name in enumerate(joint_names):
        y0 = TOP_PX + j * PANEL_H_PX
        vals = [q_m[:, j]] + [q[:, j] for _, q in cmd if len(q)]
        lo, hi = (min(v.min() for v in vals), max(v.max() for v in vals)) if q_m.size else (-1.0, 1.0)
        pad = max(0.05 * (hi - lo), 1e-3)
        lo, hi = lo - pad, hi + pad

        def y_px(q):
            return (y0 + PANEL_H_PX - 10 - (np.asarray(q) - lo) / (hi - lo) * (PANEL_H_PX - 20)).astype(np.int32)

        cv2.rectangle(img, (LEFT_PX, y0), (W_PX - RIGHT_PX, y0 + PANEL_H_PX), AXIS_BGR, 1)
        cv2.putText(img, name, (LEFT_PX + 5, y0 + 15), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for v, yy in ((hi - pad, y0 + 14), (lo + pad, y0 + PANEL_H_PX - 6)):
            cv2.putText(img, f"{v:+.3f}", (5, yy), FONT, 0.4, AXIS_BGR, 1, cv2.LINE_AA)
        for tt, qq, colour in [(t_m, q_m[:, j], MEAS_BGR)] + [((t - t0_ns) / 1e9, q[:, j], CMD_BGR) for t, q in cmd]:
            tt, qq = _thin(tt, qq)
            for sl in _segments(tt):
                pts = np.stack([x_px(tt[sl]), y_px(qq[sl])], axis=1).reshape(-1, 1, 2)
                cv2.polylines(img, [pts], False, colour, 1, cv2.LINE_AA)
    for k in range(int(t_end) + 1):  # x ticks every second
        x = int(x_px(k))
        cv2.line(img, (x, H - BOTTOM_PX), (x, H - BOTTOM_PX + 5), AXIS_BGR, 1)
        if k % max(1, int(t_end) // 20 + 1) == 0:
            cv2.putText(img, f"{k}", (x - 4, H - BOTTOM_PX + 18), FONT, 0.4, AXIS_BGR, 1, cv2.LINE_AA)
    cv2.putText(img, "t [s]   q [rad]:   commanded (red)   measured (blue)", (LEFT_PX, H - 8), FONT, 0.45,
                (0, 0, 0), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise AgrtError(f"cannot write the plot {path} (directory writable? disk full?)")
