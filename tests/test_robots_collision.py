"""CollisionScene on real python-fcl: the UR5 + YAM rig, self-collision, padding, attach."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.config import load_robot
from agrt.errors import CollisionError, KinematicsError
from agrt.geometry import make_T, xyz_rpy_to_T
from agrt.robot.collision import CollisionScene
from agrt.robot.kinematics import ArmKinematics

# Rig-like placement: world = table frame, table top at z = -0.02.
T_WORLD_MBASE = xyz_rpy_to_T([0.30, -0.40, -0.02], [0.0, 0.0, np.pi / 2])
T_WORLD_PBASE = xyz_rpy_to_T([-0.35, 0.05, 0.20], [0.0, 0.0, 0.0])
TABLE = ("table", xyz_rpy_to_T([0.3, 0.05, -0.045], [0, 0, 0]), (1.2, 1.0, 0.05))
UR5_ELBOW_FOLDED = np.array([0.0, -1.5708, 2.9, 0.0, 0.0, 0.0])  # forearm back on the upper arm


@pytest.fixture(scope="module")
def arms() -> dict[str, ArmKinematics]:
    return {"manip": ArmKinematics(load_robot("ur5"), T_WORLD_MBASE),
            "neck": ArmKinematics(load_robot("yam"), T_WORLD_PBASE)}


@pytest.fixture()
def scene(arms) -> CollisionScene:
    return CollisionScene(arms, [TABLE], ignore_static={"manip": ["base_link"]})


def _home(arms) -> dict[str, np.ndarray]:
    return {r: a.config.q_home_rad for r, a in arms.items()}


def _pairs(contacts) -> set[frozenset]:
    return {frozenset((c.a, c.b)) for c in contacts}


def test_rig_home_is_free(scene, arms):
    assert scene.check(_home(arms)) == []
    assert scene.is_free(_home(arms))
    assert scene.min_distance(_home(arms)) > 0.0


def test_base_on_its_table_is_ignored_only_when_asked(arms):
    strict = CollisionScene(arms, [TABLE])
    assert frozenset(("manip/base_link", "static/table")) in _pairs(strict.check(_home(arms)))


def test_ur5_wrist_driven_into_the_table_collides_with_it(scene, arms):
    ur5 = arms["manip"]
    T_tool0 = ur5.fk(ur5.config.q_home_rad)
    T_tool0[2, 3] = -0.03  # tool0 1 cm below the table top, tool pointing down
    res = ur5.ik(T_tool0, ur5.config.q_home_rad)
    assert res.converged
    q = {**_home(arms), "manip": res.q_rad}
    hits = _pairs(scene.check(q))
    assert frozenset(("manip/wrist_3_link", "static/table")) in hits
    assert frozenset(("manip/gripper", "static/table")) in hits
    assert not scene.is_free(q)
    assert scene.min_distance(q) < 0.0


def test_overlapping_arms_collide(arms):
    T_world_base = T_WORLD_MBASE @ xyz_rpy_to_T([0.05, 0, 0], [0, 0, 0])  # 5 cm from the UR5
    yam_on_ur5 = ArmKinematics(arms["neck"].config, T_world_base)
    scene = CollisionScene({"manip": arms["manip"], "neck": yam_on_ur5}, padding_m=0.0)
    contacts = scene.check(_home(arms))
    cross = [c for c in contacts if c.a.split("/")[0] != c.b.split("/")[0]]
    assert cross and all(c.depth_or_distance >= 0.0 for c in cross)


def test_self_collision_of_a_folded_elbow(arms):
    scene = CollisionScene({"manip": arms["manip"]}, padding_m=0.0)
    hits = _pairs(scene.check({"manip": UR5_ELBOW_FOLDED}))
    assert frozenset(("manip/upper_arm_link", "manip/wrist_2_link")) in hits
    assert all(n.startswith("manip/") for p in hits for n in p)
    off = CollisionScene({"manip": arms["manip"]}, padding_m=0.0, self_collision=False)
    assert off.check({"manip": UR5_ELBOW_FOLDED}) == []


def test_adjacent_and_ignored_pairs_are_not_checked(scene):
    names = {frozenset(p) for p in scene.pair_names}
    assert frozenset(("manip/upper_arm_link", "manip/forearm_link")) not in names  # parent-child
    assert frozenset(("manip/wrist_3_link", "manip/gripper")) not in names  # one rigid body
    assert frozenset(("manip/forearm_link", "manip/wrist_2_link")) not in names  # ignore_pairs
    assert frozenset(("manip/shoulder_link", "manip/forearm_link")) in names
    assert frozenset(("manip/gripper", "neck/camera_center")) in names


def test_padding_changes_the_outcome_at_a_near_miss(arms):
    ur5 = arms["manip"]
    T_grip = ur5.fk(ur5.config.q_home_rad, "gripper")  # gripper box spans z 0..0.1527 of this frame
    tip_z = (T_grip @ [0, 0, 0.073 + 0.1527 / 2, 1])[2]  # lowest point, tool pointing down
    gap_m = 0.015
    size = (0.2, 0.2, 0.02)
    box = ("block", make_T(p=[T_grip[0, 3], T_grip[1, 3], tip_z - gap_m - size[2] / 2]), size)
    q = _home(arms)
    loose = CollisionScene({"manip": ur5}, [box], padding_m=0.0, self_collision=False)
    tight = CollisionScene({"manip": ur5}, [box], padding_m=0.01, self_collision=False)
    assert loose.is_free(q)
    assert loose.min_distance(q) == pytest.approx(gap_m, abs=1e-6)
    assert _pairs(tight.check(q)) == {frozenset(("manip/gripper", "static/block"))}  # 2 cm > gap
    assert tight.min_distance(q) == pytest.approx(gap_m - 0.02, abs=1e-6)


def test_attached_object_is_checked_against_the_scene_not_its_holder(scene, arms):
    q = _home(arms)
    # A 0.5 m rod held between the fingers, reaching 0.1 m into the table.
    scene.attach("manip", "tool0", (0.04, 0.04, 0.5), make_T(p=[0, 0, 0.152 + 0.25 - 0.15]))
    hits = _pairs(scene.check(q))
    assert hits == {frozenset(("manip/object", "static/table"))}  # not vs gripper / wrist
    scene.attach("manip", "tool0", (0.04, 0.04, 0.1), make_T(p=[0, 0, 0.2]))  # replaces the rod
    assert scene.check(q) == []
    scene.detach("manip")
    assert "manip/object" not in {n for p in scene.pair_names for n in p}
    scene.detach("manip")  # no-op


def test_attached_object_hits_the_other_arm(scene, arms):
    T_tool0 = arms["manip"].fk(arms["manip"].config.q_home_rad)
    T_cam = arms["neck"].fk(arms["neck"].config.q_home_rad, "camera_center")
    p_tool0_cam = np.linalg.inv(T_tool0) @ T_cam[:, 3]  # camera centre in tool0
    scene.attach("manip", "tool0", (0.05, 0.05, 0.05), make_T(p=p_tool0_cam[:3]))
    hits = _pairs(scene.check(_home(arms)))
    assert frozenset(("manip/object", "neck/camera_center")) in hits


def test_api_errors(scene, arms):
    with pytest.raises(KinematicsError, match="neck"):
        scene.check({"manip": arms["manip"].config.q_home_rad})
    with pytest.raises(CollisionError, match="unknown arm role"):
        scene.attach("left", "tool0", (0.1, 0.1, 0.1), np.eye(4))
    with pytest.raises(CollisionError, match="no link"):
        scene.attach("manip", "nope", (0.1, 0.1, 0.1), np.eye(4))
    with pytest.raises(CollisionError, match="carry no collision shape"):
        CollisionScene(arms, [TABLE], ignore_static={"manip": ["tool0"]})
    with pytest.raises(CollisionError, match="padding_m"):
        CollisionScene(arms, padding_m=0.5)
