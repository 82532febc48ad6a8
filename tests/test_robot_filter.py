"""Points on the robots are removed from the cloud; points beside them are kept."""

from __future__ import annotations

import numpy as np

from agrt.config import load_rig
from agrt.perception.robot_filter import RobotPointFilter
from agrt.runtime.assemble import build_arms


def test_points_inside_link_shapes_are_removed_and_others_kept():
    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    q = {r: k.config.q_home_rad for r, k in kin.items()}
    f = RobotPointFilter(kin, margin_m=0.01)
    on_arm = []
    for role, k in kin.items():  # the centre of every collision shape
        poses = k.link_poses(q[role])
        for i, link in enumerate(k.collision_links):
            for s in k.urdf.links[link].collisions:
                on_arm.append((poses[i] @ s.T_link_shape)[:3, 3])
    on_arm = np.array(on_arm, np.float32)
    off_arm = np.array([[0.35, 0.15, 0.04], [0.0, 0.0, 0.0], [0.25, 0.0, 0.0]], np.float32)  # box, spheres
    keep = f.keep_mask(np.concatenate([on_arm, off_arm]), q)
    assert not keep[: len(on_arm)].any()
    assert keep[len(on_arm):].all()
    # Moving the arm moves what is removed: the same points are kept with the UR5 elsewhere.
    q2 = dict(q, manip=q["manip"] + np.array([1.2, 0, 0, 0, 0, 0]))
    keep2 = f.keep_mask(on_arm, {"manip": q2["manip"]})
    assert keep2.any()


def test_grasped_object_inside_the_gripper_is_kept():
    from agrt.geometry import make_T

    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    q = {"manip": kin["manip"].config.q_home_rad}
    T_world_ee = kin["manip"].fk_ee(q["manip"])
    p_tcp = T_world_ee[:3, 3].astype(np.float32)[None]  # inside the gripper box
    f = RobotPointFilter({"manip": kin["manip"]})
    assert not f.keep_mask(p_tcp, q)[0]
    box = (make_T(np.eye(3), T_world_ee[:3, 3]), (0.05, 0.05, 0.12))
    assert f.keep_mask(p_tcp, q, keep_boxes=[box])[0]
