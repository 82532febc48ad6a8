"""`agrt hil` against the simulator driver over a real loopback bus, the safety gate, and the
harness's own arithmetic (excursions, durations, lag estimate, threshold overrides)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from agrt.cli import main
from agrt.config import load_robot
from agrt.config.load import REPO_ROOT
from agrt.errors import ConfigError
from agrt.hil import motion
from agrt.hil.plot import BOTTOM_PX, PANEL_H_PX, TOP_PX, W_PX
from agrt.hil.result import THRESHOLDS, parse_overrides
from agrt.hil.scenarios import SCENARIOS
from e2e_util import agrt

# The test is about the harness, not this loaded 2-core machine's scheduling: 30 ms of slack.
TOL = ("--timing-tol-s", "0.03")


def _report(out) -> dict:
    return json.loads((out / "hil_report.json").read_text())


def _checks(scenario: dict) -> dict[str, dict]:
    return {c["metric"]: c for c in scenario["checks"]}


def test_all_scenarios_pass_on_the_simulator_and_write_report_and_plot(tmp_path):
    out = tmp_path / "hil"
    r = agrt("hil", "--robot", "ur5", "--out", str(out), *TOL, timeout_s=90)
    assert r.returncode == 0, r.stdout + r.stderr
    doc = _report(out)
    assert doc["passed"] and doc["driver_kind"] == "sim" and not doc["real"]
    assert doc["driver_info"]["robot"] == "ur5" and doc["driver_info"]["native_rate_hz"] == 500
    assert doc["bus"]["rig_id"] != "ur5_yam"  # isolated from the rig's real bus
    sc = {s["name"]: s for s in doc["scenarios"]}
    assert list(sc) == list(SCENARIOS) and all(s["status"] == "pass" for s in sc.values())
    for s in sc.values():
        assert s["checks"] and all(c["ok"] for c in s["checks"]), s
        assert s["name"] in r.stdout
    period = 1 / 500
    est = _checks(sc["estop"])
    assert est["reaction_s"]["threshold"] == pytest.approx(2 * period + 0.03)
    assert est["reaction_s"]["value"] < est["reaction_s"]["threshold"]
    assert sc["estop"]["metrics"]["rejected_after_estop"] > 0  # the stream went on and was refused
    stale = _checks(sc["stale_stream"])
    # The driver stops once the last setpoint's 50 ms deadline has passed, not before (to one
    # 2 ms tick: detection is timed on the driver's tick grid; a loaded VM read 49.966 ms).
    assert 0.05 - period <= stale["detect_s"]["value"] <= stale["detect_s"]["threshold"]
    assert stale["expired_setpoint_rejected"]["ok"]
    killed = sc["runtime_killed"]["metrics"]
    assert killed["n_child_setpoints"] > 50 and 0.0 <= killed["last_setpoint_to_kill_s"] < 0.05
    lat = sc["latency"]["metrics"]
    assert 0 < lat["apply_p50_s"] <= lat["apply_p99_s"] and lat["n_setpoints"] > 300
    small = sc["small_moves"]["metrics"]
    assert max(abs(d) for d in small["delta_rad"]) == pytest.approx(0.1)
    assert max(small["peak_speed_rad_s"]) <= 0.1 * 1.6 + 1e-9  # 10 % of the slowest joint's limit
    assert sc["restart"]["metrics"]["restart_s"] > 0 and _checks(sc["restart"])["restarted_disabled"]["ok"]
    assert doc["environment"]["python"] and doc["driver_exit_code"] == 0
    img = cv2.imread(str(out / "hil_joints.png"))
    assert img.shape == (TOP_PX + 6 * PANEL_H_PX + BOTTOM_PX, W_PX, 3)
    b, g, rr = (img[..., i].astype(int) for i in range(3))
    assert np.sum((rr > 150) & (b < 100)) > 1000 and np.sum((b > 150) & (rr < 100)) > 1000  # both curves


def test_a_failed_check_gives_exit_1_and_names_it(tmp_path):
    out = tmp_path / "hil"
    r = agrt("hil", "--robot", "ur5", "--scenario", "stale_stream", "--threshold", "stale_stream.detect_s=0.01",
             "--out", str(out), *TOL, timeout_s=60)
    assert r.returncode == 1, r.stdout + r.stderr
    doc = _report(out)
    (s,) = doc["scenarios"]
    assert not doc["passed"] and s["status"] == "fail"
    c = _checks(s)["detect_s"]
    # The real stop, at the deadline: the driver stamps its state at the tick's scheduled time,
    # up to one 2 ms period before the tick that noticed the expiry.
    assert not c["ok"] and c["threshold"] == 0.01 and c["value"] >= s["metrics"]["expiry_s"] - 0.002
    assert "!detect_s" in r.stdout and "FAIL" in r.stdout
    assert _checks(s)["rest_s"]["ok"]  # its default follows the override; the arm still came to rest


def test_a_driver_that_dies_at_start_is_reported_with_its_output(tmp_path):
    out = tmp_path / "hil"
    r = agrt("hil", "--robot", "ur5", "--driver-arg=--no-such-flag", "--out", str(out), timeout_s=60)
    assert r.returncode == 1
    assert "driver process (sim) exited with code 2" in r.stderr and "--no-such-flag" in r.stderr
    (s,) = _report(out)["scenarios"]
    assert s["name"] == "connect" and s["status"] == "error"


def test_neck_arm_small_moves(tmp_path):
    out = tmp_path / "hil"
    r = agrt("hil", "--robot", "yam", "--scenario", "small_moves", "--amplitude-rad", "0.05", "--out", str(out),
             *TOL, timeout_s=60)
    assert r.returncode == 0, r.stdout + r.stderr
    doc = _report(out)
    assert doc["arm"] == "neck" and doc["driver_info"]["native_rate_hz"] == 250
    assert max(abs(d) for d in doc["scenarios"][0]["metrics"]["delta_rad"]) == pytest.approx(0.05)


def test_attach_to_a_running_driver_skips_restart_and_leaves_it_running(tmp_path, bus_cfg):
    drv = subprocess.Popen([sys.executable, "-m", "drivers.sim_arm", "--rig", "ur5_yam", "--arm", "manip",
                            "--rig-id", bus_cfg.rig_id, "--base-port", str(bus_cfg.base_port),
                            "--exit-when-parent-dies"], cwd=REPO_ROOT)
    try:
        out = tmp_path / "hil"
        r = agrt("hil", "--robot", "ur5", "--attach", "--fake", "--rig-id", bus_cfg.rig_id, "--base-port",
                 str(bus_cfg.base_port), "--scenario", "latency", "--scenario", "restart", "--out", str(out),
                 *TOL, timeout_s=60)
        assert r.returncode == 0, r.stdout + r.stderr
        lat, rst = _report(out)["scenarios"]
        assert lat["status"] == "pass" and rst["status"] == "skip" and "cannot restart" in rst["notes"][0]
        assert drv.poll() is None  # the harness does not stop a driver it did not start
    finally:
        drv.terminate()
        drv.wait(10)


def test_real_is_refused_without_confirmation_and_nothing_starts(tmp_path, capsys):
    """In-process: every refusal happens before a process or session exists."""
    out = tmp_path / "hil"

    def hil(*args: str) -> tuple[int, str, str]:
        code = main(["hil", "--robot", "ur5", "--out", str(out), *args])
        cap = capsys.readouterr()
        return code, cap.out, cap.err

    code, _, err = hil("--real", "--driver", "ur_rtde")
    assert code == 2 and "--i-understand-this-moves-the-robot" in err
    code, _, err = hil("--real", "--i-understand-this-moves-the-robot")
    assert code == 2 and "driver kind 'sim'" in err  # the simulator is not a real arm
    code, _, err = hil("--driver", "ur_rtde")
    assert code == 2 and "--fake" in err  # a hardware driver needs --real or --fake
    code, _, err = hil("--attach")
    assert code == 2 and "--attach may reach real hardware" in err
    code, outp, err = hil("--real", "--i-understand-this-moves-the-robot", "--driver", "no_such",
                          "--speed-scale", "0.5")
    assert code == 2 and "unknown driver kind" in err
    assert "REAL ARM" in outp and "clamped to 0.25" in outp  # what would move, printed first
    code, _, err = hil("--amplitude-rad", "0.3")
    assert code == 2 and "--amplitude-rad 0.3" in err
    assert not out.exists()


# ---------------------------------------------------------------------- the harness's arithmetic
def test_excursion_stays_inside_the_limits_with_margin():
    robot = load_robot("yam")
    lo, hi = robot.q_min_rad, robot.q_max_rad
    q0 = robot.q_home_rad.copy()
    q0[1] = lo[1] + 0.08  # 3 cm of room below the margin: moves up instead
    q0[2] = hi[2] - 0.07  # 2 cm of room above: moves down
    d = motion.excursion(q0, lo, hi, 0.5)
    assert np.all(np.abs(d) <= motion.MAX_AMPLITUDE_RAD + 1e-12)
    assert d[1] > 0 and d[2] < 0
    margin = motion.LIMIT_MARGIN_RAD - 1e-12
    assert np.all(q0 + d <= hi - margin) and np.all(q0 + d >= lo + margin)
    with pytest.raises(ConfigError, match="no joint can move"):
        motion.excursion(lo + 0.05, lo, lo + 0.1, 0.1)


def test_duration_keeps_peak_speed_and_acceleration_within_scale():
    delta = np.array([0.1, -0.05, 0.0])
    v, a = np.array([1.6, 1.0, 2.0]), np.array([4.0, 0.5, 8.0])
    T = motion.duration_s(delta, v, a, 0.1)
    plan = motion.cosine(np.zeros(3), delta, T)
    ts = np.linspace(0, T, 2001)
    dq = np.array([plan(t)[1] for t in ts])
    ddq = np.array([plan(t)[2] for t in ts])
    assert np.all(np.abs(dq).max(0) <= 0.1 * v + 1e-12) and np.all(np.abs(ddq).max(0) <= 0.1 * a + 1e-12)
    assert max(np.max(np.abs(dq).max(0) / v), np.max(np.abs(ddq).max(0) / a)) == pytest.approx(0.1, rel=1e-3)
    np.testing.assert_allclose(plan(T)[0], delta)


def test_tracking_errors_finds_the_delay():
    q0, delta = np.zeros(2), np.array([0.1, -0.1])
    plan = motion.cosine(q0, delta, 1.0)
    t_ns = np.arange(0, 1_200_000_000, 2_000_000, dtype=np.int64)
    meas = np.array([plan(max(0.0, t / 1e9 - 0.025))[0] for t in t_ns])  # the arm lags by 25 ms
    e = motion.tracking_errors(t_ns, meas, plan, 0)
    assert e["lag_s"] == pytest.approx(0.025, abs=0.0011) and e["err_rms_at_lag_rad"] < 1e-4
    assert e["err_max_rad"] == pytest.approx(0.1 * math.pi / 2 * 0.025, rel=0.05)  # v_peak * lag


def test_threshold_overrides_are_validated():
    assert parse_overrides(["estop.reaction_s=0.004"]) == {"estop.reaction_s": 0.004}
    for bad in ("estop.reaction=1", "estop.reaction_s", "estop.reaction_s=fast", "estop.reaction_s=nan"):
        with pytest.raises(ConfigError, match="--threshold"):
            parse_overrides([bad])
    assert all(name.split(".")[0] in SCENARIOS for name in THRESHOLDS)
