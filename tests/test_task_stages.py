"""Stage detectors on synthetic object tracks, failure classes, the Table I printout, and one
evaluated episode through the whole dry-run path (slow)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agrt.config.load import REPO_ROOT
from agrt.geometry import make_T, rot_x
from agrt.tasks.eval import classify, run_eval, table
from agrt.tasks.scene import sample_scene
from agrt.tasks.spec import load_task
from agrt.tasks.stages import ObjectTrack, contacts, evaluate_stages


def _track(points, tilts=None, attached=True) -> ObjectTrack:
    Ts = np.stack([make_T(rot_x(0.0 if tilts is None else tilts[i]), np.asarray(p, float))
                   for i, p in enumerate(points)])
    return ObjectTrack(np.arange(len(points), dtype=np.int64) * 10_000_000, Ts, np.full(len(points), attached))


def _line(a, b, n=60):
    return [np.asarray(a) + (np.asarray(b) - np.asarray(a)) * s for s in np.linspace(0, 1, n)]


def test_book_stages_accumulate_along_an_insertion():
    task, sc = load_task("book"), sample_scene(load_task("book"), 3)
    tgt = sc.T_world_target[:3, 3]
    path = _line([0.15, -0.10, 0.19], tgt + [0, 0, 0.15]) + _line(tgt + [0, 0, 0.15], tgt)
    st = evaluate_stages(task, sc, _track(path), [])
    assert [s["reached"] for s in st] == [True, True, True]
    assert st[0]["t_s"] < st[1]["t_s"] <= st[2]["t_s"]


def test_stopping_short_or_touching_fails_the_last_stage_with_the_reason():
    task, sc = load_task("book"), sample_scene(load_task("book"), 3)
    tgt = sc.T_world_target[:3, 3]
    short = _line([0.15, -0.10, 0.19], tgt + [0, 0, 0.15]) + _line(tgt + [0, 0, 0.15], tgt + [0, 0, 0.05])
    st = evaluate_stages(task, sc, _track(short), [])
    assert [s["reached"] for s in st] == [True, True, False] and "final region" in st[2]["why_not"]
    full = short + _line(tgt + [0, 0, 0.05], tgt)
    st = evaluate_stages(task, sc, _track(full), [(0, "book_1")])
    assert not st[2]["reached"] and "book_1" in st[2]["why_not"]


def test_a_stage_counts_only_after_the_previous_one():
    task, sc = load_task("book"), sample_scene(load_task("book"), 3)
    tgt = sc.T_world_target[:3, 3]
    st = evaluate_stages(task, sc, _track([tgt] * 5, attached=False), [])
    assert not any(s["reached"] for s in st)  # never carried: nothing counts


def test_pour_needs_the_spout_over_the_cup_and_the_tilt():
    task, sc = load_task("pour"), sample_scene(load_task("pour"), 1)
    tgt = sc.T_world_target[:3, 3]
    path = _line([0.30, 0.12, 0.17], [0.50, 0.0, 0.32]) + _line([0.50, 0.0, 0.32], tgt)
    upright = evaluate_stages(task, sc, _track(path), [])
    assert [s["reached"] for s in upright] == [True, False, False]  # passed the screen, never tilted
    tilts = np.r_[np.zeros(60), np.linspace(0.0, load_task("pour").policy.tilt_rad, 60)]  # towards +y
    tilted = evaluate_stages(task, sc, _track(path, tilts), [])
    assert [s["reached"] for s in tilted] == [True, True, True]


def test_contact_with_a_scene_box_is_found_and_clearance_is_not_contact():
    task = load_task("book")
    sc = sample_scene(task, 3)
    book0 = next(b for b in sc.boxes if b.name.startswith("book_"))
    c = book0.pose.T()[:3, 3]
    hits = contacts(_track([c + [0, 0, 0.30], c + [0, 0, 0.12]]), sc, task.object.size_m)
    assert [h[1] for h in hits] == [book0.name]  # only the sample inside it


def test_failure_classes_read_the_reason():
    ok = [{"reached": True}] * 3
    bad = [{"reached": True}, {"reached": False}, {"reached": False}]
    assert classify({"reason": "x"}, ok) == "success"
    assert classify({"reason": "PlanningError: 3 consecutive chunks rejected; last: manip collision at step 2: x",
                     "rejections": []}, bad) == "collision predicted and avoided"
    assert classify({"reason": "PlanningError: manip ik at step 3: IK residual", "rejections": []}, bad) == "IK"
    assert classify({"reason": "SafetyStop: 3 consecutive steps failed; last: QualityGateError: gate",
                     "rejections": []}, bad) == "perception gate"
    assert classify({"reason": "SafetyStop: episode exceeded max_duration_s = 40 s", "rejections": []},
                    bad) == "timeout"
    assert classify({"reason": "termination flag", "outcome": "terminated", "rejections": []},
                    bad) == "wrong target (terminated elsewhere)"


def test_table_has_the_layout_of_table_one():
    eps = [{"stages": [{"reached": a}, {"reached": b}, {"reached": c}]} for a, b, c in
           [(1, 1, 1), (1, 1, 0), (1, 0, 0), (0, 0, 0)]]
    text = table("book", {"active vision": eps})
    assert "Stage 1" in text and "Stage 3" in text and "3/4" in text and "2/4" in text and "1/4" in text


@pytest.mark.slow
def test_one_book_episode_through_agrt_eval(tmp_path, bus_cfg):
    lines: list[str] = []
    summary = run_eval("book", "ur5", 1, 101, True, tmp_path, base_port=bus_cfg.base_port, say=lines.append)
    report = json.loads((tmp_path / "eval.json").read_text())
    ep = report["episodes_detail"][0]
    assert summary["episodes"] == 1 and len(ep["stages"]) == 3
    assert ep["arm_collisions"] == [] and ep["failure"]  # classified, never a collision in the log
    assert "margin_intrusions" in ep and "margin_intrusion_episodes" in summary
    assert not any(v.startswith("position") for vs in ep["limit_violations"].values() for v in vs)
    assert (tmp_path / "ep_000" / "picture.png").stat().st_size > 10_000
    assert any("Stage 1" in x for x in lines) and any("1/1 seed 101" in x for x in lines)
    assert ep["stages"][0]["reached"], ep  # the book at least reaches the shelf


@pytest.mark.slow
def test_ctrl_c_ends_agrt_eval_after_the_interrupted_episode(tmp_path, bus_cfg):
    """SIGINT during episode 1 of 3: the runtime stops the arms (deploy's exit 130), the
    evaluation stops there, says so, and eval.json counts no episode (none finished)."""
    out = tmp_path / "ev"
    p = subprocess.Popen([sys.executable, "-m", "agrt.cli", "eval", "--task", "bread", "--robot", "ur5",
                          "--episodes", "3", "--seed", "5", "--out", str(out), "--base-port", str(bus_cfg.base_port)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + 120
        while not (out / "ep_000" / "manip.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)  # inside the episode
        p.send_signal(signal.SIGINT)
        text, _ = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, text[-2000:]
    assert "interrupted in episode 1/3" in text
    report = json.loads((out / "eval.json").read_text())
    assert report["interrupted"] is True and report["episodes"] == 0
    assert not (out / "ep_001").exists()
