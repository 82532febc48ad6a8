<?xml version="1.0"?>
<!--
  UR5 for agrt (kinematics + primitive collision), authored from facts/robots.md.
  Kinematic chain: legacy ROS-Industrial / example-robot-data "non-DH" frames (robots.md 1.1),
  so FK of tool0 in base_link equals the reference table of robots.md 1.7.
  Limits (hardware, robots.md 1.3): +-2*pi on every joint except the elbow (+-pi, the ROS
  description's artificial limit), pi rad/s on every joint (UR5 manual, 180 deg/s),
  effort 150/150/150/28/28/28 N.m.
  Collision: one axis-aligned box per link, the [MEAS] AABB of the UR collision meshes
  (robots.md 1.6a); the box is tighter than the enclosing capsule for every UR5 link. The
  upper arm is split in two (see there).
  Tool: Robotiq 2F-85 envelope (open fingers, robots.md 4) on the UR adapter, +0.011 m along
  tool0 z. agrt's own <capsule radius length/> element (not in the URDF spec) is allowed in
  <collision>; the kinematics loader strips collision/visual elements before placo sees them.
  Units: m, rad, rad/s, N.m.
-->
<robot name="ur5">
  <link name="base_link">
    <collision>
      <origin xyz="0.0 -0.0182 0.0090" rpy="0 0 0"/>
      <geometry><box size="0.1472 0.1836 0.0240"/></geometry>
    </collision>
  </link>
  <link name="base"/>
  <link name="shoulder_link">
    <collision>
      <origin xyz="0.0 0.0054 0.0016" rpy="0 0 0"/>
      <geometry><box size="0.1189 0.1302 0.1337"/></geometry>
    </collision>
  </link>
  <!-- Two primitives: the single AABB (size 0.1194 0.1338 0.5446, centre z 0.2126) has its
       shoulder-end corners 0.085 m from the lift axis, so it reports table contacts whenever
       the upper arm leans 10-80 deg from vertical. The shoulder end is round (AABB half-width
       = depth below the axis = 0.0597; UR's measured shoulder radius 0.060, robots.md 1.5):
       a y-cylinder r 0.060 over the AABB's y extent, plus the AABB cut at z = 0. -->
  <link name="upper_arm_link">
    <collision>
      <origin xyz="0.0 0.0017 0.0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.0600" length="0.1338"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0002 0.0017 0.24245" rpy="0 0 0"/>
      <geometry><box size="0.1194 0.1338 0.4849"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <collision>
      <origin xyz="0.0003 -0.0013 0.1866" rpy="0 0 0"/>
      <geometry><box size="0.1164 0.1117 0.4893"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <collision>
      <origin xyz="0.0001 0.0900 -0.0048" rpy="0 0 0"/>
      <geometry><box size="0.0775 0.0850 0.1047"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <collision>
      <origin xyz="-0.0001 -0.0048 0.0913" rpy="0 0 0"/>
      <geometry><box size="0.0776 0.1047 0.0842"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <collision>
      <origin xyz="0.0 0.0646 0.0027" rpy="0 0 0"/>
      <geometry><box size="0.0750 0.0345 0.0805"/></geometry>
    </collision>
  </link>
  <link name="ee_link"/>
  <link name="tool0"/>
  <!-- Robotiq 2F-85 base frame (robotiq_85_base_link): +z is the approach axis. -->
  <link name="gripper">
    <collision>
      <origin xyz="0.0 0.0 0.0730" rpy="0 0 0"/>
      <geometry><box size="0.1524 0.0750 0.1527"/></geometry>
    </collision>
  </link>

  <joint name="base_link-base_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 -3.14159265359"/>
  </joint>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.14159265359" effort="150.0"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.57079632679 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.14159265359" effort="150.0"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" velocity="3.14159265359" effort="150.0"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.57079632679 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.14159265359" effort="28.0"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.14159265359" effort="28.0"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.14159265359" effort="28.0"/>
  </joint>
  <joint name="ee_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="ee_link"/>
    <origin xyz="0 0.0823 0" rpy="0 0 1.57079632679"/>
  </joint>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="-1.57079632679 0 0"/>
  </joint>
  <joint name="tool0-gripper_fixed_joint" type="fixed">
    <parent link="tool0"/>
    <child link="gripper"/>
    <origin xyz="0 0 0.011" rpy="0 0 0"/>
  </joint>
</robot>
