"""tools/eval_table.py on hand-made reports: Table I cells and the excursion count/size."""

from __future__ import annotations

import json
import sys

from agrt.config.load import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "tools"))
import eval_table  # noqa: E402


def _report(task, robot, variant, stages, violations):
    eps = [{"limit_violations": {"manip": v}} for v in violations]
    return {"task": task, "robot": robot, "variant": variant, "episodes": len(eps), "stage_successes": stages,
            "failures": {"success": stages[2]}, "arm_collision_episodes": 0, "wall_s": 12.0,
            "episodes_detail": eps}


def test_table_one_and_detail_count_what_the_reports_say(tmp_path, capsys):
    acc = "acceleration of joint 2 reaches +4.400 (limit 4.000) over 5 ticks at t = 1.0 s (seq 9, setpoint), 1 sample(s) over"
    a = _report("book", "ur5", "active vision", [2, 2, 1], [[], [acc]])
    a["margin_intrusion_episodes"] = 1  # a report that counts contact and padding apart
    b = _report("pour", "ur5", "active vision", [2, 1, 0], [["position of joint 0 = 7.0 outside"], []])
    paths = []
    for i, r in enumerate((a, b)):
        paths.append(tmp_path / f"{i}.json")
        paths[-1].write_text(json.dumps(r))
    assert eval_table.main([str(p) for p in paths]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("ur5, active vision"))
    assert " 2/2    2/2    1/2 " in row and " 2/2    1/2    0/2 " in row and "-" in row  # bread missing
    assert "| book | ur5 | active vision | 2/2 | 2/2 | 1/2 | success 1 | 0 (1) | 0 | 1 (10 %) | 12 s |" in out
    assert "| pour | ur5 | active vision | 2/2 | 1/2 | 0/2 | success 0 | 0 (padded check) | 1 | 0 (0 %) | 12 s |" in out
