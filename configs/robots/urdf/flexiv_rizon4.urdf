<?xml version="1.0"?>
<!--
  Flexiv Rizon 4 for agrt (kinematics + primitive collision), authored from facts/robots.md.
  Kinematic chain: flexiv_rdk v1.7 flexiv_Rizon4_kinematics.urdf (robots.md 2.1), including the
  current joint7 offset (-0.015, 0.073, 0.11); FK of `flange` matches the v1.7 table of
  robots.md 2.5. Verify the joint7 offset on the real robot (robots.md 6.1).
  Limits (hardware, robots.md 2.1): the URDF "hard" position limits (soft limits + 5 deg),
  velocities 120/120/140/140/280/280/280 deg/s, efforts 123/123/64/64/39/39/39 N.m.
  Collision: one axis-aligned box per link, the [MEAS] AABB of the RDK v1.7 collision meshes
  (robots.md 2.4); the box is tighter than the enclosing capsule for every link.
  Tool: a generic parallel gripper (agrt's own envelope, not a vendor number): a Robotiq
  2F-85-class gripper with its 10 mm flange adapter, fingers open. Box in the flange frame
  spanning x +-0.078 (open fingers plus knuckles), y +-0.040, z 0.000 .. 0.170 (adapter 0.010 +
  body/fingers 0.160, robots.md 4 gives 0.160 m flange-to-fingertip for the 2F-85 on a UR).
  Units: m, rad, rad/s, N.m.
-->
<robot name="flexiv_rizon4">
  <link name="base_link">
    <collision>
      <origin xyz="0.0 -0.0004 0.0732" rpy="0 0 0"/>
      <geometry><box size="0.1664 0.1656 0.1512"/></geometry>
    </collision>
  </link>
  <link name="link1">
    <collision>
      <origin xyz="-0.0002 -0.0007 0.1359" rpy="0 0 0"/>
      <geometry><box size="0.1228 0.1255 0.2719"/></geometry>
    </collision>
  </link>
  <link name="link2">
    <collision>
      <origin xyz="0.0 0.0364 0.0695" rpy="0 0 0"/>
      <geometry><box size="0.1229 0.1062 0.2612"/></geometry>
    </collision>
  </link>
  <link name="link3">
    <collision>
      <origin xyz="-0.0098 0.0024 0.1199" rpy="0 0 0"/>
      <geometry><box size="0.1205 0.1065 0.2399"/></geometry>
    </collision>
  </link>
  <link name="link4">
    <collision>
      <origin xyz="-0.0109 0.0281 0.0700" rpy="0 0 0"/>
      <geometry><box size="0.1233 0.1100 0.2402"/></geometry>
    </collision>
  </link>
  <link name="link5">
    <collision>
      <origin xyz="0.0 -0.0022 0.1199" rpy="0 0 0"/>
      <geometry><box size="0.1000 0.1054 0.2399"/></geometry>
    </collision>
  </link>
  <link name="link6">
    <collision>
      <origin xyz="0.0284 0.0618 0.0539" rpy="0 0 0"/>
      <geometry><box size="0.1562 0.1251 0.2103"/></geometry>
    </collision>
  </link>
  <link name="link7">
    <collision>
      <origin xyz="0.0 -0.0008 0.0405" rpy="0 0 0"/>
      <geometry><box size="0.0991 0.0995 0.0810"/></geometry>
    </collision>
  </link>
  <link name="flange"/>
  <link name="gripper">
    <collision>
      <origin xyz="0.0 0.0 0.085" rpy="0 0 0"/>
      <geometry><box size="0.156 0.080 0.170"/></geometry>
    </collision>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.0 0.0 0.155" rpy="0.0 0.0 -3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8798" upper="2.8798" velocity="2.0944" effort="123"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.0 0.03 0.21" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.3562" upper="2.3562" velocity="2.0944" effort="123"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.0 0.035 0.205" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="2.4435" effort="64"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="-0.02 -0.03 0.19" rpy="0.0 0.0 -3.141592653589793"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.9548" upper="2.7751" velocity="2.4435" effort="64"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="-0.02 0.025 0.195" rpy="0.0 0.0 -3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.0 0.03 0.19" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.4835" upper="4.6251" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="-0.015 0.073 0.11" rpy="0.0 -1.5707963478683205 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="4.8869" effort="39"/>
  </joint>
  <joint name="link7_to_flange" type="fixed">
    <parent link="link7"/>
    <child link="flange"/>
    <origin xyz="0.0 0.0 0.081" rpy="0.0 0.0 -3.141592653589793"/>
  </joint>
  <joint name="flange_to_gripper" type="fixed">
    <parent link="flange"/>
    <child link="gripper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
