"""End to end without --dry-run: `agrt deploy` against the hardware drivers on their fakes.

Processes, all separate: the fake UR controller (RTDE/dashboard/script/Robotiq on a free
127.x.y.z), the real ``ur_rtde`` driver for the manipulator, the simulated Damiao motor bus
(udp_multicast) with the real ``yam_can`` driver for the neck, the simulated stereo camera
(it renders from the arm states on the bus), then ``agrt deploy`` (streamer + runtime). The
runtime code path is the hardware one; only the controllers and motors are fakes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agrt.config import load_robot
from agrt.runtime.verify import command_limit_violations
from drivers.fakes.ur_process import FakeURProcess
from drivers.sim_log import load_sim_log
from e2e_util import policy_file, rig_copy

from conftest import free_base_port

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]
# Fault limits for the Python fakes (never for hardware: 50 ms each there). Starting six Python
# processes and deploy (torch, URDFs, policy warm-up) on two cores starves the fakes' streams:
# measured 302-312 ms RTDE gaps and 252 ms motor feedback gaps with 0.3 / 0.25 s limits, each
# latching a fault while the drivers sat disabled, so deploy's enable was refused.
UR_FAKE_STALE_S = 1.0  # ur_rtde driver range: <= 1.0 s
YAM_FAKE_FEEDBACK_S = 1.0
# States at the dry run's 100 Hz (agrt.runtime.launcher.SIM_STATE_RATE_HZ), not the native
# 500 / 250 Hz: each is decoded by the streamer, the runtime and the camera, and beside four CPU
# hogs the runtime fell 190-560 ms behind the state stream (perception refused the frames).
STATE_RATE_HZ = 100.0
# Setpoints at 100 Hz (the drivers still servo at 500 / 250 Hz, sampling between them along the
# jerk ramp). At 500 Hz, 1000 setpoints a second cross the zenoh threads of two driver processes
# that run at normal priority; on a slow 2-core VM their delivery stalled 60-125 ms (clean-clone
# CI: 2 of 7 runs stopped in the pre-grasp with the driver's stream expired or its watchdog).
STREAM_RATE_HZ = 100.0
DEPLOY_TIMEOUT_S = 120


class Children:
    """Child processes with their logs; stopped (SIGTERM, then SIGKILL) in reverse order."""

    def __init__(self, run_dir: Path):
        self.run_dir, self.procs = run_dir, []

    def start(self, name: str, argv: list[str], **kw) -> subprocess.Popen:
        log = open(self.run_dir / f"{name}.log", "wb")
        p = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, stdout=kw.pop("stdout", log),
                             stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"), **kw)
        log.close()
        self.procs.append((name, p))
        return p

    def check_alive(self) -> None:
        dead = [f"{n} (exit {p.returncode}): {self.tail(n)}" for n, p in self.procs if p.poll() is not None]
        if dead:
            raise AssertionError("child process died: " + "; ".join(dead))

    def tail(self, name: str, n: int = 1500) -> str:
        p = self.run_dir / f"{name}.log"
        return p.read_text(errors="replace")[-n:] if p.is_file() else ""

    def stop(self) -> dict[str, int]:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = {}
        for name, p in reversed(self.procs):
            try:
                codes[name] = p.wait(8.0)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes


def _start_damiao(kids: Children, q0: list[float]) -> list[str]:
    """The simulated YAM motors on udp_multicast; the yam driver's bus arguments."""
    group, port = f"239.75.{os.getpid() % 250}.3", 40000 + (os.getpid() * 41 + 3) % 20000
    p = kids.start("damiao_bus", ["drivers.fakes.damiao_bus", "--interface", "udp_multicast", "--channel", group,
                                  "--port", str(port), "--q0-rad=" + ",".join(map(str, q0))], stdout=subprocess.PIPE)
    line = p.stdout.readline().decode()
    assert "motors on" in line, f"simulated Damiao bus did not start: {line!r} {kids.tail('damiao_bus')}"
    return ["--interface", "udp_multicast", "--channel", group, "--udp-port", str(port),
            "--feedback-timeout-s", str(YAM_FAKE_FEEDBACK_S)]


def _wait_for_line(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in path.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"{text!r} not printed (exit {proc.poll()}): {path.read_text()[-2000:]}")
        time.sleep(0.1)


def _ur_log(fake: FakeURProcess, period_s: float) -> dict:
    """The servoJ stream the fake received, as a command log. The driver sends one servoJ per
    tick but skips ticks when its loop overruns, so neither the receipt time (delivery jitter)
    nor the index (measured: ~7 % of ticks skipped under load, which read as 14 % too much
    acceleration) is its time: each receipt is snapped to the driver's tick grid, one tick
    later than the previous servoJ at least."""
    rx = fake.servoj()
    n = len(rx["t_s"])
    ticks = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        ticks[i] = max(ticks[i - 1] + 1, int(np.floor((rx["t_s"][i] - rx["t_s"][0]) / period_s + 0.5)))
    return {"t_ns": (ticks * period_s * 1e9).astype(np.int64), "q_cmd": rx["q_rad"],
            "q_actual": rx["q_actual_rad"], "applied": rx["applied"], "seq": np.arange(n),
            "src": np.array(["servoJ"] * n)}


