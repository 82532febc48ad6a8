"""Fail-closed behaviour end to end: bad policies move nothing; a dead driver stops the other
arm and ends the runtime with a clear error; a dead runtime brings the arms to rest. Dry runs
on simulated time (a killed process is dropped by the clock, the others go on); the dead
runtime on the wall clock, with the simulators run as hardware would be."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agrt.config import load_rig, load_robot
from agrt.config.load import REPO_ROOT
from agrt.runtime.launcher import SIM_STATE_RATE_HZ
from agrt.runtime.verify import command_limit_violations
from drivers.sim_log import load_sim_log
from e2e_util import agrt, policy_file, rig_copy

from conftest import free_base_port

pytestmark = pytest.mark.slow


def _motion_range(run, role) -> float:
    log = load_sim_log(run / f"{role}.jsonl")
    return float(np.ptp(log["q_cmd"], axis=0).max()) if len(log["t_ns"]) else 0.0


@pytest.mark.parametrize("variant, needle", [
    ("nan", "not finite"),
    ("unreachable", "unreachable"),
    ("colliding", "collision"),
])
def test_bad_policy_moves_nothing(tmp_path, variant, needle):
    rig = rig_copy(tmp_path, "ur5", free_base_port(), f"bad_{variant}")
    run = tmp_path / "run"
    r = agrt("deploy", "--robot", "ur5", "--policy", str(policy_file(tmp_path, variant)), "--dry-run",
             "--rig", str(rig), "--run-dir", str(run))
    out = r.stdout + r.stderr
    assert r.returncode == 1, out[-3000:]
    assert "episode aborted" in out and needle in out, out[-3000:]
    assert "preflight" in out
    # Nothing the policy asked for moved: the manipulator stood still; the neck only went to
    # the calibration pose and home, before the policy was consulted.
    assert _motion_range(run, "manip") < 1e-9, "manipulator moved"
    report = json.loads((run / "report.json").read_text())
    assert {c["kind"] for c in report["chunks"]} <= {"calibration_pose", "home"}


def _spawn(args, log):
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log, stderr=subprocess.STDOUT, cwd=REPO_ROOT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _wait_for(proc, path, text, timeout_s=90.0):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            raise AssertionError(f"process ended early:\n{path.read_text()[-3000:]}")
        time.sleep(0.1)
    raise AssertionError(f"'{text}' not seen in {path}:\n{path.read_text()[-3000:]}")


def _dry_run_and_interrupt(tmp_path, rig_id: str, wait_for: str, settle_before_s: float, interrupt):
    """Start a dry run (simulated time), wait for ``wait_for`` in its output (+ ``settle_before_s``
    of wall time), call ``interrupt(process, rig_path)``; returns (exit code, output, run dir)."""
    rig_path = rig_copy(tmp_path, "ur5", free_base_port(), rig_id)
    run = tmp_path / "run"
    run.mkdir()
    log = tmp_path / "deploy.log"
    with open(log, "wb") as f:
        p = _spawn(["agrt.cli", "deploy", "--robot", "ur5", "--policy", str(policy_file(tmp_path)),
                    "--dry-run", "--rig", str(rig_path), "--run-dir", str(run)], f)
        try:
            _wait_for(p, log, wait_for)
            time.sleep(settle_before_s)
            interrupt(p, rig_path)
            rc = p.wait(120)
        finally:
            if p.poll() is None:
                p.kill()
    return rc, log.read_text(), run


def _dropped_at_ns(run, name: str) -> int:
    """Simulated time at which the clock authority dropped the killed participant ``name``."""
    clock = json.loads((run / "report.json").read_text())["clock"]
    assert name in clock.get("dropped", {}), clock
    return clock["dropped"][name]["t_ns"]


def _kill_child(pattern: str):
    def kill(_p, rig_path):
        pid = int(subprocess.check_output(["pgrep", "-f", pattern.format(rig=rig_path)]).split()[0])
        os.kill(pid, signal.SIGKILL)
    return kill


def _rest_after(log, t_ns, robot, settle_s):
    """The arm is at rest within settle_s of t_ns and stayed within its acceleration limit."""
    sel = log["t_ns"] > t_ns
    t, dq = log["t_ns"][sel], log["dq_cmd"][sel]
    assert len(t) > 10, "no commands after the event: the driver did not keep holding"
    at_rest = np.all(np.abs(dq) < 1e-6, axis=1)
    # The arm may be at rest at t_ns and still start a plan accepted before the event (the
    # streamer runs it until it notices): what counts is the last moving command.
    assert at_rest[-1], "arm did not come to rest and hold"
    moving = np.flatnonzero(~at_rest)
    t_rest = t[moving[-1] + 1] if len(moving) else t[0]
    assert (t_rest - t_ns) / 1e9 <= settle_s, f"still moving {(t_rest - t_ns) / 1e9:.3f} s after the event"
    # The deceleration stayed within the limits (10 ms differences of the applied commands).
    part = {k: (v[sel] if isinstance(v, np.ndarray) and len(v) == len(sel) else v) for k, v in log.items()}
    assert command_limit_violations(part, robot) == []


def test_killing_a_driver_stops_the_other_arm(tmp_path):
    """On simulated time a dead process is dropped by the clock and the others go on: as on a rig."""
    rc, out, run = _dry_run_and_interrupt(tmp_path, "kill_driver", "state -> pre_grasp", 1.0,
                                          _kill_child("drivers.sim_arm --rig {rig} --arm neck"))
    assert rc == 1 and "neck process disappeared" in out, out[-3000:]
    _rest_after(load_sim_log(run / "manip.jsonl"), _dropped_at_ns(run, "neck"), load_robot("ur5"), settle_s=1.5)


def test_killing_the_runtime_brings_arms_to_rest(tmp_path):
    """Drivers and camera run on their own (as on hardware); the runtime is SIGKILLed."""
    rig_path = rig_copy(tmp_path, "ur5", free_base_port(), "kill_runtime")
    run = tmp_path / "run"
    run.mkdir()
    rig = load_rig(rig_path)
    sims = []
    with open(tmp_path / "sims.log", "wb") as fs, open(tmp_path / "deploy.log", "wb") as fd:
        try:
            for arm in ("manip", "neck"):
                sims.append(_spawn(["drivers.sim_arm", "--rig", str(rig_path), "--arm", arm,
                                    "--state-rate-hz", str(SIM_STATE_RATE_HZ),  # as agrt deploy --dry-run
                                    "--log", str(run / f"{arm}.jsonl")], fs))
            mode = "rgbd" if rig.camera.kind == "sim_rgbd" else "stereo"
            sims.append(_spawn(["drivers.sim_camera", "--rig", str(rig_path), "--mode", mode], fs))
            p = _spawn(["agrt.cli", "deploy", "--robot", "ur5", "--policy", str(policy_file(tmp_path)),
                        "--rig", str(rig_path), "--run-dir", str(run)], fd)
            _wait_for(p, tmp_path / "deploy.log", "state -> pre_grasp")
            time.sleep(1.0)
            t_kill = time.time_ns()
            p.kill()
            p.wait(10)
            time.sleep(3.0)  # streamer decelerates, holds, exits; drivers keep holding
            for s in sims:
                assert s.poll() is None, "a simulator died"
        finally:
            for s in sims:
                s.send_signal(signal.SIGTERM)
            for s in sims:
                try:
                    s.wait(10)
                except subprocess.TimeoutExpired:
                    s.kill()
    manip = load_sim_log(run / "manip.jsonl")
    _rest_after(manip, t_kill, load_robot(rig.manipulator.robot), settle_s=1.5)


def test_ctrl_c_stops_motion_and_exits_130(tmp_path):
    rc, out, run = _dry_run_and_interrupt(tmp_path, "ctrl_c", "state -> pre_grasp", 1.0,
                                          lambda p, _rig: p.send_signal(signal.SIGINT))
    assert rc == 130 and "episode interrupted" in out, out[-3000:]
    stops = json.loads((run / "report.json").read_text())["stops"]
    t_int = next(t for t, reason in stops if "interrupted" in reason)  # simulated time of the stop
    _rest_after(load_sim_log(run / "manip.jsonl"), t_int, load_robot("ur5"), settle_s=1.5)


def test_camera_that_disconnects_mid_run_stops_motion_with_the_reason(tmp_path):
    rc, out, run = _dry_run_and_interrupt(tmp_path, "cam_lost", "state -> motion", 0.0,
                                          _kill_child("drivers.sim_camera --rig {rig}"))
    assert rc == 1 and "no frame from camera" in out and "episode aborted" in out, out[-3000:]
    _rest_after(load_sim_log(run / "manip.jsonl"), _dropped_at_ns(run, "camera"), load_robot("ur5"), settle_s=3.0)
