"""End to end over loopback: `agrt deploy --dry-run` with simulator drivers, camera and
streamer in separate processes, on simulated time; then the simulator's logs are checked
against the policy, and a second run beside a CPU hog must command the arms identically."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from agrt.config import load_robot, load_rig
from agrt.runtime.assemble import build_arms, build_scene
from agrt.runtime.verify import (collisions_in_log, command_limit_violations, command_log_digest, late_ticks,
                                 placement_errors)
from drivers.tracking import JERK_HORIZON_S, RESYNC_S
from drivers.sim_log import load_sim_log
from e2e_util import agrt, policy_file, rig_copy

from conftest import free_base_port

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("robot", ["ur5", "flexiv_rizon4"])
def test_dry_run_episode(tmp_path, robot):
    rig_path = rig_copy(tmp_path, robot, free_base_port(), f"e2e_{robot}")
    pol = policy_file(tmp_path)
    run = tmp_path / "run"
    r = agrt("deploy", "--robot", robot, "--policy", str(pol), "--dry-run", "--rig", str(rig_path),
             "--run-dir", str(run))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "episode terminated" in r.stdout and "latency per stage (model: fixed" in r.stdout
    report = json.loads((run / "report.json").read_text())
    assert report["outcome"] == "terminated"
    assert report["latency_model"]["kind"] == "fixed" and report["clock"]["sim_s"] > 5
    assert report["latency"]["policy"]["p50_ms"] == report["latency_model"]["stage_ms"]["policy"]
    assert report["chunks_executed"] + report["chunks_clipped"] >= 3
    for stage in ("perception", "policy", "planning", "obs_to_plan"):
        assert report["latency"][stage]["n"] >= 3, stage
    assert report["streamer"]["ticks"] > 1000

    rig = load_rig(rig_path)
    kin = build_arms(rig)
    # Limits as the simulator applied them (finite differences of the applied commands).
    for role, p in rig.arms.items():
        log = load_sim_log(run / f"{role}.jsonl")
        assert len(log["t_ns"]) > 1000
        # Windows next to a late setpoint (extrapolated past the driver's 8 ms jerk horizon), and
        # the driver's blend onto the resumed stream after it, are left out: the re-sync reads as
        # up to ~2 rad/s^2 over 10 ms (docs/runtime.md). Such ticks must stay rare.
        assert command_limit_violations(log, load_robot(p.robot), skip_late_s=JERK_HORIZON_S,
                                        skip_after_s=RESYNC_S) == []
        assert late_ticks(log, JERK_HORIZON_S).mean() < 0.1
    # Arms vs arms vs table/obstacles, no padding: real contact only.
    assert collisions_in_log(run, build_scene(rig, kin, padding_m=0.0)) == []
    # The object went where the policy said, and the neck followed the head trajectory.
    e = placement_errors(run, kin, rig.task.T_obj_ee.T())
    assert len(e["obj_pos"]) >= 10 and len(e["neck_pos"]) >= 10
    assert e["obj_pos"].max() <= 0.002 and np.degrees(e["obj_rot"].max()) <= 1.0
    assert e["neck_pos"].max() <= 0.002 and np.degrees(e["neck_rot"].max()) <= 1.0
    # Chunks that find the arm at rest: their first waypoint is reached late (limits), not missed.
    assert e["catch_up_pos"].max() <= 0.01
    # A replanned chunk is joined within REPLAN_JOIN_S of its first step, lagging it meanwhile by at most
    # what successive observations changed the plan by (a few cm at most).
    assert e["blend_pos"].size == 0 or e["blend_pos"].max() <= 0.03


def _deploy_twice(tmp_path, robot: str, hog: bool):
    rig_path = rig_copy(tmp_path, robot, free_base_port(), f"det_{robot}_{int(hog)}")
    pol = policy_file(tmp_path)
    run = tmp_path / ("hog" if hog else "idle")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hog)]
    try:
        r = agrt("deploy", "--robot", robot, "--policy", str(pol), "--dry-run", "--rig", str(rig_path),
                 "--run-dir", str(run), timeout_s=400)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return run, json.loads((run / "report.json").read_text())


def test_simulated_time_commands_the_arms_identically_beside_a_cpu_hog(tmp_path):
    """Lockstep: what the arms are commanded depends on the seed and the configs, never on the
    machine's load (the ports and rig ids differ between the two runs too)."""
    run_a, rep_a = _deploy_twice(tmp_path, "ur5", hog=False)
    run_b, rep_b = _deploy_twice(tmp_path, "ur5", hog=True)
    assert command_log_digest(run_a) == command_log_digest(run_b)
    assert rep_a["states"] == rep_b["states"] and rep_a["chunks"] == rep_b["chunks"]
    assert rep_a["termination_p"] == rep_b["termination_p"]
