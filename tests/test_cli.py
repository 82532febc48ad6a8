"""The command line: `agrt check`, and bad input that must stop `agrt deploy` before anything starts."""

from __future__ import annotations

import yaml

from agrt.config.load import REPO_ROOT
from e2e_util import agrt, policy_file, rig_copy

from conftest import free_base_port


def test_check_accepts_both_rigs_and_a_policy(tmp_path):
    pol = policy_file(tmp_path)
    for robot in ("ur5", "flexiv_rizon4"):
        r = agrt("check", "--robot", robot, "--policy", str(pol))
        assert r.returncode == 0, r.stderr
        assert "homes collision-free" in r.stdout and "policy reference-book: ok" in r.stdout


def test_deploy_refuses_a_file_that_is_not_a_policy(tmp_path):
    bogus = tmp_path / "book.pt"
    bogus.write_text("not a policy")
    run = tmp_path / "run"
    r = agrt("deploy", "--robot", "ur5", "--policy", str(bogus), "--dry-run", "--run-dir", str(run))
    assert r.returncode == 2
    assert "book.pt" in r.stderr and "policy" in r.stderr.lower()
    assert not run.exists()  # nothing was started


def test_deploy_refuses_an_unknown_rig_key(tmp_path):
    p = rig_copy(tmp_path, "ur5", free_base_port(), "cli")
    d = yaml.safe_load(p.read_text())
    d["streamer"] = {"rate_hz": 500.0, "deadline_s": 0.02}
    p.write_text(yaml.safe_dump(d))
    r = agrt("deploy", "--robot", "ur5", "--policy", str(policy_file(tmp_path)), "--dry-run", "--rig", str(p))
    assert r.returncode == 2
    assert str(p) in r.stderr and "streamer.deadline_s" in r.stderr and "unknown key" in r.stderr


def test_deploy_refuses_an_out_of_range_value_naming_the_range(tmp_path):
    p = rig_copy(tmp_path, "ur5", free_base_port(), "cli2", **{"streamer.rate_hz": 5000.0})
    r = agrt("check", "--robot", "ur5", "--rig", str(p))
    assert r.returncode == 2
    assert "streamer.rate_hz" in r.stderr and "5000" in r.stderr and "2000" in r.stderr


def test_unknown_robot_lists_the_known_ones():
    r = agrt("check", "--robot", "ur10")
    assert r.returncode == 2 and "ur5_yam" in r.stderr and "flexiv_rizon4_yam" in r.stderr


def test_rig_for_another_robot_is_refused(tmp_path):
    rig = REPO_ROOT / "configs" / "rigs" / "flexiv_rizon4_yam.yaml"
    r = agrt("check", "--robot", "ur5", "--rig", str(rig))
    assert r.returncode == 2 and "manipulator.robot" in r.stderr
