# UR5 (manipulation) + I2RT YAM (perception arm / neck) on one table.
# world = table frame of the three spheres (origin at sphere b1, z up, table top z = -0.02 m).
name: ur5_yam
bus:
  rig_id: ur5_yam
  base_port: 7447
manipulator:
  robot: ur5
  T_world_base: {xyz_m: [0.30, -0.40, -0.02], rpy_rad: [0.0, 0.0, 1.5707963267948966]}
perception:
  robot: yam
  # Nominal placement on a 0.22 m pedestal; replaced by the sphere calibration when it runs.
  T_world_base: {xyz_m: [-0.35, 0.05, 0.20], rpy_rad: [0.0, 0.0, 0.0]}
  # 3D-printed adapter: head frame 3 cm along the flange's tool axis (-z of the YAM flange);
  # head axes follow the camera convention (x right, y down, z forward).
  T_pflange_head: {xyz_m: [0.0, 0.0, -0.03], rpy_rad: [3.141592653589793, 0.0, 1.5707963267948966]}
  # Hand-eye: left rectified camera in the head frame.
  T_head_cam: {xyz_m: [-0.0315, 0.0, 0.01], rpy_rad: [0.0, 0.0, 0.0]}
  # Shows all three spheres (the home pose looks past b0/b1): used for the first-frame calibration.
  q_calib_rad: [0.056, 0.875, 0.705, -0.744, 0.173, -0.107]
camera:
  name: head
  kind: stereo            # stereo pair -> depth estimator (sim_rgbd: simulator depth shortcut)
  baseline_m: 0.063       # ZED Mini
  width_px: 672
  height_px: 376
  fx_px: 360.0
  fy_px: 360.0
  cx_px: 336.0
  cy_px: 188.0
  rate_hz: 5.0             # frames processed per second (the runtime observes every 0.4 s)
  latency_s: 0.0
depth:
  kind: sgbm
  # 3-way SGBM with OpenCV's internal left-right check: as accurate as the explicit check at
  # about half the cost (tools/bench_depth.py). Caveat measured with OpenCV 5.1: in 3-way mode
  # disp12MaxDiff -1/0/1 give identical output, so the internal check has no visible effect;
  # the uniqueness ratio and speckle filter are what reject bad matches here. Row pairs merged (row_step 2: half the matching
  # work, disparity precision is horizontal) and frames wider than 700 px matched at half width:
  # 2.9 mm median world error at 0.5-0.8 m at VGA and 720p (2.6 / 1.4 mm without);
  # tools/bench_perception.py.
  params: {mode: 3way, lr_check: internal, min_depth_m: 0.25, max_depth_m: 1.5, max_width_px: 700, row_step: 2}
spheres:
  radius_m: 0.02
  colour_rgb: [1.0, 0.45, 0.0]
  centres_world_m: [[0.0, 0.18, 0.0], [0.0, 0.0, 0.0], [0.25, 0.0, 0.0]]
table:
  name: table
  pose: {xyz_m: [0.30, 0.05, -0.045]}
  size_m: [1.2, 1.0, 0.05]
  colour_rgb: [0.55, 0.45, 0.35]
obstacles:
  - name: neck_pedestal
    pose: {xyz_m: [-0.35, 0.05, 0.085]}
    size_m: [0.12, 0.12, 0.20]
workspace:
  min_m: [-0.2, -0.4, -0.2]
  max_m: [0.7, 0.5, 0.6]
task:
  name: box_place
  object_size_m: [0.05, 0.05, 0.12]
  object_colour_rgb: [0.1, 0.3, 0.9]
  T_world_obj_start: {xyz_m: [0.35, 0.15, 0.04]}
  # Top grasp: TCP 3 cm below the box top, tool z pointing down.
  T_obj_ee: {xyz_m: [0.0, 0.0, 0.03], rpy_rad: [3.141592653589793, 0.0, 0.0]}
  pregrasp: {approach_m: 0.10, lift_m: 0.10, segment_duration_s: 2.0}
  termination_debounce_steps: 3
  max_duration_s: 60.0
