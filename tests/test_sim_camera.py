"""The simulated camera over a real zenoh loopback session, posed by simulated arms."""

from __future__ import annotations

import threading
import time

import numpy as np

from agrt.bus.messages import RgbdFrame
from agrt.bus.session import Bus
from agrt.config import load_rig, load_robot
from drivers.sim_arm import SimArmDriver
from drivers.sim_camera import SimCamera, SimCameraModel
from drivers.sim_log import read_jsonl


def test_camera_publishes_frames_posed_by_the_neck_state(bus_cfg, tmp_path):
    rig = load_rig("ur5_yam")
    neck_cfg, manip_cfg = load_robot(rig.perception.robot), load_robot(rig.manipulator.robot)
    drivers = [SimArmDriver(neck_cfg, "neck", bus_cfg, {"spin_s": 0.0001}),
               SimArmDriver(manip_cfg, "manip", bus_cfg, {"spin_s": 0.0001})]
    model = SimCameraModel(rig, neck_cfg, manip_cfg)
    camera = SimCamera(model, bus_cfg, rate_hz=20.0, log_path=tmp_path / "camera.jsonl")
    stop = threading.Event()
    threads = [threading.Thread(target=d.start) for d in drivers]
    threads.append(threading.Thread(target=camera.run, args=(stop,)))
    frames: list[RgbdFrame] = []
    tool = None
    try:
        for t in threads:
            t.start()
        tool = Bus(bus_cfg, "tool")
        tool.subscribe(tool.keys.camera_rgbd(rig.camera.name), RgbdFrame, frames.append)
        deadline = time.monotonic() + 8.0
        while len(frames) < 3 and time.monotonic() < deadline:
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
    assert len(frames) >= 3
    f = frames[-1]
    c = rig.camera
    assert f.rgb.shape == (c.height_px, c.width_px, 3) and f.depth_m.shape == (c.height_px, c.width_px)
    np.testing.assert_allclose(f.K, c.K())
    assert (f.depth_m > 0).mean() > 0.5
    dt = np.diff([fr.t_exposure_ns for fr in frames]) / 1e9
    assert np.all(dt > 0) and np.allclose(dt / 0.05, np.round(dt / 0.05), atol=1e-4)  # on the 20 Hz grid
    lines = [x for x in read_jsonl(tmp_path / "camera.jsonl") if x["type"] == "frame"]
    last = next(x for x in lines if x["t_exposure_ns"] == f.t_exposure_ns)
    T_expected = model.neck_kin.fk(neck_cfg.q_home_rad) @ model.T_pflange_cam
    np.testing.assert_allclose(np.array(last["T_world_cam"]), T_expected, atol=1e-9)
    assert not last["pose_stale"] and not last["attached"]
