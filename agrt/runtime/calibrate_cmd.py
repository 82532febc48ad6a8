"""``agrt calibrate``: solve T_world_pbase from a live or recorded stereo frame, print the
residuals, save the result. Moves nothing: put the neck where it sees the three spheres."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrt import timing
from agrt.bus.session import Bus
from agrt.config import load_rig
from agrt.errors import AgrtError, PerceptionError
from agrt.geometry import pose_error
from agrt.perception.calibration import calibrate, camera_in_pbase
from agrt.runtime.assemble import build_arms
from agrt.runtime.peers import PeerWatch


def _live_frame(rig, timeout_s: float):
    """(stereo frame, q_neck at its exposure) from the bus: camera and neck driver running."""
    from agrt.perception.bus_source import BusStereoSource

    with Bus(rig.bus, "tool") as bus:
        peers = PeerWatch(bus, ["neck"], rig.drivers.state_timeout_s)
        src = BusStereoSource(bus, rig.camera.name)
        deadline = timing.monotonic_s() + timeout_s
        while "neck" not in peers.states and timing.monotonic_s() < deadline:
            timing.sleep_s(0.02)
        if "neck" not in peers.states:
            raise AgrtError(f"no state from the neck driver within {timeout_s} s (rig '{rig.name}')")
        frame = src.read(timeout_s)
        timing.sleep_s(0.05)  # states after the exposure, for interpolation
        t_exp = frame.t_exposure_ns - int(rig.camera.latency_s * 1e9)
        return frame, peers.history["neck"].at(t_exp)


def _recorded_frame(path: Path, q_neck: list[float] | None):
    from agrt.perception.recording import RecordingSource

    if q_neck is None:
        raise AgrtError("--recording needs --q-neck-rad: the neck joint state at the first frame "
                        "(recordings hold images only)")
    with RecordingSource(path, speed=None) as src:
        return src.read(5.0), np.asarray(q_neck, float)


def run_calibrate(robot: str, rig_path: str | None, out: Path, recording: Path | None,
                  q_neck: list[float] | None, timeout_s: float = 10.0, say=print) -> int:
    rig = load_rig(rig_path, manipulator=robot) if rig_path else load_rig(None, manipulator=robot)
    kin = build_arms(rig)
    frame, q = _recorded_frame(recording, q_neck) if recording else _live_frame(rig, timeout_s)
    if q.shape != (kin["neck"].config.dof,):
        raise PerceptionError(f"--q-neck-rad needs {kin['neck'].config.dof} values, got {q.size}")
    T_pbase_cam = camera_in_pbase(kin["neck"], q, rig.perception)
    res = calibrate(frame.validate(), T_pbase_cam, rig.spheres, rig.calibration, rig=rig.name)
    dp, dr = pose_error(res.T_world_pbase, rig.perception.T_world_base.T())
    say(f"calibration of rig '{rig.name}' from camera '{frame.camera}' frame {frame.seq}:")
    say("  sphere residuals (mm): " + ", ".join(f"{r * 1e3:.2f}" for r in res.sphere_residual_m))
    say(f"  angle at b1 off by {res.angle_error_deg:.2f} deg; distance errors (mm): "
        + ", ".join(f"{e * 1e3:.2f}" for e in res.distance_error_m))
    say(f"  T_world_pbase translation {np.round(res.T_world_pbase[:3, 3], 4).tolist()} m; "
        f"{dp * 1e3:.1f} mm / {np.degrees(dr):.2f} deg from the rig file's nominal placement")
    res.save(out)
    say(f"  saved to {out}")
    return 0
