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


def reached_waypoints(report: dict) -> list[tuple[dict, np.ndarray]]:
    """(chunk, mask of reached waypoints) for every policy chunk."""
    chunks = [c for c in report["chunks"] if c["kind"] == "policy"]
    t_stop = next((t for s, t in report["states"] if s in ("terminate", "hold", "aborted")), None)
    out = []
    for i, c in enumerate(chunks):
        t = np.asarray(c["t_ns"], dtype=np.int64)
        t_next = chunks[i + 1]["sent_ns"] if i + 1 < len(chunks) else (t_stop or t[-1])
        out.append((c, t <= t_next))
    return out


def placement_errors(run_dir: Path, kin: dict, T_obj_ee: np.ndarray) -> dict[str, np.ndarray]:
    """Position (m) and rotation (rad) errors of the carried object (manip) and of the neck
    flange at reached waypoints. Returns arrays ``obj_pos``, ``obj_rot``, ``neck_pos``, ``neck_rot``."""
    from drivers.sim_log import load_sim_log

    report = load_report(run_dir / "report.json")
    logs = {r: load_sim_log(run_dir / f"{r}.jsonl") for r in (MANIP, NECK)}
    T_ee_obj = inv_T(T_obj_ee)
    errs: dict[str, list[float]] = {"obj_pos": [], "obj_rot": [], "neck_pos": [], "neck_rot": []}
    for c, mask in reached_waypoints(report):
        t = np.asarray(c["t_ns"], dtype=np.int64)[mask]
        if len(t) == 0:
            continue
        qm = _interp_q(logs[MANIP], t)
        qn = _interp_q(logs[NECK], t)
        Ts_obj = pose9_to_T(np.asarray(c["obj_pose9"])[mask])
        Ts_fl = pose9_to_T(np.asarray(c["pflange_pose9"])[mask])
        n_neck = len(t) if c["neck_clipped_from"] is None else min(len(t), c["neck_clipped_from"])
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
    e = placement_errors(run_dir, kin, rig.task.T_obj_ee.T())
    if len(e["obj_pos"]) == 0:
        return "no policy waypoint was reached"
    return (f"object at {len(e['obj_pos'])} reached waypoints: max {e['obj_pos'].max() * 1e3:.2f} mm / "
            f"{np.degrees(e['obj_rot'].max()):.3f} deg; neck at {len(e['neck_pos'])}: max "
            f"{e['neck_pos'].max() * 1e3 if len(e['neck_pos']) else float('nan'):.2f} mm / "
            f"{np.degrees(e['neck_rot'].max()) if len(e['neck_rot']) else float('nan'):.3f} deg")
