"""``agrt deploy``: assemble the parts, start the child processes, run one episode."""

from __future__ import annotations

import asyncio
import os
import signal
from datetime import datetime
from pathlib import Path

import numpy as np

from agrt import timing
from agrt.bus.session import Bus
from agrt.config import load_rig
from agrt.config.load import REPO_ROOT
from agrt.errors import AgrtError, ClockError, ConfigError
from agrt.perception.frames import RgbdBusInput, StereoDepthInput
from agrt.perception.world_cloud import CloudSpec, WorldCloudBuilder, depth_roi_for_frames
from agrt.planning.planner import NECK, MotionPlanner
from agrt.policy.loader import load_policy
from agrt.runtime.assemble import build_arms, build_scene
from agrt.runtime.episode import EpisodeReport
from agrt.runtime.latency import LatencyModel
from agrt.runtime.launcher import ProcessGroup, start_simulators, start_streamer
from agrt.runtime.loop import Runtime
from agrt.runtime.peers import PeerWatch


def check_policy_against_rig(meta, rig) -> None:
    """The policy's crop must lie inside the rig's workspace, or it sees what we never check."""
    lo, hi = np.asarray(meta.observation.crop_min_m), np.asarray(meta.observation.crop_max_m)
    wlo, whi = np.asarray(rig.workspace.min_m), np.asarray(rig.workspace.max_m)
    if np.any(lo < wlo - 1e-9) or np.any(hi > whi + 1e-9):
        raise ConfigError(f"policy crop box {lo.tolist()}..{hi.tolist()} exceeds the rig workspace "
                          f"{wlo.tolist()}..{whi.tolist()} (rig '{rig.name}', key 'workspace')")


def limit_threads() -> int:
    """Leave one core to the streamer and drivers: torch's intra-op pool of the runtime uses
    the rest. Two-thread torch ops on a loaded 2-core machine were 4x slower than one thread
    (torch.unique of 78k keys: 13.3 ms vs 3.4 ms; OpenMP workers spin and fight). OpenCV's
    pool is left alone: SGBM 3-way scales with threads and releases the GIL."""
    import torch

    n = max(1, (os.cpu_count() or 2) - 1)
    torch.set_num_threads(n)
    return n


def prepare(robot: str, policy_path: str, rig_path: str | None, device: str = "auto"):
    """Everything that can fail before any process starts: configs, URDFs, policy (+ warm-up)."""
    limit_threads()
    rig = load_rig(rig_path, manipulator=robot) if rig_path else load_rig(None, manipulator=robot)
    kin = build_arms(rig)
    policy = load_policy(policy_path, device=device)
    check_policy_against_rig(policy.metadata, rig)
    return rig, kin, policy


def make_frame_input(rig, bus):
    """The camera input for ``camera.kind``: stereo (any source on the bus) + depth, or the
    simulator's RGB-D shortcut."""
    if rig.camera.kind == "sim_rgbd":
        return RgbdBusInput(bus, rig.camera.name)
    from agrt.perception.bus_source import BusStereoSource
    from agrt.perception.depth import make_depth_estimator

    return StereoDepthInput(BusStereoSource(bus, rig.camera.name), make_depth_estimator(rig.depth.kind,
                                                                                        **rig.depth.params))


def make_calibrator(rig, kin, run_dir: Path | None = None):
    if not rig.calibration.enabled or rig.camera.kind != "stereo":
        return None
    from agrt.runtime.calibrator import RuntimeCalibrator

    return RuntimeCalibrator(rig, kin[NECK], run_dir)


def make_robot_filter(rig, kin):
    if not rig.perception.remove_robot_points:
        return None
    from agrt.perception.robot_filter import RobotPointFilter

    return RobotPointFilter(kin, rig.perception.robot_point_margin_m)


def _builder(rig, kin, meta) -> WorldCloudBuilder:
    o = meta.observation
    spec = CloudSpec(np.asarray(o.crop_min_m, np.float32), np.asarray(o.crop_max_m, np.float32),
                     o.voxel_size_m, o.max_points, o.min_points, rig.gates.min_valid_ratio,
                     fuse_frames=rig.perception.fuse_frames)
    return WorldCloudBuilder(kin[NECK].fk, rig.perception.T_pflange_head.T(), rig.perception.T_head_cam.T(), spec,
                             rig.camera.depth_min_m, rig.camera.depth_max_m)


