# Bread insertion (paper IV, Table I): put the golden slice into the FIRST slot of a toaster
# (the one nearer the head). Slot 1 has a red plate on its far wall, starting 2 cm under the
# rim: a camera sees it only from high enough above (the slots are 8 cm deep, 7 cm across).
# The head starts low, to the side, and sees the toaster's walls but not into the slots.
name: bread
description: insert the bread into the first slot of the toaster
fixture:
  pose: {xyz_m: [0.46, -0.12, -0.02]}     # toaster base centre on the table top
  random: {x_m: 0.03, y_m: 0.03}
  parts:
    - {name: toaster_base, xyz_m: [0.0, 0.0, 0.05], size_m: [0.26, 0.22, 0.10], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: toaster_front, xyz_m: [-0.11, 0.0, 0.14], size_m: [0.04, 0.22, 0.08], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: toaster_mid, xyz_m: [0.0, 0.0, 0.14], size_m: [0.04, 0.22, 0.08], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: toaster_back, xyz_m: [0.11, 0.0, 0.14], size_m: [0.04, 0.22, 0.08], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: toaster_side_l, xyz_m: [0.0, 0.095, 0.14], size_m: [0.18, 0.03, 0.08], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: toaster_side_r, xyz_m: [0.0, -0.095, 0.14], size_m: [0.18, 0.03, 0.08], colour_rgb: [0.72, 0.72, 0.75]}
    - {name: slot1_plate, xyz_m: [-0.0225, 0.0, 0.1325], size_m: [0.005, 0.15, 0.055], colour_rgb: [0.85, 0.1, 0.1]}
# the slice centre in slot 1: its bottom 3 cm above the slot floor (fixture frame)
targets:
  - {xyz_m: [-0.055, 0.0, 0.18]}
object:
  name: bread
  size_m: [0.012, 0.10, 0.10]
  colour_rgb: [0.95, 0.75, 0.2]
  start: {xyz_m: [0.30, 0.12, 0.03]}
  # top grasp, TCP 1 cm under the top, tool z down: the gripper envelope (Rizon 4: 15 mm below
  # the TCP) then clears the toaster walls by more than the planner's 10 mm padding at the target
  T_obj_ee: {xyz_m: [0.0, 0.0, 0.04], rpy_rad: [3.141592653589793, 0.0, 0.0]}
  pregrasp: {approach_m: 0.16, lift_m: 0.14, segment_duration_s: 2.0, gripper_settle_s: 0.8}
stages:
  - {name: approach the toaster, radius_m: 0.20, dz_m: 0.30, offset_m: [0.0, 0.0, 0.15]}
  - {name: move near the slot and align, radius_m: 0.02, dz_m: 0.04, offset_m: [0.0, 0.0, 0.12]}
  - {name: insert the bread into the slot, radius_m: 0.012, dz_m: 0.015, final: true, no_contact: true}
policy:
  target_colour_rgb: [0.85, 0.1, 0.1]
  target_z_band_m: [0.08, 0.15]
  target_min_points: 15
  target_from_points_m: [-0.0325, 0.0, 0.0]
  target_z_m: 0.16
  safe_z_m: 0.23
  nominal_target_m: [0.405, -0.12, 0.16]
  approach_m: [0.30, 0.10, 0.27]
  align_dz_m: 0.12
  speed_m_s: 0.08
  tol_m: 0.012
  descend_box_m: [0.02, 0.04]
  orbit_axis_head: [-1.0, 0.0, 0.0]
  orbit_radius_m: 0.45
  orbit_rate_rad_s: 0.4
  reveal_views: 4
max_duration_s: 40.0

neck_home_rad: [-0.6474, 1.5555, 0.2508, 0.7365, -0.4256, -0.2577]
