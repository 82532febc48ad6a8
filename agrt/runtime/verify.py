"""After a dry run: did the arms do what the policy said, within limits, without collisions?

Reads the run directory (``report.json`` + the simulator's arm logs) and compares, at every
policy waypoint that was actually reached (due before the next chunk replaced it and before
the episode stopped), the pose the simulated arm was in with the pose the policy asked for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrt.geometry import inv_T, pose9_to_T, pose_error
from agrt.planning.planner import MANIP, NECK
from agrt.runtime.episode import load_report


def _interp_q(log: dict, t_ns: np.ndarray) -> np.ndarray:
    t = log["t_ns"]
    q = log["q_cmd"]
    return np.stack([np.interp(t_ns, t, q[:, j]) for j in range(q.shape[1])], axis=1)


def _at_rest(log: dict, t_ns: int) -> bool:
    i = min(max(int(np.searchsorted(log["t_ns"], t_ns)) - 1, 0), len(log["t_ns"]) - 1)  # last before t_ns
    return bool(np.all(np.abs(log["dq_cmd"][i]) < 1e-3))  # rad/s


def driver_stops(log: dict) -> list[int]:
    """Times (ns) a simulated driver began stopping or holding on its own (e.g. its stream expired)."""
    return [int(t) for t, text in log["events"] if text.startswith(("mode stopping", "mode holding"))]


def reached_waypoints(report: dict, extra_stops_ns=()) -> list[tuple[dict, np.ndarray]]:
    """(chunk, mask of reached waypoints) for every policy chunk: due before the next chunk
    replaced it, before the runtime told the streamer to stop (a skipped step holds the arms),
    before any of ``extra_stops_ns`` (drivers that stopped by themselves) and before the
    episode stopped."""
    chunks = [c for c in report["chunks"] if c["kind"] == "policy"]
    t_stop = next((t for s, t in report["states"] if s in ("terminate", "hold", "aborted")), None)
    t_holds = np.sort(np.asarray([t for t, _ in report.get("stops", [])] + list(extra_stops_ns), dtype=np.int64))
    out = []
    for i, c in enumerate(chunks):
        t = np.asarray(c["t_ns"], dtype=np.int64)
        t_next = chunks[i + 1]["sent_ns"] if i + 1 < len(chunks) else (t_stop or t[-1])
        k = int(np.searchsorted(t_holds, c["sent_ns"], side="right"))
        if k < len(t_holds):
            t_next = min(t_next, int(t_holds[k]))
        out.append((c, t <= t_next))
    return out


# A new chunk differs from the plan the arm is on (a new observation, ~0.3-0.5 s later, moves
# the predicted trajectory by up to ~2 cm); the tracker blends onto it within the joint limits.
# Its first kept step and the next one (0.1 s later) are reported apart, not counted as
# placement errors. The window starts at the first kept step, not at the send: kept steps lie
# on the policy's 0.1 s grid from the observation, 0.19-0.29 s after the send, and a window of
# 0.3 s from the send held only one of them in one CI run (6.8 mm at the second, 0.305 s).
REPLAN_JOIN_S = 0.15


def placement_errors(run_dir: Path, kin: dict, T_obj_ee: np.ndarray) -> dict[str, np.ndarray]:
    """Position (m) and rotation (rad) errors of the carried object (manip) and of the neck
    flange at reached waypoints. Returns arrays ``obj_pos``, ``obj_rot``, ``neck_pos``, ``neck_rot`` and
    ``catch_up_pos`` (first waypoints of chunks that found the arm at rest) and ``blend_pos``
    (waypoints of a chunk that found the arm moving, due within REPLAN_JOIN_S of its first step:
    the tracker joins a changed plan within the limits, lagging it meanwhile)."""
    from drivers.sim_log import load_sim_log

    report = load_report(run_dir / "report.json")
    logs = {r: load_sim_log(run_dir / f"{r}.jsonl") for r in (MANIP, NECK)}
    T_ee_obj = inv_T(T_obj_ee)
    errs: dict[str, list[float]] = {"obj_pos": [], "obj_rot": [], "neck_pos": [], "neck_rot": [],
                                    "catch_up_pos": [], "blend_pos": []}
    stops = driver_stops(logs[MANIP]) + driver_stops(logs[NECK])
    for c, mask in reached_waypoints(report, stops):
        t = np.asarray(c["t_ns"], dtype=np.int64)[mask]
        if len(t) == 0:
            continue
        if _at_rest(logs[MANIP], c["sent_ns"]):
            # A chunk that finds the arm at rest asks for constant-velocity motion from its
            # observation time: its first waypoint needs more acceleration than the limits
            # allow, and the arm arrives late by design. Reported apart, not hidden.
            T0 = pose9_to_T(np.asarray(c["obj_pose9"][0]))
            q0 = _interp_q(logs[MANIP], t[:1])[0]
            errs["catch_up_pos"].append(pose_error(kin[MANIP].fk_ee(q0) @ T_ee_obj, T0)[0])
            mask = mask.copy()
            mask[0] = False
            t = t[1:]
            if len(t) == 0:
                continue
        else:
            blend = t < int(c["t_ns"][0]) + int(REPLAN_JOIN_S * 1e9)
            if np.any(blend):
                Ts_b = pose9_to_T(np.asarray(c["obj_pose9"])[mask][blend])
                for q, T in zip(_interp_q(logs[MANIP], t[blend]), Ts_b):
                    errs["blend_pos"].append(pose_error(kin[MANIP].fk_ee(q) @ T_ee_obj, T)[0])
                mask = mask.copy()
                mask[np.flatnonzero(mask)[blend]] = False
                t = t[~blend]
                if len(t) == 0:
                    continue
        qm = _interp_q(logs[MANIP], t)
        qn = _interp_q(logs[NECK], t)
        Ts_obj = pose9_to_T(np.asarray(c["obj_pose9"])[mask])
        Ts_fl = pose9_to_T(np.asarray(c["pflange_pose9"])[mask])
        n_neck = int(np.count_nonzero(mask[: c["neck_clipped_from"]])) if c["neck_clipped_from"] is not None \
            else len(t)
        for k in range(len(t)):
            dp, dr = pose_error(kin[MANIP].fk_ee(qm[k]) @ T_ee_obj, Ts_obj[k])
            errs["obj_pos"].append(dp)
            errs["obj_rot"].append(dr)
            if k < n_neck:
                dp, dr = pose_error(kin[NECK].fk(qn[k]), Ts_fl[k])
                errs["neck_pos"].append(dp)
                errs["neck_rot"].append(dr)
    return {k: np.asarray(v) for k, v in errs.items()}


def collisions_in_log(run_dir: Path, scene, every: int = 5) -> list[tuple[int, str]]:
    """(t_ns, "a vs b") for every sampled instant of the logs where the arms or the table touch."""
    from drivers.sim_log import load_sim_log

    logs = {r: load_sim_log(run_dir / f"{r}.jsonl") for r in (MANIP, NECK)}
    t = logs[MANIP]["t_ns"][::every]
    qn = _interp_q(logs[NECK], t)
    hits = []
    for k, tk in enumerate(t):
        contacts = scene.check({MANIP: logs[MANIP]["q_cmd"][k * every], NECK: qn[k]})
        if contacts:
            hits.append((int(tk), f"{contacts[0].a} vs {contacts[0].b}"))
    return hits


def summarize(run_dir: Path, rig, kin) -> str:
    """One line per arm for people: how closely the simulated arms followed the policy."""
    e = placement_errors(run_dir, kin, rig.task.T_obj_ee.T())
    if len(e["obj_pos"]) == 0:
        return "no policy waypoint was reached"

    def worst(key: str, scale: float) -> str:
        return f"{e[key].max() * scale:.3f}" if len(e[key]) else "n/a"

    return (f"object at {len(e['obj_pos'])} reached waypoints: max {worst('obj_pos', 1e3)} mm / "
            f"{worst('obj_rot', 180 / np.pi)} deg; neck at {len(e['neck_pos'])}: max {worst('neck_pos', 1e3)} mm / "
            f"{worst('neck_rot', 180 / np.pi)} deg; first waypoints after rest ({len(e['catch_up_pos'])}): "
            f"max {worst('catch_up_pos', 1e3)} mm late; blending onto a changed plan ({len(e['blend_pos'])}): "
            f"max {worst('blend_pos', 1e3)} mm")


def late_ticks(log: dict, late_s: float) -> np.ndarray:
    """(N,) bool: ticks that applied a setpoint extrapolated more than ``late_s`` past its time."""
    tau_s = (log["t_ns"] - log["t_sp_ns"]) / 1e9
    return (log["src"] == "setpoint") & (log["t_sp_ns"] > 0) & (tau_s > late_s)


def command_limit_violations(log: dict, robot_cfg, window_s: float = 0.01, tol: float = 0.05,
                             skip_late_s: float | None = None, skip_after_s: float = 0.0) -> list[str]:
    """Position, velocity and acceleration limits of the applied command stream.

    Derivatives are differences over ``window_s`` (10 ms): a physical acceleration, not the
    2 ms finite difference that turns a 10 µrad re-sync after a late setpoint into 10 rad/s².
    ``skip_late_s``: acceleration windows within one window of a tick whose setpoint was
    extrapolated longer than this are not checked. Past the driver's 8 ms jerk horizon it
    extrapolates at constant acceleration, and the re-sync to the next setpoint (~0.1 mrad)
    reads as ~1 rad/s² over 10 ms. Count those ticks with :func:`late_ticks`.
    ``skip_after_s``: how much longer after such a tick is left out: the driver blends the
    re-sync in over ``drivers.tracking.RESYNC_S``, which spreads a smaller excess over that time.
    """
    t = log["t_ns"] / 1e9
    q = log["q_cmd"]
    if len(t) < 3:
        return []
    out = []
    lo, hi = robot_cfg.q_min_rad, robot_cfg.q_max_rad
    bad = np.argwhere((q < lo - 1e-9) | (q > hi + 1e-9))
    if len(bad):
        i, j = bad[0]
        out.append(f"position of joint {j} = {q[i, j]:.4f} outside [{lo[j]:.4f}, {hi[j]:.4f}] at t = {t[i] - t[0]:.3f} s")
    w = max(1, int(round(window_s / float(np.median(np.diff(t))))))
    v = (q[w:] - q[:-w]) / (t[w:] - t[:-w])[:, None]
    tv = 0.5 * (t[w:] + t[:-w])
    a = (v[w:] - v[:-w]) / (tv[w:] - tv[:-w])[:, None]
    skip_a = np.zeros(len(a), dtype=bool)
    if skip_late_s is not None and len(a):
        idx = np.flatnonzero(late_ticks(log, skip_late_s))  # late ticks
        n = len(t)
        before, after = 2 * w + 1, 2 * w + 1 + int(round(skip_after_s / float(np.median(np.diff(t)))))
        edge = np.zeros(n + 1, dtype=np.int64)  # +1 where a skipped span starts, -1 past its end
        np.add.at(edge, np.clip(idx - before, 0, n), 1)
        np.add.at(edge, np.clip(idx + after + 1, 0, n), -1)
        near = np.cumsum(edge)[:n] > 0  # within ~2 windows before to skip_after_s + 2 windows after
        skip_a = near[w: w + len(a)]
    for name, x, lim in (("velocity", v, robot_cfg.v_max_rad_s), ("acceleration", a, robot_cfg.a_max_rad_s2)):
        over = np.abs(x) > lim * (1 + tol) + 1e-9
        if name == "acceleration":
            over &= ~skip_a[:, None]
        if np.any(over):
            i, j = np.argwhere(over)[0]
            k = i + w if name == "acceleration" else i + w // 2
            out.append(f"{name} of joint {j} reaches {x[i, j]:+.3f} (limit {lim[j]:.3f}) over {w} ticks at "
                       f"t = {t[k] - t[0]:.3f} s (seq {log['seq'][k]}, {log['src'][k]}), "
                       f"{int(over.sum())} sample(s) over")
    return out


COMMAND_LOGS = ("manip.jsonl", "neck.jsonl")


def command_log_digest(run_dir: Path) -> str:
    """SHA-256 (hex, 16 chars) of the simulated drivers' command logs of a run, in a fixed
    order: equal digests mean the arms were commanded identically, tick by tick."""
    import hashlib

    h = hashlib.sha256()
    for name in COMMAND_LOGS:
        p = Path(run_dir) / name
        h.update(name.encode())
        h.update(p.read_bytes() if p.is_file() else b"<missing>")
    return h.hexdigest()[:16]
