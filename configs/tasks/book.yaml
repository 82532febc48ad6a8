# Book placement (paper IV, Table I): put the blue book into the one empty slot of a shelf that
# holds three books. The shelf opens towards -x (the head's side; parts below are in the
# fixture frame, where it opens towards -y); the head starts on the +y side, facing the shelf's
# side wall, which hides the slots. Each slot has a yellow patch on the back wall that only an
# empty slot shows, and only to a camera in front of the shelf (the books are deep).
name: book
description: place the book into the empty slot of the shelf
fixture:
  pose: {xyz_m: [0.53, -0.03, -0.02], rpy_rad: [0.0, 0.0, -1.5707963267948966]}  # floor centre
  random: {x_m: 0.03, y_m: 0.03}
  parts:
    - {name: shelf_floor, xyz_m: [0.0, 0.0, 0.01], size_m: [0.46, 0.30, 0.02], colour_rgb: [0.45, 0.28, 0.12]}
    - {name: shelf_back, xyz_m: [0.0, 0.16, 0.14], size_m: [0.46, 0.02, 0.28], colour_rgb: [0.45, 0.28, 0.12]}
    - {name: shelf_side_l, xyz_m: [-0.22, 0.0, 0.14], size_m: [0.02, 0.30, 0.28], colour_rgb: [0.45, 0.28, 0.12]}
    - {name: shelf_side_r, xyz_m: [0.22, 0.0, 0.14], size_m: [0.02, 0.30, 0.28], colour_rgb: [0.45, 0.28, 0.12]}
    # one yellow patch per slot on the back wall, narrower than a shelf book (which covers it)
    # and wider than the carried book (so it still shows on both sides of it once inserted)
    - {name: patch_0, xyz_m: [-0.135, 0.1475, 0.065], size_m: [0.05, 0.005, 0.08], colour_rgb: [0.95, 0.85, 0.10]}
    - {name: patch_1, xyz_m: [-0.045, 0.1475, 0.065], size_m: [0.05, 0.005, 0.08], colour_rgb: [0.95, 0.85, 0.10]}
    - {name: patch_2, xyz_m: [0.045, 0.1475, 0.065], size_m: [0.05, 0.005, 0.08], colour_rgb: [0.95, 0.85, 0.10]}
    - {name: patch_3, xyz_m: [0.135, 0.1475, 0.065], size_m: [0.05, 0.005, 0.08], colour_rgb: [0.95, 0.85, 0.10]}
    - {name: book_0, xyz_m: [-0.135, 0.01, 0.095], size_m: [0.06, 0.27, 0.15], colour_rgb: [0.75, 0.15, 0.15], absent_at_target: 0}
    - {name: book_1, xyz_m: [-0.045, 0.01, 0.095], size_m: [0.06, 0.27, 0.15], colour_rgb: [0.15, 0.6, 0.2], absent_at_target: 1}
    - {name: book_2, xyz_m: [0.045, 0.01, 0.095], size_m: [0.06, 0.27, 0.15], colour_rgb: [0.55, 0.2, 0.6], absent_at_target: 2}
    - {name: book_3, xyz_m: [0.135, 0.01, 0.095], size_m: [0.06, 0.27, 0.15], colour_rgb: [0.75, 0.15, 0.15], absent_at_target: 3}
# the carried book's centre in an empty slot, 3 cm above the floor (fixture frame)
targets:
  - {xyz_m: [-0.135, 0.045, 0.14]}
  - {xyz_m: [-0.045, 0.045, 0.14]}
  - {xyz_m: [0.045, 0.045, 0.14]}
  - {xyz_m: [0.135, 0.045, 0.14]}
object:
  name: book
  size_m: [0.15, 0.03, 0.18]
  colour_rgb: [0.1, 0.3, 0.9]
  start: {xyz_m: [0.15, -0.10, 0.07]}
  # top grasp, TCP 2 cm under the top, tool z down
  T_obj_ee: {xyz_m: [0.0, 0.0, 0.07], rpy_rad: [3.141592653589793, 0.0, 0.0]}
  pregrasp: {approach_m: 0.08, lift_m: 0.12, segment_duration_s: 1.2, gripper_settle_s: 0.8}
stages:
  - {name: approach the shelf, radius_m: 0.20, dz_m: 0.35}
  - {name: insert the book into the empty space, radius_m: 0.025, dz_m: 0.06}
  - {name: complete placement without collision, radius_m: 0.015, dz_m: 0.02, final: true, no_contact: true}
policy:
  target_colour_rgb: [0.95, 0.85, 0.10]
  target_z_band_m: [0.0, 0.11]
  target_min_points: 15
  # the patch is 0.1025 m behind the target; aim 3.5 mm short of that: stereo spreads the x
  # estimate over about +-7 mm, and behind the book only 5 mm is left before the planner's
  # padding reaches the patch (in front, the stage-3 radius leaves 15 mm)
  target_from_points_m: [-0.106, 0.0, 0.0]
  descend_box_m: [0.08, 0.02]
  hold_align_height: true
  object_edge: [-1, 0]  # seen from the shelf's front (-x): its near edge is sharp (see the spec)
  target_width_m: 0.05
  target_x_quantile: 0.8
  target_z_m: 0.12
  nominal_target_m: [0.575, 0.015, 0.12]
  approach_m: [0.22, -0.08, 0.27]
  align_dz_m: 0.15
  speed_m_s: 0.08
  tol_m: 0.015
  orbit_axis_head: [0.0, -0.898, -0.44]
  orbit_radius_m: 0.55
  orbit_rate_rad_s: 0.4
  orbit_lift_m_s: 0.06
max_duration_s: 40.0
# head at (-0.08, 0.26, 0.36) looking at (0.40, -0.05, 0.08): the books and the side wall hide the slots
neck_home_rad: [0.8441, 1.673, 0.9718, -0.5677, 1.0918, 1.2333]
