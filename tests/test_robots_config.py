"""Bad robot descriptions: clear ConfigError / RobotModelError naming file, key, link, value."""

from __future__ import annotations

from pathlib import Path

import placo
import pytest
import yaml

from agrt.config import REPO_ROOT, load_robot
from agrt.errors import ConfigError, RobotModelError
from agrt.robot.kinematics import ArmKinematics
from agrt.robot.urdf import parse_urdf, strip_collisions

ROBOTS_DIR = REPO_ROOT / "configs" / "robots"
UR5_URDF = (ROBOTS_DIR / "urdf" / "ur5.urdf").read_text()

ONE_JOINT_URDF = """<robot name="tiny">
  <link name="base"/>
  <link name="arm">
    <collision><origin xyz="0 0 0.1"/><geometry>{geometry}</geometry></collision>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="2" effort="1"/>
  </joint>
</robot>"""


def _write_robot(tmp_path: Path, edit=None, urdf_text: str | None = None, name="ur5") -> Path:
    """Copy configs/robots/<name>.yaml (+ its URDF, or ``urdf_text``) to tmp_path, edited."""
    data = yaml.safe_load((ROBOTS_DIR / f"{name}.yaml").read_text())
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(urdf_text if urdf_text is not None else (ROBOTS_DIR / data["urdf"]).read_text())
    data["urdf"] = "robot.urdf"
    if edit is not None:
        edit(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_copied_config_builds(tmp_path):
    kin = ArmKinematics(load_robot(_write_robot(tmp_path)))
    assert kin.dof == 6


def test_missing_urdf_file_names_the_file(tmp_path):
    path = _write_robot(tmp_path, edit=lambda d: d.update(urdf="nowhere/missing.urdf"))
    with pytest.raises(ConfigError, match="missing.urdf"):
        load_robot(path)


def test_unknown_key_is_rejected(tmp_path):
    path = _write_robot(tmp_path, edit=lambda d: d.update(max_speed=3))
    with pytest.raises(ConfigError, match=r"max_speed.*unknown key"):
        load_robot(path)


def test_config_limit_beyond_urdf_limit(tmp_path):
    def widen(d):
        d["joints"][2]["position_rad"] = [-3.2, 3.0]  # elbow: the URDF allows +-pi

    with pytest.raises(RobotModelError, match=r"elbow_joint.*-3.2.*3.14159265359"):
        ArmKinematics(load_robot(_write_robot(tmp_path, widen)))


def test_config_velocity_beyond_urdf_limit(tmp_path):
    def faster(d):
        d["joints"][0]["velocity_rad_s"] = 4.0

    with pytest.raises(RobotModelError, match=r"shoulder_pan_joint.*velocity 4.0"):
        ArmKinematics(load_robot(_write_robot(tmp_path, faster)))


def test_joint_name_not_in_urdf(tmp_path):
    def rename(d):
        d["joints"][0]["name"] = "shoulder_yaw_joint"

    with pytest.raises(RobotModelError, match=r"shoulder_yaw_joint.*not a movable joint"):
        ArmKinematics(load_robot(_write_robot(tmp_path, rename)))


def test_flange_link_not_in_urdf(tmp_path):
    path = _write_robot(tmp_path, edit=lambda d: d.update(flange_link="tool9"))
    with pytest.raises(RobotModelError, match="tool9"):
        ArmKinematics(load_robot(path))


def test_ignore_pair_with_unknown_link(tmp_path):
    def bad_pair(d):
        d["collision"]["ignore_pairs"] = [["wrist_1_link", "wrist_9_link"]]

    with pytest.raises(RobotModelError, match="wrist_9_link"):
        ArmKinematics(load_robot(_write_robot(tmp_path, bad_pair)))


def test_malformed_urdf_xml_names_the_file(tmp_path):
    path = _write_robot(tmp_path, urdf_text=UR5_URDF.replace("</robot>", ""))
    with pytest.raises(RobotModelError, match=r"robot.urdf: malformed URDF XML"):
        ArmKinematics(load_robot(path))


def test_unknown_collision_geometry_names_link_and_allowed_kinds(tmp_path):
    text = ONE_JOINT_URDF.format(geometry='<mesh filename="arm.stl"/>')
    allowed = "box, sphere, cylinder, capsule"
    with pytest.raises(RobotModelError, match=rf"link 'arm'.*<mesh>.*{allowed}"):
        parse_urdf(text, source="tiny.urdf")


def test_missing_attribute_names_it():
    text = ONE_JOINT_URDF.format(geometry='<capsule radius="0.05"/>')
    with pytest.raises(RobotModelError, match=r"tiny.urdf: link 'arm'.*'length'"):
        parse_urdf(text, source="tiny.urdf")
    no_limit = ONE_JOINT_URDF.format(geometry='<sphere radius="0.1"/>').replace('upper="1" ', "")
    with pytest.raises(RobotModelError, match=r"joint 'j1'.*'upper'"):
        parse_urdf(no_limit, source="tiny.urdf")


def test_joint_cycle_is_refused():
    text = ONE_JOINT_URDF.format(geometry='<sphere radius="0.1"/>').replace(
        "</robot>", '<link name="a"/><link name="b"/>'
        '<joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>'
        '<joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint></robot>')
    with pytest.raises(RobotModelError, match="not connected"):
        parse_urdf(text)


def test_continuous_joint_is_refused():
    text = ONE_JOINT_URDF.format(geometry='<sphere radius="0.1"/>')
    text = text.replace("revolute", "continuous")
    with pytest.raises(RobotModelError, match=r"joint 'j1'.*'continuous' is not supported"):
        parse_urdf(text)


def test_capsule_is_parsed_with_its_origin():
    model = parse_urdf(ONE_JOINT_URDF.format(geometry='<capsule radius="0.05" length="0.3"/>'))
    (shape,) = model.links["arm"].collisions
    assert (shape.kind, shape.radius_m, shape.length_m) == ("capsule", 0.05, 0.3)
    assert shape.T_link_shape[2, 3] == pytest.approx(0.1)
    assert model.root == "base" and model.joints["j1"].upper == 1.0


def test_strip_collisions_gives_placo_loadable_text():
    text = ONE_JOINT_URDF.format(geometry='<capsule radius="0.05" length="0.3"/>')
    text = text.replace('<link name="base"/>', '<link name="base"><visual><geometry>'
                        '<mesh filename="x.stl"/></geometry></visual></link>')
    stripped = strip_collisions(text)
    assert "collision" not in stripped and "visual" not in stripped and "capsule" not in stripped
    robot = placo.RobotWrapper("", 0, stripped)
    assert list(robot.joint_names()) == ["j1"]
    with pytest.raises(RobotModelError, match="malformed"):
        strip_collisions("<robot>", source="x.urdf")
