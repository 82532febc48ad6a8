"""Simulated camera on the perception arm's flange (DESIGN §1, §8), as a process: RGB-D
and/or a rectified ZED-Mini-like stereo pair.

Each frame is exposed at a fixed-rate instant ``t_exp``. The camera pose at that instant is
``T_world_cam = T_world_pbase @ FK_neck(q_neck(t_exp)) @ T_pflange_head @ T_head_cam``, with
``q_neck`` interpolated between the neck states around ``t_exp``; the task object follows
the manipulator's TCP while grasped (:class:`drivers.sim_scene.GraspAttachment`, evaluated
with the manip state at ``t_exp``). The frame is published ``max(latency_s, 10 ms)`` after
``t_exp`` (so the state after the exposure has arrived), stamped with ``t_exposure_ns = t_exp``:
``--mode rgbd`` publishes ``RgbdFrame`` on ``keys.camera_rgbd(camera.name)``, ``--mode stereo``
``StereoFrameMsg`` on ``keys.camera_stereo(camera.name)``, ``--mode both`` (default) both.
The stereo pair is rendered already rectified: the right view is the left camera moved by
``STEREO_BASELINE_M`` (the ZED Mini's 63 mm) along its own x axis, with the same K, so a
point at depth z has disparity ``fx * B / z``. Two renders per frame (~26 ms each at 672x376);
in ``both`` the RGB-D frame is published before the right view is drawn, so its latency is
that of ``rgbd``. ``render_ms`` in the log covers both views.

Log (``--log``, JSONL): a header (camera, size, K, rate, mode, baseline_m), then per frame ``seq``,
``t_exposure_ns``, ``T_world_cam`` and ``T_world_obj`` (ground truth, 4x4 row lists),
``attached``, ``q_neck``, ``pose_stale`` (no neck state around t_exp: newest used),
``render_ms``; ``skipped`` counts frames dropped because rendering fell behind.

    python -m drivers.sim_camera --rig configs/rigs/ur5_yam.yaml [--rate-hz 10] [--mode both]
        [--log runs/x/camera.jsonl]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agrt.signals import set_on_signals
from agrt.bus.messages import ArmState, RgbdFrame, StereoFrameMsg
from agrt.bus.session import Bus
from agrt import timing
from agrt.timing import now_ns
from agrt.config import load_rig, load_robot
from agrt.config.rig import BusConfig, RigConfig
from agrt.config.robot import RobotConfig
from agrt.errors import AgrtError, ClockEnded, ConfigError, PerceptionError
from agrt.geometry import make_T
from agrt.perception.state_history import JointStateHistory
from agrt.perception.zed import ZED_MINI_BASELINE_M
from agrt.robot.kinematics import ArmKinematics
from drivers.sim_log import JsonlWriter
from drivers.sim_scene import GraspAttachment, SimScene

log = logging.getLogger("drivers.sim_camera")
SETTLE_S = 0.01  # wait after the exposure so the neck state after it has arrived
STEREO_BASELINE_M = ZED_MINI_BASELINE_M  # 0.063 m
MODES = ("rgbd", "stereo", "both")
DEFAULT_NICE = -10  # ~9x the CPU share of a nice-0 process under contention (CFS weights)


GRASP_EVERY_NS = 10_000_000  # grasp rule evaluated on manipulator states this far apart


@dataclass(frozen=True)
class SimFrame:
    t_exposure_ns: int
    rgb: np.ndarray  # (h, w, 3) uint8
    depth_m: np.ndarray  # (h, w) float32, 0 = none
    T_world_cam: np.ndarray  # (4, 4) ground truth
    T_world_obj: np.ndarray  # (4, 4) ground truth
    attached: bool
    q_neck_rad: np.ndarray  # (n,)
    pose_stale: bool
    render_ms: float  # both views when stereo
    right: np.ndarray | None = None  # (h, w, 3) uint8, rectified right view (stereo modes)


class SimCameraModel:
    """Everything but the bus: arm states in, frames with ground truth out. Feed states from
    any thread (``on_neck_state``/``on_manip_state``); call ``frame_at`` from one thread.
    ``mode`` stereo/both also renders the right view (``SimFrame.right``)."""

    def __init__(self, rig: RigConfig, neck: RobotConfig, manip: RobotConfig, mode: str = "both"):
        if mode not in MODES:
            raise ConfigError(f"sim camera mode {mode!r}; allowed: {list(MODES)}")
        self.mode = mode
        self.baseline_m = STEREO_BASELINE_M
        self.T_cam_right = make_T(p=[STEREO_BASELINE_M, 0.0, 0.0])  # right eye at +B along the left x axis
        self.rig, self.cam = rig, rig.camera
        self.K = self.cam.K()
        self.scene = SimScene.from_rig(rig)
        self.neck_kin = ArmKinematics(neck, rig.perception.T_world_base.T())
        self.manip_kin = ArmKinematics(manip, rig.manipulator.T_world_base.T())
        self.T_pflange_cam = rig.perception.T_pflange_head.T() @ rig.perception.T_head_cam.T()
        self.neck = JointStateHistory(max_extrapolation_s=0.05)
        self.manip = JointStateHistory(max_extrapolation_s=0.05)  # q with the gripper width appended
        t = rig.task
        self.grasp = GraspAttachment(t.T_world_obj_start.T(), t.T_obj_ee.T(), float(min(t.object_size_m[:2])))
        self._t_grasp_ns = 0  # newest manipulator state the grasp rule has seen

    def on_neck_state(self, st: ArmState) -> None:
        self.neck.append(st.t_ns, st.q_rad)

    def on_manip_state(self, st: ArmState) -> None:
        self.manip.append(st.t_ns, np.append(st.q_rad, np.nan if st.gripper_m is None else st.gripper_m))

    @staticmethod
    def _at(hist: JointStateHistory, t_ns: int) -> tuple[np.ndarray, bool] | None:
        """(q at t_ns, stale); the newest sample (stale=True) when t_ns is not bracketed."""
        try:
            return hist.at(t_ns), False
        except PerceptionError:
            latest = hist.latest()
            return None if latest is None else (latest[1], True)

    def T_world_cam_at(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """(T_world_cam (4, 4), q_neck, stale) at ``t_ns``; None before any neck state."""
        got = self._at(self.neck, t_ns)
        if got is None:
            return None
        q, stale = got
        return self.neck_kin.fk(q) @ self.T_pflange_cam, q, stale

    def T_world_obj_at(self, t_ns: int) -> np.ndarray:
        """The object pose at ``t_ns``. The grasp rule sees every manipulator state since the
        last call (every GRASP_EVERY_NS at most), not only frame times: a gripper that closes and
        lifts between two slow frames still picks the object up."""
        ts, qs = self.manip.samples_between(self._t_grasp_ns, t_ns)
        got = self._at(self.manip, t_ns)
        if got is not None:
            ts, qs = np.append(ts, t_ns), [*qs, got[0]]
        for t, q_g in zip(ts, qs):
            if t - self._t_grasp_ns < GRASP_EVERY_NS and t != ts[-1]:
                continue
            grip = None if np.isnan(q_g[-1]) else float(q_g[-1])
            self.grasp.update(self.manip_kin.fk_ee(q_g[:-1]), grip)
            self._t_grasp_ns = max(self._t_grasp_ns, int(t))
        return self.grasp.T_world_obj

    def frame_at(self, t_ns: int, with_right: bool | None = None) -> SimFrame | None:
        """The frame exposed at ``t_ns`` (None before any neck state); the right view too when
        ``with_right`` (default: the mode is stereo or both)."""
        pose = self.T_world_cam_at(t_ns)
        if pose is None:
            return None
        T_world_cam, q_neck, stale = pose
        T_world_obj = self.T_world_obj_at(t_ns)
        self.scene.set_object_pose(T_world_obj)
        t0 = timing.perf_s()
        c = self.cam
        rgb, depth = self.scene.render(T_world_cam, self.K, c.width_px, c.height_px, c.depth_min_m, c.depth_max_m)
        ms = (timing.perf_s() - t0) * 1e3
        fr = SimFrame(t_ns, rgb, depth, T_world_cam, T_world_obj.copy(), self.grasp.attached, q_neck, stale, ms)
        if with_right is None:
            with_right = self.mode != "rgbd"
        return self.add_right(fr) if with_right else fr

    def add_right(self, fr: SimFrame) -> SimFrame:
        """``fr`` with its right view rendered (the scene still holds ``fr``'s object pose)."""
        t0 = timing.perf_s()
        c = self.cam
        right, _ = self.scene.render(fr.T_world_cam @ self.T_cam_right, self.K, c.width_px, c.height_px)
        return replace(fr, right=right, render_ms=fr.render_ms + (timing.perf_s() - t0) * 1e3)


def _rows(T: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in r] for r in T]


