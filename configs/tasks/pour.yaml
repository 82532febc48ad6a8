# Occluded distant water pouring (paper IV, Table I): carry the teapot over a screen, hold it
# above the cup (on a cabinet behind the screen, anywhere along it) and tilt it to pour. The
# head starts low: the screen hides the cup until the head rises and looks down over it.
# World x grows away from the head; the screen is a plane of constant x. The teapot tilts
# towards +y, away from the manipulator's base (y = -0.40): tilting towards the base folds a
# Rizon 4 into link2/link6 and link5/link7 self-collisions at 0.8 rad (docs/tasks.md).
name: pour
description: pass the screen, align the teapot's spout above the cup and pour
fixture:
  pose: {xyz_m: [0.57, -0.01, -0.02]}      # cabinet base centre on the table top
  random: {x_m: 0.02, y_m: 0.02}
  parts:
    - {name: cabinet, xyz_m: [0.0, 0.0, 0.03], size_m: [0.16, 0.26, 0.06], colour_rgb: [0.3, 0.3, 0.45]}
    - {name: screen, xyz_m: [-0.14, 0.0, 0.10], size_m: [0.01, 0.40, 0.20], colour_rgb: [0.85, 0.85, 0.8]}
    # the cup moves with the target: 5.8 cm towards +y of the teapot's centre (where the spout
    # is at a -1 rad tilt), 16 cm below it
    - {name: cup, xyz_m: [0.0, 0.058, -0.16], size_m: [0.07, 0.07, 0.08], colour_rgb: [0.85, 0.1, 0.1], frame: target}
# the teapot's centre when pouring (fixture frame): spout above the cup, 12 cm over its rim
targets:
  - {xyz_m: [0.0, -0.058, 0.26]}
target_random: {x_m: 0.02, y_m: 0.06}
object:
  name: teapot
  size_m: [0.06, 0.06, 0.10]
  colour_rgb: [0.2, 0.7, 0.3]
  start: {xyz_m: [0.30, 0.12, 0.03]}
  # top grasp, TCP 2 cm under the lid, tool z down
  T_obj_ee: {xyz_m: [0.0, 0.0, 0.03], rpy_rad: [3.141592653589793, 0.0, 0.0]}
  pregrasp: {approach_m: 0.16, lift_m: 0.14, segment_duration_s: 2.0, gripper_settle_s: 0.8}
  spout_obj_m: [0.0, 0.03, 0.05]
stages:
  - {name: pass the screen, radius_m: 1.0, dz_m: 1.0, beyond_x_m: 0.46}
  - {name: tilt above the cabinet and align with the cup, offset_m: [0.0, 0.058, 0.0], radius_m: 0.03, dz_m: 0.06, point: spout, min_tilt_rad: 0.3}
  - {name: pour water into the cup, offset_m: [0.0, 0.058, 0.0], radius_m: 0.02, dz_m: 0.04, point: spout, min_tilt_rad: 0.85, final: true, no_contact: true}
policy:
  target_colour_rgb: [0.85, 0.1, 0.1]
  target_z_band_m: [0.03, 0.14]
  target_min_points: 15
  target_top_m: 0.01
  target_from_points_m: [0.0, -0.058, 0.0]
  target_z_m: 0.24
  nominal_target_m: [0.57, -0.068, 0.24]
  approach_m: [0.30, 0.10, 0.32]
  align_dz_m: 0.08
  safe_z_m: 0.26
  tilt_rad: -1.0
  speed_m_s: 0.05  # Rizon 4: the wrist passes near a singularity on the way to the cup (0.08: 2.5 rad/s on joints 4, 6)
  tol_m: 0.015
  descend_box_m: [0.03, 0.03]
  orbit_axis_head: [-1.0, 0.0, 0.0]
  orbit_radius_m: 0.7
  orbit_rate_rad_s: 0.3
  reveal_views: 4
max_duration_s: 40.0
neck_home_rad: [-0.7752, 1.1424, 0.2778, 0.3535, -0.6259, -0.3175]
