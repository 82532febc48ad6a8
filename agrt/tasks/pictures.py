"""One picture per episode for inspection: a top view of the scene at the end (object path
drawn, true target marked) beside the head camera's view at the end, rendered by the simulator's
renderer (the arms are not drawn: the simulator renders only the scene and the object)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from agrt.geometry import inv_T, make_T
from agrt.planning.planner import NECK
from drivers.sim_log import load_sim_log
from drivers.sim_scene import SimScene

TOP_PX, TOP_F_PX, TOP_HEIGHT_M = 480, 560.0, 1.6


def _top_camera(centre_xy) -> np.ndarray:
    """T_world_cam looking straight down from TOP_HEIGHT_M, image x = world x, y = -world y."""
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    return make_T(R, np.array([centre_xy[0], centre_xy[1], TOP_HEIGHT_M]))


def _project(T_world_cam, K, p_world: np.ndarray) -> np.ndarray:
    p = (inv_T(T_world_cam)[:3, :3] @ p_world.T).T + inv_T(T_world_cam)[:3, 3]
    uv = (K @ p.T).T
    return (uv[:, :2] / uv[:, 2:3]).astype(np.int32)


def episode_picture(path: Path, rig, kin, track, scene, stages: list[dict], title: str) -> Path:
    """Write ``path`` (PNG): top view | camera view at the end, with the stage results."""
    sim = SimScene.from_rig(rig)
    if len(track.t_ns):
        sim.set_object_pose(track.T_world_obj[-1])
    K_top = np.array([[TOP_F_PX, 0, TOP_PX / 2], [0, TOP_F_PX, TOP_PX / 2], [0, 0, 1.0]])
    T_top = _top_camera(scene.T_world_target[:2, 3] + np.array([-0.15, -0.1]))
    top, _ = sim.render(T_top, K_top, TOP_PX, TOP_PX)
    top = np.ascontiguousarray(top[:, :, ::-1])
    if len(track.t_ns) > 1:
        uv = _project(T_top, K_top, track.T_world_obj[track.attached][:, :3, 3])
        cv2.polylines(top, [uv.reshape(-1, 1, 2)], False, (255, 255, 255), 1, cv2.LINE_AA)
    tu = _project(T_top, K_top, scene.T_world_target[None, :3, 3])[0]
    cv2.drawMarker(top, (int(tu[0]), int(tu[1])), (0, 255, 255), cv2.MARKER_CROSS, 18, 2)
    neck_log = load_sim_log(Path(path).parent / f"{NECK}.jsonl")
    T_cam = kin[NECK].fk(neck_log["q_meas"][-1]) @ rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
    c = rig.camera
    view, _ = sim.render(T_cam, c.K(), c.width_px, c.height_px)
    view = cv2.resize(np.ascontiguousarray(view[:, :, ::-1]), (int(c.width_px * TOP_PX / c.height_px), TOP_PX))
    img = np.hstack([top, view])
    cv2.putText(img, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    for i, s in enumerate(stages):
        colour = (80, 220, 80) if s["reached"] else (80, 80, 240)
        cv2.putText(img, f"stage {i + 1}: {s['name']}: {'yes' if s['reached'] else 'no'}", (8, 44 + 20 * i),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
    return Path(path)