async def _run_episode(rt: Runtime) -> None:
    task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, task.cancel)
    await rt.run()


def _settle(rt: Runtime, peers: PeerWatch, reason: str, timeout_s: float = 3.0) -> None:
    """Ask the streamer to stop and wait until it reports every arm at rest."""
    rt.command_streamer("stop", reason)
    deadline = timing.monotonic_s() + timeout_s
    try:
        while timing.monotonic_s() < deadline:
            st = peers.streamer
            if st is not None and st.mode in ("holding", "fault") and not np.any(np.abs(np.nan_to_num(st.dq_cmd_rad_s)) > 1e-9):
                return
            timing.sleep_s(0.02)
    except ClockError:  # simulated time is over: nothing moves any more
        return


def deploy(robot: str, policy_path: str, rig_path: str | None, dry_run: bool, run_dir: Path | None,
           device: str = "auto", say=print, record_observations: bool = False, realtime: bool = False,
           latency_model: str | None = None, latency_ms: dict[str, float] | None = None) -> int:
    """Run one episode; returns the process exit code (0 terminated, 1 aborted, 130 interrupted).
    A dry run is on simulated time unless ``realtime`` (the wall-clock rehearsal); hardware is
    always on the wall clock. ``latency_model``/``latency_ms`` override the rig's ``sim``
    section. ``record_observations`` keeps every policy input and output under
    ``<run_dir>/observations``."""
    if realtime and not dry_run:
        raise ConfigError("--realtime applies to --dry-run only (hardware always runs on the wall clock)")
    sim_time = dry_run and not realtime
    if not sim_time and (latency_model or latency_ms):
        raise ConfigError("--latency-model/--latency-ms apply to simulated time only (a dry run without --realtime)")
    previous = timing.current()
    if sim_time:
        from agrt.timing.sim import SimClock

        timing.install(SimClock("runtime"))
    try:
        return _deploy(robot, policy_path, rig_path, dry_run, run_dir, device, say, record_observations,
                       sim_time, latency_model, latency_ms)
    finally:
        timing.install(previous)