def test_deploy_on_hardware_driver_fakes(tmp_path):
    t_start = time.monotonic()
    # 30 s for the drivers' and streamer's first states (default 10 s; missed once under that load);
    # frames up to 1.5 s old (default 0.5 s): the renderer beside the fakes fell behind its 5 Hz
    # (the camera pose comes from the neck state at exposure, so an older frame is still placed right)
    # States up to 1 s old (default 0.3 s): the YAM driver beside the fake motor bus, the fake UR
    # and the renderer once published nothing for 301 ms on a slow 2-core VM.
    # The simulator's RGB-D frames instead of the stereo pair: this test is about the hardware
    # drivers; stereo matching plus a second render per frame beside five 250-500 Hz processes
    # starved the camera on a slow 2-core VM (no frame for 1.5 s). Stereo perception runs end to
    # end in test_e2e_dry_run.
    rig_path = rig_copy(tmp_path, "ur5", free_base_port(), f"hwfake{os.getpid()}",
                        **{"drivers.connect_timeout_s": 30.0, "camera.max_frame_age_s": 1.5,
                           "camera.kind": "sim_rgbd", "drivers.state_timeout_s": 1.0,
                           "streamer.rate_hz": STREAM_RATE_HZ})
    state_args = ["--state-rate-hz", str(STATE_RATE_HZ)]
    pol = policy_file(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    ur5, yam = load_robot("ur5"), load_robot("yam")
    kids = Children(tmp_path)
    fake = FakeURProcess(ur5.q_home_rad)
    deploy = None
    try:
        bus_args = _start_damiao(kids, [float(x) for x in yam.q_home_rad] + [0.0])
        kids.start("ur_driver", ["drivers.ur_rtde_arm", "--rig", str(rig_path), "--arm", "manip", "--host", fake.host,
                                 "--stale-data-s", str(UR_FAKE_STALE_S), *state_args,
                                 "--exit-when-parent-dies"])
        kids.start("yam_driver", ["drivers.yam_arm", "--rig", str(rig_path), "--arm", "neck", *bus_args,
                                  *state_args,
                                  "--log", str(tmp_path / "neck.jsonl"), "--exit-when-parent-dies"])
        kids.start("camera", ["drivers.sim_camera", "--rig", str(rig_path), "--mode", "rgbd"])
        time.sleep(2.0)  # let the drivers finish importing before deploy's own start-up load
        kids.check_alive()
        deploy_log = open(tmp_path / "deploy.log", "w")
        deploy = subprocess.Popen([sys.executable, "-m", "agrt.cli", "deploy", "--robot", "ur5", "--policy", str(pol),
                                   "--rig", str(rig_path), "--run-dir", str(run)], cwd=REPO, text=True,
                                  stdout=deploy_log, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        deploy_log.close()
        code = deploy.wait(DEPLOY_TIMEOUT_S)
        t_deploy = time.monotonic() - t_start
        out = (tmp_path / "deploy.log").read_text()[-4000:]
        kids.check_alive()  # no driver died during the episode
        ur_log = _ur_log(fake, 1.0 / ur5.native_rate_hz)
        fake_state = fake.state()
    finally:
        if deploy is not None and deploy.poll() is None:
            deploy.send_signal(signal.SIGINT)  # the runtime stops the arms first
            try:
                deploy.wait(10.0)
            except subprocess.TimeoutExpired:
                deploy.kill()
                deploy.wait()
        codes = kids.stop()
        fake.close()
    sets = [ln for ln in fake_state.get("gripper_log", []) if ln.startswith("SET")]
    diag = (f"{out}\n--- ur_driver: {kids.tail('ur_driver')}\n--- yam_driver: {kids.tail('yam_driver')}"
            f"\n--- Robotiq SET lines ({len(sets)}), last: {sets[-6:]}; width {fake_state.get('gripper_width_m')}")
    assert code == 0, diag
    assert "episode terminated" in out, diag
    report = json.loads((run / "report.json").read_text())
    assert report["outcome"] == "terminated" and report["reason"] == "termination flag"
    assert report["chunks_executed"] + report["chunks_clipped"] >= 3, report
    assert codes["ur_driver"] == 0 and codes["yam_driver"] == 0, (codes, diag)

    # The fake UR received servoJ that moved its arm: thousands, obeyed, well away from home.
    assert len(ur_log["q_cmd"]) > 2000, len(ur_log["q_cmd"])
    assert ur_log["applied"].mean() > 0.95
    moved_rad = np.abs(ur_log["q_actual"] - ur5.q_home_rad).max(axis=0)
    assert moved_rad.max() > 0.2, moved_rad
    assert float(np.abs(np.asarray(fake_state["q_rad"]) - ur5.q_home_rad).max()) > 0.05
    # Differences over 50 ms, not the simulator log's 10 ms: receipt times carry ~1 ms of delivery
    # jitter, which over 10 ms reads as +-10 rad/s^2 (measured 4.4-4.6 against the 4.0 limit).
    assert command_limit_violations(ur_log, ur5, window_s=0.05) == []
    # The gripper closed on the object through the Robotiq socket (pre-grasp).
    assert fake_state["gripper_width_m"] < 0.08, fake_state["gripper_width_m"]

    # The neck's applied commands (yam driver log) within limits, and it moved.
    neck = load_sim_log(tmp_path / "neck.jsonl")
    assert len(neck["t_ns"]) > 1000
    assert command_limit_violations(neck, yam) == []
    assert np.abs(neck["q_cmd"] - yam.q_home_rad).max() > 0.01
    print(f"deploy on hardware fakes: {t_deploy:.1f} s to episode end, {len(ur_log['q_cmd'])} servoJ, "
          f"manip moved up to {moved_rad.max():.3f} rad, chunks {report['chunks_executed']}")
