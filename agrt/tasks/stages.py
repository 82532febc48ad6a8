"""Stage detectors (paper Table I) from simulator ground truth: the carried object's pose is
replayed from the manipulator's log (forward kinematics + the simulator's grasp rule), then
checked against the task's stage regions around the true target, and for contact with the
scene's boxes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import fcl
import numpy as np

from agrt.geometry import transform_points
from agrt.planning.planner import MANIP
from agrt.tasks.scene import EpisodeScene
from agrt.tasks.spec import StageSpec, TaskSpec
from drivers.sim_log import load_sim_log
from drivers.sim_scene import GraspAttachment

CONTACT_SHRINK_M = 0.001  # boxes shrunk by this much: touching is not contact, penetrating is


@dataclass
class ObjectTrack:
    t_ns: np.ndarray  # (K,)
    T_world_obj: np.ndarray  # (K, 4, 4)
    attached: np.ndarray  # (K,) bool


def object_track(run_dir: Path, rig, kin, every: int = 10) -> ObjectTrack:
    """The carried object's true pose over the episode, every ``every``-th manipulator tick."""
    log = load_sim_log(Path(run_dir) / f"{MANIP}.jsonl")
    t = rig.task
    grasp = GraspAttachment(t.T_world_obj_start.T(), t.T_obj_ee.T(), float(min(t.object_size_m[:2])))
    idx = np.arange(0, len(log["t_ns"]), every)
    Ts, att = np.empty((len(idx), 4, 4)), np.zeros(len(idx), bool)
    for j, i in enumerate(idx):
        g = log["gripper_meas"][i]
        Ts[j] = grasp.update(kin[MANIP].fk_ee(log["q_meas"][i]), None if np.isnan(g) else float(g))
        att[j] = grasp.attached
    return ObjectTrack(log["t_ns"][idx], Ts, att)


def _box(size, T) -> fcl.CollisionObject:
    s = np.maximum(np.asarray(size, float) - 2 * CONTACT_SHRINK_M, 1e-4)
    return fcl.CollisionObject(fcl.Box(*s), fcl.Transform(T[:3, :3], T[:3, 3]))


def contacts(track: ObjectTrack, scene: EpisodeScene, object_size_m) -> list[tuple[int, str]]:
    """(t_ns, box name) for every sample where the carried object penetrates a scene box."""
    boxes = [(b.name, _box(b.size_m, b.pose.T())) for b in scene.boxes]
    hits = []
    obj = _box(object_size_m, np.eye(4))
    req = fcl.CollisionRequest()
    for k in np.flatnonzero(track.attached):
        T = track.T_world_obj[k]
        obj.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
        for name, b in boxes:
            if fcl.collide(obj, b, req, fcl.CollisionResult()):
                hits.append((int(track.t_ns[k]), name))
    return hits


def _in_region(st: StageSpec, T: np.ndarray, target: np.ndarray, spout_obj_m) -> bool:
    p = T[:3, 3] if st.point == "centre" or spout_obj_m is None else transform_points(T, np.asarray(spout_obj_m))
    c = target + np.asarray(st.offset_m)
    tilt = float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))  # object z axis vs world z
    ok = np.linalg.norm(p[:2] - c[:2]) <= st.radius_m and abs(p[2] - c[2]) <= st.dz_m and tilt >= st.min_tilt_rad
    return bool(ok and (st.beyond_x_m is None or T[0, 3] > st.beyond_x_m))


def evaluate_stages(task: TaskSpec, scene: EpisodeScene, track: ObjectTrack,
                    hits: list[tuple[int, str]]) -> list[dict]:
    """Per stage: reached (cumulative: a stage counts only after the previous one), when, why not."""
    target = scene.T_world_target[:3, 3]
    out, prev_ok, t_prev = [], True, int(track.t_ns[0]) if len(track.t_ns) else 0
    for st in task.stages:
        res = {"name": st.name, "reached": False, "t_s": None, "why_not": ""}
        if not prev_ok:
            res["why_not"] = "previous stage not reached"
        elif st.final:
            last = np.flatnonzero(track.attached)
            ok = len(last) > 0 and _in_region(st, track.T_world_obj[last[-1]], target, task.object.spout_obj_m)
            if not ok:
                res["why_not"] = "not in the final region at the end"
            elif st.no_contact and hits:
                res["why_not"] = f"contact with {hits[0][1]}"
            else:
                res.update(reached=True, t_s=(int(track.t_ns[last[-1]]) - int(track.t_ns[0])) / 1e9)
        else:
            ks = [k for k in np.flatnonzero(track.attached) if track.t_ns[k] >= t_prev
                  and _in_region(st, track.T_world_obj[k], target, task.object.spout_obj_m)]
            if ks:
                t_prev = int(track.t_ns[ks[0]])
                res.update(reached=True, t_s=(t_prev - int(track.t_ns[0])) / 1e9)
            else:
                res["why_not"] = "region never reached while carrying the object"
        prev_ok = res["reached"]
        out.append(res)
    return out
