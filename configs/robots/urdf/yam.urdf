<?xml version="1.0"?>
<!--
  I2RT YAM for agrt, used as the perception arm ("neck") carrying a ZED Mini.
  Authored from facts/robots.md. Kinematic chain: i2rt yam.urdf @ v1.2.4 (robots.md 3.1),
  with the file's raw numbers (1.5708, 3.1415963267949, -3.14159 and the small offsets), so FK
  matches robots.md 3.5 to 1e-6. Joint names joint1..joint6 as in v1.2.4. The i2rt `gripper`
  frame (MJCF link6 mount, child of joint6) is named `flange` here; the tool axis is -z of it.
  Limits: position = the v1.2.4 URDF ranges. The URDF's velocity/effort "1" are Onshape
  placeholders, so velocity/effort here are the Damiao MIT-protocol encoding ranges (DM4340 on
  joints 1-3: 10 rad/s, 28 N.m; DM4310 on joints 4-6: 30 rad/s, 10 N.m; robots.md 3.1), the
  only published bounds; they are not rated speeds - the runtime limits in yam.yaml are far
  below them.
  Collision: one axis-aligned box per link, the [MEAS] AABB of the i2rt visual meshes
  (robots.md 3.4); the box is tighter than the enclosing capsule for every link.
  Camera (replaces the i2rt gripper): a printed adapter on the flange face (flange z = 0, the
  end of link5's housing) and a ZED Mini with its back on the adapter, optical axis along the
  flange tool axis (-z), optical centres 40 mm out (camera 0.0295 m deep, back 7.7 mm behind
  its centre, robots.md 5). Frames: camera_center = zedm_camera_center of the Stereolabs
  description (x forward, y left, z up), zedm_left_optical (x right, y down, z forward).
  Units: m, rad, rad/s, N.m.
-->
<robot name="yam">
  <link name="base">
    <collision>
      <origin xyz="0.0 0.0 0.0366" rpy="0 0 0"/>
      <geometry><box size="0.0700 0.2000 0.0731"/></geometry>
    </collision>
  </link>
  <link name="link1">
    <collision>
      <origin xyz="-0.0315 -0.0030 -0.0092" rpy="0 0 0"/>
      <geometry><box size="0.0630 0.0878 0.0565"/></geometry>
    </collision>
  </link>
  <link name="link2">
    <collision>
      <origin xyz="0.0 -0.0334 0.1320" rpy="0 0 0"/>
      <geometry><box size="0.0620 0.0667 0.3260"/></geometry>
    </collision>
  </link>
  <link name="link3">
    <collision>
      <origin xyz="-0.0299 -0.0349 -0.1210" rpy="0 0 0"/>
      <geometry><box size="0.1227 0.0899 0.3050"/></geometry>
    </collision>
  </link>
  <link name="link4">
    <collision>
      <origin xyz="-0.0404 0.0300 -0.0424" rpy="0 0 0"/>
      <geometry><box size="0.1157 0.0860 0.1198"/></geometry>
    </collision>
  </link>
  <link name="link5">
    <collision>
      <origin xyz="0.0345 0.0 -0.0011" rpy="0 0 0"/>
      <geometry><box size="0.0690 0.0570 0.0691"/></geometry>
    </collision>
  </link>
  <link name="flange"/>
  <!-- Printed adapter: 60 x 60 mm, 32.3 mm from the flange face toward -z, so that the
       camera centre (and both optical centres) lie 40 mm along the tool axis, as the rigs'
       nominal T_pflange_head @ T_head_cam (configs/rigs). -->
  <link name="camera_mount">
    <collision>
      <origin xyz="0.0 0.0 -0.01615" rpy="0 0 0"/>
      <geometry><box size="0.060 0.060 0.0323"/></geometry>
    </collision>
  </link>
  <!-- ZED Mini envelope (robots.md 5): the mesh AABB in the camera_center frame. -->
  <link name="camera_center">
    <collision>
      <origin xyz="0.0071 0.0078 0.0" rpy="0 0 0"/>
      <geometry><box size="0.0295 0.1252 0.0266"/></geometry>
    </collision>
  </link>
  <link name="zedm_left_camera_frame"/>
  <link name="zedm_left_optical"/>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="-2.49777947129965e-07 -9.17402363407408e-13 0.0679999999995413" rpy="0 1.5708 3.1415963267949"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.61799" upper="3.14159" velocity="10.0" effort="28.0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="-0.0455 -0.0339 -0.02" rpy="-1.7953e-16 5.55112e-17 -3.14159"/>
    <axis xyz="3.58252e-15 1 -3.2007e-16"/>
    <limit lower="-8.88178e-16" upper="3.66519" velocity="10.0" effort="28.0"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="4.08431e-07 -0.0688 0.264" rpy="-2.99502e-14 -1.6015e-14 -3.14159"/>
    <axis xyz="4.54273e-15 1 1.04275e-14"/>
    <limit lower="0" upper="3.14159" velocity="10.0" effort="28.0"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="-0.0600003 -0.0688 -0.244999" rpy="2.95536e-14 8.52374e-14 -2.10585e-14"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.69297" upper="1.5708" velocity="30.0" effort="10.0"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="-0.0405003 0.0338995 -0.0739989" rpy="2.73264e-14 -4.32956e-16 -8.32667e-17"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.5708" upper="1.5708" velocity="30.0" effort="10.0"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="flange"/>
    <origin xyz="0.0404996 2.39858e-07 -0.0356" rpy="8.83309e-16 -5.88588e-16 7.69861e-14"/>
    <axis xyz="1.46014e-15 2.40808e-14 -1"/>
    <limit lower="-2.0944" upper="2.0944" velocity="30.0" effort="10.0"/>
  </joint>
  <joint name="flange_to_camera_mount" type="fixed">
    <parent link="flange"/>
    <child link="camera_mount"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <!-- camera x (forward) = -z_flange, camera z (up) = -x_flange; back face on the plate. -->
  <joint name="camera_mount_to_center" type="fixed">
    <parent link="camera_mount"/>
    <child link="camera_center"/>
    <origin xyz="0 0 -0.040" rpy="0 1.5707963267948966 3.141592653589793"/>
  </joint>
  <joint name="camera_center_to_left" type="fixed">
    <parent link="camera_center"/>
    <child link="zedm_left_camera_frame"/>
    <origin xyz="0 0.0315 0" rpy="0 0 0"/>
  </joint>
  <joint name="left_to_left_optical" type="fixed">
    <parent link="zedm_left_camera_frame"/>
    <child link="zedm_left_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