class SimCamera:
    """The process: subscribes to both arms' states, renders on a fixed schedule, publishes."""

    def __init__(self, model: SimCameraModel, bus_cfg: BusConfig, rate_hz: float, log_path: Path | None = None):
        self.model, self.bus_cfg = model, bus_cfg
        self.period_ns = int(round(1e9 / rate_hz))
        self.log_path = log_path
        self.seq = 0
        self.skipped = 0

    def run(self, stop: threading.Event, exit_when_parent_dies: bool = False) -> None:
        m, cam = self.model, self.model.cam
        writer = JsonlWriter(self.log_path) if self.log_path else None
        bus = Bus(self.bus_cfg, "camera")
        try:
            bus.subscribe(bus.keys.state("neck"), ArmState, m.on_neck_state)
            bus.subscribe(bus.keys.state("manip"), ArmState, m.on_manip_state)
            pubs = {}
            if m.mode != "stereo":
                pubs["rgbd"] = bus.publisher(bus.keys.camera_rgbd(cam.name), block=True)
            if m.mode != "rgbd":
                pubs["stereo"] = bus.publisher(bus.keys.camera_stereo(cam.name), block=True)
            if writer:
                writer.write({"type": "header", "camera": cam.name, "width_px": cam.width_px,
                              "height_px": cam.height_px, "K": _rows(m.K), "rate_hz": 1e9 / self.period_ns,
                              "rig": m.rig.name, "mode": m.mode, "baseline_m": m.baseline_m})
            parent = os.getppid()
            clock = timing.current()
            t_exp = (now_ns() // self.period_ns + 1) * self.period_ns
            delay_ns = int(max(cam.latency_s, SETTLE_S) * 1e9)
            while not stop.is_set():
                if exit_when_parent_dies and os.getppid() != parent:
                    log.warning("parent process %d died; stopping", parent)
                    return
                clock.sleep_until_ns(t_exp + delay_ns)
                if stop.is_set():
                    return
                behind = (now_ns() - delay_ns - t_exp) // self.period_ns
                if behind > 0:  # rendering fell behind: drop frames, never publish them late
                    self.skipped += behind
                    t_exp += behind * self.period_ns
                self._frame(t_exp, pubs, writer)
                t_exp += self.period_ns
        except ClockEnded:
            return
        finally:
            bus.close()
            if writer:
                writer.write({"type": "summary", "frames": self.seq, "skipped": self.skipped})
                writer.close()

    def _frame(self, t_exp: int, pubs: dict, writer: JsonlWriter | None) -> None:
        fr = self.model.frame_at(t_exp, with_right=False)  # RGB-D goes out before the right view is drawn
        if fr is None:
            log.info("no neck state yet; frame at %d not rendered", t_exp)
            return
        self.seq += 1
        cam = self.model.cam
        if "rgbd" in pubs:
            pubs["rgbd"].put(RgbdFrame(cam.name, self.seq, t_exp, self.model.K, fr.rgb, fr.depth_m).encode())
        if "stereo" in pubs:
            fr = self.model.add_right(fr)
            pubs["stereo"].put(StereoFrameMsg(cam.name, self.seq, t_exp, self.model.K, self.model.baseline_m,
                                              fr.rgb, fr.right).encode())
        if writer:
            writer.write({"type": "frame", "seq": self.seq, "t_exposure_ns": t_exp,
                          "T_world_cam": _rows(fr.T_world_cam), "T_world_obj": _rows(fr.T_world_obj),
                          "attached": fr.attached,
                          "q_neck": [float(x) for x in fr.q_neck_rad], "pose_stale": fr.pose_stale,
                          "render_ms": round(fr.render_ms, 2), "skipped": self.skipped})
            writer.flush()


def _renice(nice: int) -> None:
    """A real camera delivers frames on its own hardware; the renderer that stands in for it
    needs ~60 ms of CPU a stereo frame and, at normal priority on a 2-core machine beside the
    runtime's perception and four 100-500 Hz loops, fell to 300-700 ms a frame (the runtime
    then stops: no frame for 0.5 s). Root (or CAP_SYS_NICE) may raise its share."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as e:
        log.warning("sim_camera: niceness %d not permitted (%s); running at %d", nice, e,
                    os.getpriority(os.PRIO_PROCESS, 0))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m drivers.sim_camera", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig", required=True, help="rig name or path (configs/rigs/*.yaml)")
    ap.add_argument("--rate-hz", type=float, help="frame rate (default: rig camera.rate_hz)")
    ap.add_argument("--log", type=Path, help="JSONL log with ground-truth poses per frame")
    ap.add_argument("--mode", choices=MODES, default="both",
                    help="publish RGB-D frames, rectified stereo pairs, or both (default)")
    ap.add_argument("--nice", type=int, default=DEFAULT_NICE,
                    help=f"scheduling niceness (default {DEFAULT_NICE}; kept as is where not permitted)")
    ap.add_argument("--exit-when-parent-dies", action="store_true")
    ap.add_argument("--sim-time", action="store_true",
                    help="run on the simulated clock (lockstep with drivers.sim_clock; participant 'camera')")
    ap.add_argument("--rig-id", help="override bus.rig_id (tests)")
    ap.add_argument("--base-port", type=int, help="override bus.base_port (tests)")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    timing.install_from_args("camera", args.sim_time)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        rig = load_rig(args.rig)
        model = SimCameraModel(rig, load_robot(rig.perception.robot), load_robot(rig.manipulator.robot),
                               args.mode)
        over = {k: v for k, v in (("rig_id", args.rig_id), ("base_port", args.base_port)) if v is not None}
        bus = BusConfig(**{**rig.bus.model_dump(), **over})
        camera = SimCamera(model, bus, args.rate_hz or rig.camera.rate_hz, args.log)
    except AgrtError as e:
        print(f"sim_camera: {e}", file=sys.stderr)
        return 2
    _renice(args.nice)
    stop = threading.Event()
    set_on_signals(stop)
    try:
        camera.run(stop, args.exit_when_parent_dies)
    except AgrtError as e:
        print(f"sim_camera: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
