"""Child processes of ``agrt deploy``: the streamer always, simulator drivers with --dry-run.

Children get SIGTERM when the runtime dies (Linux PR_SET_PDEATHSIG), so a killed runtime
makes the streamer stop every arm within limits instead of leaving an orphan streaming.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from pathlib import Path

from agrt.timing import wall_monotonic_s

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:  # not Linux: the streamer's runtime-liveliness watch still stops motion
        pass


class ProcessGroup:
    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.run_dir / f"{name}.log", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([sys.executable, "-m", *args], stdout=log, stderr=subprocess.STDOUT, env=env,
                             preexec_fn=_die_with_parent)
        self.procs[name] = p
        return p

    def dead(self) -> list[str]:
        return [f"{n} (exit {p.returncode})" for n, p in self.procs.items() if p.poll() is not None]

    def wait(self, name: str, timeout_s: float) -> bool:
        p = self.procs.get(name)
        if p is None:
            return True
        try:
            p.wait(timeout_s)
            return True
        except subprocess.TimeoutExpired:
            return False

    def stop_all(self, timeout_s: float = 5.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = wall_monotonic_s() + timeout_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - wall_monotonic_s()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


# Simulated arms publish their state at 100 Hz (they still servo and log at 500 Hz): every
# state is decoded by the streamer, the camera and the runtime (~0.1 ms each here), and at
# 500 Hz that alone took a third of a core of a 2-core machine. 10 ms is far inside the
# 300 ms staleness limit, and the camera interpolates the neck pose between states.
SIM_STATE_RATE_HZ = 100.0


# Participants of simulated time in a dry run; the run ends when the first two have left.
SIM_PARTICIPANTS = ("runtime", "streamer", "manip", "neck", "camera")
SIM_CLOCK_REPORT = "clock.json"


def start_simulators(group: ProcessGroup, rig_path: Path, camera_kind: str, sim_time: bool = False,
                     step_ms: float = 2.0, ack_timeout_s: float = 60.0) -> None:
    """Simulated arms and camera (and, on simulated time, the clock authority); the camera
    renders only what the runtime reads (a stereo pair costs two renders)."""
    rig = str(rig_path)
    flag = ["--sim-time"] if sim_time else []
    if sim_time:
        group.start("sim_clock", ["drivers.sim_clock", "--rig", rig, "--participants", ",".join(SIM_PARTICIPANTS),
                                  "--step-ms", str(step_ms), "--ack-timeout-s", str(ack_timeout_s),
                                  "--end-when-left", "runtime,streamer",
                                  "--report", str(group.run_dir / SIM_CLOCK_REPORT)])
    for arm in ("manip", "neck"):
        group.start(f"sim_{arm}", ["drivers.sim_arm", "--rig", rig, "--arm", arm,
                                   "--state-rate-hz", str(SIM_STATE_RATE_HZ),
                                   "--log", str(group.run_dir / f"{arm}.jsonl"), *flag])
    mode = "rgbd" if camera_kind == "sim_rgbd" else "stereo"
    group.start("sim_camera", ["drivers.sim_camera", "--rig", rig, "--mode", mode,
                               "--log", str(group.run_dir / "camera.jsonl"), *flag])


def start_streamer(group: ProcessGroup, rig_path: Path, sim_time: bool = False) -> None:
    group.start("streamer", ["agrt.streamer", "--rig", str(rig_path), *(["--sim-time"] if sim_time else [])])
