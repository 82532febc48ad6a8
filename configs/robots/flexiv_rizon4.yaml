# Flexiv Rizon 4 (7-DoF), RDK <= 2.0 NRT joint-position streaming at 100 Hz, with a generic
# parallel gripper. Kinematics/limits/collision: urdf/flexiv_rizon4.urdf (robots.md §2).
name: flexiv_rizon4
urdf: urdf/flexiv_rizon4.urdf
base_link: base_link
flange_link: flange         # z out of the flange
# Runtime limits, inside the hardware limits:
# - position: the controller's soft limits (robots.md §2.1) less 0.05 rad (~3 deg); the URDF
#   carries the hard limits (soft + 5 deg).
# - velocity: ~70 % of the hardware limit on joints 1-4 (1.5/1.5/1.7/1.7 rad/s) and ~50 %
#   on the wrist (2.4 rad/s); all above the RDK's minimum settable normal limit 0.8727.
# - acceleration (not published, robots.md §2.1): 3.0 rad/s^2, the RDK NRT examples' max_acc;
#   5.0 rad/s^2 on the wrist (lighter links, as Flexiv's Cartesian "safe" 5.0 rad/s^2).
# - jerk (not published): 120.0/200.0 rad/s^3 (wrist second), i.e. full acceleration in 25 ms. A
#   0.1 s ramp (the first choice) made the streamer a low-pass filter of ~0.3 s that lagged
#   chunk corrections by centimetres; 25 ms still keeps every setpoint step smooth.
joints:
  - {name: joint1, position_rad: [-2.7425, 2.7425], velocity_rad_s: 1.5, acceleration_rad_s2: 3.0, jerk_rad_s3: 120.0}
  - {name: joint2, position_rad: [-2.2189, 2.2189], velocity_rad_s: 1.5, acceleration_rad_s2: 3.0, jerk_rad_s3: 120.0}
  - {name: joint3, position_rad: [-2.9171, 2.9171], velocity_rad_s: 1.7, acceleration_rad_s2: 3.0, jerk_rad_s3: 120.0}
  - {name: joint4, position_rad: [-1.8175, 2.6378], velocity_rad_s: 1.7, acceleration_rad_s2: 3.0, jerk_rad_s3: 120.0}
  - {name: joint5, position_rad: [-2.9171, 2.9171], velocity_rad_s: 2.4, acceleration_rad_s2: 5.0, jerk_rad_s3: 200.0}
  - {name: joint6, position_rad: [-1.3463, 4.4879], velocity_rad_s: 2.4, acceleration_rad_s2: 5.0, jerk_rad_s3: 200.0}
  - {name: joint7, position_rad: [-2.9171, 2.9171], velocity_rad_s: 2.4, acceleration_rad_s2: 5.0, jerk_rad_s3: 200.0}
# Home: in the rig placement (base at world (0.30, -0.40, -0.02), yaw +90 deg) the TCP is at
# world (0.300, 0.050, 0.250) pointing straight down, flange at z 0.405; every joint >= 0.43 rad
# from its limit (joint4 is the closest); collision-free.
home_rad: [-0.2555, -0.0901, 0.4987, 2.2102, -0.0570, 0.7178, 0.2790]
# T_flange_ee: between the fingertip pads of the generic gripper: 0.010 m adapter +
# 0.145 m to the pad centre (box envelope ends at 0.170 m; see the URDF header).
tcp: {xyz_m: [0.0, 0.0, 0.155], rpy_rad: [0.0, 0.0, 0.0]}
gripper: {kind: flexiv, open_width_m: 0.085, max_speed_m_s: 0.1}
# The simulator shares two cores with the runtime, camera and streamer in a dry run: it may
# sample a setpoint up to 60 ms after its time before it stops (hardware drivers: 30 ms).
driver: {kind: sim, params: {extrapolate_max_s: 0.06}}
native_rate_hz: 100
collision:
  padding_m: 0.01
  # No structural false positives with zero self-padding: every non-adjacent pair that
  # collides in random in-limit configurations does so only in folded poses (e.g. link5 vs
  # link7 for joint6 > 2.8 rad), so all stay checked.
  ignore_pairs: []