def _deploy(robot, policy_path, rig_path, dry_run, run_dir, device, say, record_observations, sim_time,
            latency_kind, latency_ms) -> int:
    rig, kin, policy = prepare(robot, policy_path, rig_path, device)
    rig_file = Path(rig_path) if rig_path else REPO_ROOT / "configs" / "rigs" / f"{robot}_yam.yaml"
    run_dir = run_dir or REPO_ROOT / "runs" / datetime.now().strftime(f"%Y%m%d-%H%M%S-{robot}")
    run_dir.mkdir(parents=True, exist_ok=True)
    lat_model = LatencyModel.from_rig(rig.sim, latency_kind, latency_ms) if sim_time else LatencyModel("wall")
    if record_observations:
        from agrt.policy.recording import RecordingPolicy

        policy = RecordingPolicy(policy, run_dir / "observations")
    say(f"[agrt] robot {robot}, rig {rig.name}, policy {policy.metadata.name} ({policy_path}), run dir {run_dir}")
    say(f"[agrt] clock: {timing.current().describe()}" + (f", step {rig.sim.step_ms:g} ms, latency model "
                                                          f"{lat_model.text()}" if sim_time else ""))
    if not dry_run:
        from agrt.runtime.hostcheck import check_host, realtime_host_warning

        warning = realtime_host_warning(check_host())
        if warning:
            say(f"[agrt] warning: {warning}")
    group = ProcessGroup(run_dir)
    report = EpisodeReport(robot=robot, rig=rig.name, policy=str(policy_path))
    code = 1
    if sim_time:
        timing.current().start_guard = lambda: "; ".join(f"child process {d}" for d in group.dead()) or None
    try:
        if dry_run:
            start_simulators(group, rig_file, rig.camera.kind, sim_time, rig.sim.step_ms, rig.sim.ack_timeout_s)
        start_streamer(group, rig_file, sim_time)
        planner = MotionPlanner(kin, build_scene(rig, kin), rig.planner, rig.task.T_obj_ee.T(),
                                rig.perception.T_pflange_head.T())
        threshold = rig.task.termination_threshold or policy.metadata.termination_threshold
        with Bus(rig.bus, "runtime") as bus:
            peers = PeerWatch(bus, ["manip", "neck"], rig.drivers.state_timeout_s, rig.drivers.max_watchdog_trips)
            frames = make_frame_input(rig, bus)
            builder = _builder(rig, kin, policy.metadata)
            if isinstance(frames, StereoDepthInput):  # depth only where the policy's crop box is seen
                frames.roi_for = depth_roi_for_frames(builder, peers.history[NECK], rig.camera.latency_s)
            rt = Runtime(rig, policy, planner, builder, bus, peers, report, threshold,
                         frames, say, make_calibrator(rig, kin, run_dir), make_robot_filter(rig, kin), lat_model)
            try:
                timing.run_async(_run_episode(rt))
                report.outcome, report.reason, code = "terminated", "termination flag", 0
            except (asyncio.CancelledError, KeyboardInterrupt):
                report.outcome, report.reason, code = "interrupted", "interrupted by signal; arms stopped", 130
            except AgrtError as e:
                report.outcome, report.reason = "aborted", f"{type(e).__name__}: {e}"
            finally:
                _settle(rt, peers, report.reason or "episode end")
                rt.command_streamer("shutdown", "episode end")
    finally:
        group.wait("streamer", 3.0)
        if sim_time:  # the clock ends the run once the runtime and the streamer have left
            group.wait("sim_clock", 10.0)
            report.clock = _clock_summary(run_dir)
        group.stop_all()
        report.save(run_dir / "report.json")
    _print_summary(report, rt if "rt" in locals() else None, say)
    if dry_run and not sim_time and report.outcome == "aborted":
        say(_realtime_hint())
    if dry_run and report.chunks:
        from agrt.runtime.verify import summarize

        try:
            say("[agrt] simulator check: " + summarize(run_dir, rig, kin))
        except AgrtError as e:  # a missing log must not hide the episode's own outcome
            say(f"[agrt] simulator check unavailable: {e}")
    return code


def _realtime_hint() -> str:
    """One line after an aborted realtime rehearsal: what the host check says of this machine."""
    from agrt.runtime.hostcheck import check_host, realtime_host_warning

    why = realtime_host_warning(check_host()) or "this host passes agrt check --host"
    return (f"[agrt] the realtime rehearsal depends on the host ({why}); a dry run without --realtime "
            "runs on simulated time, whatever the load")


def _clock_summary(run_dir: Path) -> dict:
    import json

    from agrt.runtime.launcher import SIM_CLOCK_REPORT

    try:
        return json.loads((run_dir / SIM_CLOCK_REPORT).read_text())
    except (OSError, ValueError) as e:
        return {"error": f"no clock report ({type(e).__name__}: {e})"}


def _print_summary(report: EpisodeReport, rt, say) -> None:
    if rt is not None:
        say(f"[agrt] latency per stage (model: {rt.latency_model.text()}):\n" + rt.lat.table())
    c = report.clock
    if c.get("sim_s"):
        say(f"[agrt] simulated {c['sim_s']:.1f} s in {c['wall_s']:.1f} s of wall time ({c['sim_per_wall']:.2f}x "
            f"real time; {c['startup_s']:.1f} s to start); steps held longest by {c.get('held_wall_s', {})}")
    elif c.get("error"):
        say(f"[agrt] simulated clock: {c['error']}")
    if report.streamer:
        s = report.streamer
        say(f"[agrt] streamer: {s['clock']}, ticks {s['ticks']}, overruns {s['overruns']}, lateness "
            + ", ".join(f"{k[:-3]} {v:.0f} us" for k, v in s["lateness_us"].items() if k.endswith("_us")))
    say(f"[agrt] chunks executed {report.chunks_executed}, clipped {report.chunks_clipped}, rejected "
        f"{report.chunks_rejected}, skipped {dict(report.skipped)}")
    say(f"[agrt] episode {report.outcome}: {report.reason}")
