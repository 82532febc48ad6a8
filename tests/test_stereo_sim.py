"""The simulator's stereo pair: rectified by construction (right eye 63 mm along the left
camera's x axis, same K), so a table point at depth z has disparity fx * B / z; and the
camera process publishing it next to the RGB-D frame."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from agrt.bus.messages import ArmState, RgbdFrame
from agrt.bus.session import Bus
from agrt.config import load_rig, load_robot
from agrt.errors import ConfigError
from agrt.geometry import inv_T
from agrt.perception.bus_source import BusStereoSource
from drivers.sim_arm import SimArmDriver
from drivers.sim_camera import SimCamera, SimCameraModel


def measured_disparity(left, right, u: int, v: int, d_guess: float, half: int = 5, search: int = 6) -> float:
    """Sub-pixel disparity at left pixel (u, v): SSD of a (2 half + 1)^2 grey patch along row v."""
    gl, gr = left.astype(np.float32).mean(-1), right.astype(np.float32).mean(-1)
    patch = gl[v - half:v + half + 1, u - half:u + half + 1]
    ds = np.arange(int(round(d_guess)) - search, int(round(d_guess)) + search + 1)
    ssd = np.array([((gr[v - half:v + half + 1, u - d - half:u - d + half + 1] - patch) ** 2).sum() for d in ds])
    k = int(np.argmin(ssd))
    assert 0 < k < len(ds) - 1, "minimum at the edge of the search range"
    a, b, c = ssd[k - 1:k + 2]
    return float(ds[k] + 0.5 * (a - c) / (a - 2 * b + c))


@pytest.fixture(scope="module")
def stereo_frame():
    rig = load_rig("ur5_yam")
    model = SimCameraModel(rig, load_robot(rig.perception.robot), load_robot(rig.manipulator.robot), mode="stereo")
    q = model.neck_kin.config.q_home_rad
    z = np.zeros(len(q))
    model.on_neck_state(ArmState("neck", 1, 1_000_000_000, q, z, z, None, "holding"))
    return model, model.frame_at(1_000_000_000)


def test_disparity_of_table_points_is_fx_b_over_z(stereo_frame):
    model, fr = stereo_frame
    assert fr.right is not None and fr.right.shape == fr.rgb.shape and model.baseline_m == 0.063
    fx = model.K[0, 0]
    # A known point on the table top (between the spheres), projected into the left view.
    table = model.rig.table
    z_top_m = table.pose.xyz_m[2] + 0.5 * table.size_m[2]
    T_cam_world = inv_T(fr.T_world_cam)
    p_cam = T_cam_world[:3, :3] @ np.array([0.12, 0.09, z_top_m]) + T_cam_world[:3, 3]
    u, v = (model.K @ p_cam)[:2] / p_cam[2]
    u, v = int(round(u)), int(round(v))
    z_m = float(fr.depth_m[v, u])
    assert abs(z_m - p_cam[2]) < 0.003  # the pixel centre is within a pixel of the point
    assert abs(measured_disparity(fr.rgb, fr.right, u, v, fx * 0.063 / z_m) - fx * 0.063 / z_m) < 0.3
    # And across the table: every sampled textured pixel agrees.
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(30):
        u, v = int(rng.integers(120, 600)), int(rng.integers(40, 330))
        win = fr.depth_m[v - 6:v + 7, u - 6:u + 7]
        smooth = max(np.abs(np.diff(win, 2, axis=0)).max(), np.abs(np.diff(win, 2, axis=1)).max()) < 1e-3
        if win.min() <= 0 or not smooth:  # off the table or across an edge
            continue
        d_true = fx * 0.063 / fr.depth_m[v, u]
        errs.append(measured_disparity(fr.rgb, fr.right, u, v, d_true) - d_true)
    assert len(errs) >= 10 and np.abs(errs).max() < 0.4 and abs(np.median(errs)) < 0.15


def test_sim_camera_mode_is_checked():
    rig = load_rig("ur5_yam")
    with pytest.raises(ConfigError, match="allowed"):
        SimCameraModel(rig, load_robot(rig.perception.robot), load_robot(rig.manipulator.robot), mode="mono")


def test_camera_process_publishes_stereo_next_to_rgbd(bus_cfg):
    rig = load_rig("ur5_yam")
    neck_cfg, manip_cfg = load_robot(rig.perception.robot), load_robot(rig.manipulator.robot)
    drivers = [SimArmDriver(neck_cfg, "neck", bus_cfg, {"spin_s": 0.0001}),
               SimArmDriver(manip_cfg, "manip", bus_cfg, {"spin_s": 0.0001})]
    camera = SimCamera(SimCameraModel(rig, neck_cfg, manip_cfg, mode="both"), bus_cfg, rate_hz=10.0)
    stop = threading.Event()
    threads = [threading.Thread(target=d.start) for d in drivers] + [threading.Thread(target=camera.run, args=(stop,))]
    rgbd: list[RgbdFrame] = []
    tool = None
    try:
        for t in threads:
            t.start()
        tool = Bus(bus_cfg, "runtime")
        tool.subscribe(tool.keys.camera_rgbd(rig.camera.name), RgbdFrame, rgbd.append)
        with BusStereoSource(tool, rig.camera.name) as src:
            frame = src.read(8.0)
            deadline = time.monotonic() + 3.0
            while not any(r.t_exposure_ns == frame.t_exposure_ns for r in rgbd) and time.monotonic() < deadline:
                time.sleep(0.01)
    finally:
        stop.set()
        threads[-1].join(5.0)
        if tool is not None:
            tool.close()
        for t in threads[:-1]:
            t.join(5.0)
        for d in drivers:
            d.close()
    c = rig.camera
    assert frame.left.shape == (c.height_px, c.width_px, 3) and frame.baseline_m == 0.063
    np.testing.assert_allclose(frame.K, c.K())
    twin = next(r for r in rgbd if r.t_exposure_ns == frame.t_exposure_ns)
    np.testing.assert_array_equal(twin.rgb, frame.left)  # the left eye is the RGB-D colour image
    assert not np.array_equal(frame.left, frame.right)
