# I2RT YAM (6-DoF, Damiao CAN motors, MIT-mode PD at 250 Hz) as the perception arm ("neck")
# carrying a ZED Mini on a printed mount. Kinematics/collision: urdf/yam.urdf (robots.md §3, §5).
name: yam
urdf: urdf/yam.urdf
base_link: base
flange_link: flange         # i2rt `gripper` frame; the camera looks along -z of it
# Runtime limits, inside the hardware limits:
# - position: the i2rt v1.2.4 URDF ranges less 0.05 rad (~3 deg) at each end.
# - velocity: 2.0 rad/s (3.0 on the wrist). Human head rotation while working is mostly
#   < 1-2 rad/s; the motors' encoding ranges (10 / 30 rad/s) are not rated speeds.
# - acceleration (not published): 6.0 rad/s^2 (10 wrist) - a light arm (4.3 kg) with a
#   0.1 kg payload; enough to follow head motion, low enough to keep the image sharp.
# - jerk (not published): 240.0/400.0 rad/s^3 (wrist second), i.e. full acceleration in 25 ms. A
#   0.1 s ramp (the first choice) made the streamer a low-pass filter of ~0.3 s that lagged
#   chunk corrections by centimetres; 25 ms still keeps every setpoint step smooth.
joints:
  - {name: joint1, position_rad: [-2.568, 3.0916], velocity_rad_s: 2.0, acceleration_rad_s2: 6.0, jerk_rad_s3: 240.0}
  - {name: joint2, position_rad: [0.05, 3.6152], velocity_rad_s: 2.0, acceleration_rad_s2: 6.0, jerk_rad_s3: 240.0}
  - {name: joint3, position_rad: [0.05, 3.0916], velocity_rad_s: 2.0, acceleration_rad_s2: 6.0, jerk_rad_s3: 240.0}
  - {name: joint4, position_rad: [-1.643, 1.5208], velocity_rad_s: 3.0, acceleration_rad_s2: 10.0, jerk_rad_s3: 400.0}
  - {name: joint5, position_rad: [-1.5208, 1.5208], velocity_rad_s: 3.0, acceleration_rad_s2: 10.0, jerk_rad_s3: 400.0}
  - {name: joint6, position_rad: [-2.0444, 2.0444], velocity_rad_s: 3.0, acceleration_rad_s2: 10.0, jerk_rad_s3: 400.0}
# Home: in the rig placement (base at world (-0.35, 0.05, 0.20), yaw 0) the left optical
# frame (URDF zedm_left_optical, flange (0, -0.0315, -0.040)) is at world (-0.091, 0.072, 0.342)
# looking 45 deg down, its axis meeting the table plane z = 0 at (0.25, 0.10); image upright.
home_rad: [-0.0682, 1.2314, 0.5208, -0.0805, -0.1068, -0.1074]
# The camera optical centre is not the TCP (the camera pose comes from the rig's
# T_pflange_head @ T_head_cam); the TCP stays at the flange.
tcp: {xyz_m: [0.0, 0.0, 0.0], rpy_rad: [0.0, 0.0, 0.0]}
gripper: {kind: none}
# The simulator shares two cores with the runtime, camera and streamer in a dry run: it may
# sample a setpoint up to 60 ms after its time before it stops (hardware drivers: 30 ms).
driver: {kind: sim, params: {extrapolate_max_s: 0.06}}
native_rate_hz: 250
collision:
  padding_m: 0.01
  # Self-collision pairs that the one-box-per-link envelopes (visual-mesh AABBs) report
  # although the links cannot touch (sampled over random in-limit configurations, zero padding):
  # - base vs link2: link2's box corners at the joint2 axis dip into the base box at some
  #   joint2 angles (also at home, 2.5 mm); the shoulder motor sits between them.
  # - link3 vs link5: link3's box (forearm + joint4 housing) encloses link5's sweep whenever
  #   joint4 < 0, inside the joint4 range that the hardware allows.
  # - link4 vs camera_mount: the adapter starts at the flange face, 7 mm under the wrist
  #   fork's box; any joint5 angle but 0 overlaps it.
  # link4 vs camera_center and link3 vs camera_mount stay checked (real in folded wrists).
  ignore_pairs:
    - [base, link2]
    - [link3, link5]
    - [link4, camera_mount]
