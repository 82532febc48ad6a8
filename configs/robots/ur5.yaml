# Universal Robots UR5 (e-series control, 500 Hz RTDE) with a Robotiq 2F-85.
# Kinematics/limits/collision: urdf/ur5.urdf (facts/robots.md §1, §4). Joint order below is
# agrt's joint order everywhere (bus, plans, logs).
name: ur5
urdf: urdf/ur5.urdf
base_link: base_link        # T_world_base is the pose of this link (UR "base" = base_link rotated pi about z)
flange_link: tool0          # z out of the flange (UR controller all-zeros TCP)
# Runtime limits, inside the hardware limits (URDF: +-2pi, elbow +-pi, pi rad/s):
# - position: hardware range less 0.08 rad (~4.6 deg) so that clamping/deceleration never
#   reaches the controller's own protective stop.
# - velocity: 1.6 rad/s shoulder/elbow, 2.0 rad/s wrist (~50/65 % of the 3.14 rad/s hardware
#   limit): the policy's object speeds (<0.5 m/s) need less; the margin is for tracking.
# - acceleration (not published, robots.md §1.3): 4.0 rad/s^2, ~3x the UR script movej
#   default (1.4 rad/s^2), reaches full speed in ~0.4 s; 8.0 rad/s^2 on the light wrist.
# - jerk (not published): 160.0/320.0 rad/s^3 (wrist second), i.e. full acceleration in 25 ms. A
#   0.1 s ramp (the first choice) made the streamer a low-pass filter of ~0.3 s that lagged
#   chunk corrections by centimetres; 25 ms still keeps every setpoint step smooth.
joints:
  - {name: shoulder_pan_joint,  position_rad: [-6.2, 6.2], velocity_rad_s: 1.6, acceleration_rad_s2: 4.0, jerk_rad_s3: 160.0}
  - {name: shoulder_lift_joint, position_rad: [-6.2, 6.2], velocity_rad_s: 1.6, acceleration_rad_s2: 4.0, jerk_rad_s3: 160.0}
  - {name: elbow_joint,         position_rad: [-3.06, 3.06], velocity_rad_s: 1.6, acceleration_rad_s2: 4.0, jerk_rad_s3: 160.0}
  - {name: wrist_1_joint,       position_rad: [-6.2, 6.2], velocity_rad_s: 2.0, acceleration_rad_s2: 8.0, jerk_rad_s3: 320.0}
  - {name: wrist_2_joint,       position_rad: [-6.2, 6.2], velocity_rad_s: 2.0, acceleration_rad_s2: 8.0, jerk_rad_s3: 320.0}
  - {name: wrist_3_joint,       position_rad: [-6.2, 6.2], velocity_rad_s: 2.0, acceleration_rad_s2: 8.0, jerk_rad_s3: 320.0}
# Home: in the rig placement (base at world (0.30, -0.40, -0.02), yaw +90 deg) the TCP is at
# world (0.300, 0.000, 0.250) pointing straight down, tool0 at z 0.402; elbow up, wrist_2 at
# -pi/2 (no wrist singularity; smallest Jacobian singular value 0.24); collision-free.
home_rad: [-0.2764, -1.8133, 1.8068, -1.5643, -1.5708, -0.2764]
# T_flange_ee: Robotiq pad centre. 0.011 m adapter + 0.1408 m (pad-centre formula at 50 mm
# opening, robots.md §4) = 0.152 m along tool0 z.
tcp: {xyz_m: [0.0, 0.0, 0.152], rpy_rad: [0.0, 0.0, 0.0]}
gripper: {kind: robotiq_2f85, open_width_m: 0.085, max_speed_m_s: 0.15}
# The simulator shares two cores with the runtime, camera and streamer in a dry run: it may
# sample a setpoint up to 60 ms after its time before it stops (hardware drivers: 30 ms).
driver: {kind: sim, params: {extrapolate_max_s: 0.06}}
native_rate_hz: 500
collision:
  padding_m: 0.01
  # Self-collision pairs that the one-box-per-link envelopes report although the real links
  # cannot touch (sampled over random in-limit configurations with zero padding):
  # - forearm vs wrist_2: the forearm box's end overlaps wrist_2's box at ~90 % of wrist_1
  #   angles; wrist_2 only spins about the wrist_1 axis at the forearm's end.
  # - wrist_1 vs wrist_3: box corners overlap at ~30 % of wrist_2 angles; the two housings are
  #   coaxial cylinders on either side of wrist_2.
  # base_link vs upper_arm stays checked: it fires only with the upper arm pointing down.
  ignore_pairs:
    - [forearm_link, wrist_2_link]
    - [wrist_1_link, wrist_3_link]
