"""World calibration inside the runtime: first frame at the calibration pose, then drift checks.

Solving ``T_world_pbase`` moves the neck's base in the runtime's kinematics (planner, cloud
builder and collision scene share that model), so everything after it is in the calibrated
world frame. A drift alarm during the run is a safety stop, not a log line.
"""

from __future__ import annotations

import logging
from pathlib import Path

from agrt.errors import SafetyStop
from agrt.geometry import pose_error
from agrt.perception.calibration import CalibrationConfig, DriftAlarm, DriftMonitor, calibrate, camera_in_pbase

log = logging.getLogger("agrt.calibration")


class RuntimeCalibrator:
    def __init__(self, rig, kin_neck, save_dir: Path | None = None):
        self.rig = rig
        self.kin = kin_neck
        self.cfg: CalibrationConfig = rig.calibration
        self.save_dir = save_dir
        self.monitor: DriftMonitor | None = None
        self.result = None

    def calibrate(self, frame, q_neck_rad) -> dict:
        """Solve from one stereo frame and the neck state at its exposure; CalibrationError if not."""
        T_pbase_cam = camera_in_pbase(self.kin, q_neck_rad, self.rig.perception)
        res = calibrate(frame.stereo, T_pbase_cam, self.rig.spheres, self.cfg, rig=self.rig.name)
        dp, dr = pose_error(res.T_world_pbase, self.rig.perception.T_world_base.T())
        self.kin.set_T_world_base(res.T_world_pbase)
        self.monitor = DriftMonitor(res.T_world_pbase, self.rig.spheres, self.cfg)
        self.result = res
        if self.save_dir is not None:
            res.save(self.save_dir / "calibration.json")
        summary = (f"sphere residual max {max(res.sphere_residual_m) * 1e3:.2f} mm, angle error "
                   f"{res.angle_error_deg:.2f} deg; {dp * 1e3:.1f} mm / {dr * 57.2958:.2f} deg from the nominal "
                   "rig placement")
        return {"summary": summary, "T_world_pbase": res.T_world_pbase.tolist(),
                "sphere_residual_m": list(map(float, res.sphere_residual_m)),
                "offset_from_nominal_m": dp, "offset_from_nominal_rad": dr}

    def recheck(self, frame, q_neck_rad, n_frame: int) -> None:
        """Every ``recheck_every_n_frames`` frames: compare the spheres in view with the
        calibration; raises SafetyStop on drift. Frames without all spheres are counted."""
        if self.monitor is None or frame.stereo is None or n_frame % self.cfg.recheck_every_n_frames:
            return
        try:
            self.monitor.check(frame.stereo, camera_in_pbase(self.kin, q_neck_rad, self.rig.perception))
        except DriftAlarm as e:
            raise SafetyStop(f"calibration drift: {e}") from None

    def stats(self) -> dict:
        m = self.monitor
        if m is None:
            return {}
        return {"checked": m.n_checked, "not_in_view": m.n_not_in_view, "alarms": m.n_alarms}
