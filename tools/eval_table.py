"""Combine `agrt eval` reports (eval.json) into the paper's Table I and a detail table.

    python tools/eval_table.py runs/eval-*/eval.json [--markdown]

Table I: one row per (robot, variant), stage successes out of N per task. Detail: per report
the failure classes, episodes with an arm collision in the command log, with a position-limit
violation, with a 10 ms velocity/acceleration excursion over the limit (and the largest excursion the
reports name, in % of the limit: each report names an episode's first over-limit sample per
kind, not its peak), and the wall time.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

TASKS = ("book", "bread", "pour")
_REACHES = re.compile(r"reaches ([+-][0-9.]+) \(limit ([0-9.]+)\)")


def load(paths: list[Path]) -> list[dict]:
    reports = []
    for p in paths:
        try:
            reports.append(json.loads(Path(p).read_text()))
        except (OSError, json.JSONDecodeError) as e:
            raise SystemExit(f"{p}: not a readable eval.json ({e})")
    return reports


def excursions(report: dict) -> tuple[int, int, float]:
    """(episodes with a position violation, with a vel/acc excursion, largest excursion in %)."""
    pos = dyn = 0
    worst = 0.0
    for ep in report["episodes_detail"]:
        texts = [v for vs in ep.get("limit_violations", {}).values() for v in vs]
        pos += any(t.startswith("position") for t in texts)
        dyn_texts = [t for t in texts if not t.startswith("position")]
        dyn += bool(dyn_texts)
        for t in dyn_texts:
            m = _REACHES.search(t)
            if m:
                worst = max(worst, 100.0 * (abs(float(m.group(1))) / float(m.group(2)) - 1.0))
    return pos, dyn, worst


def table_one(reports: list[dict]) -> str:
    rows: dict[tuple[str, str], dict[str, str]] = {}
    for r in reports:
        n, s = r["episodes"], r["stage_successes"]
        rows.setdefault((r["robot"], r["variant"]), {})[r["task"]] = "  ".join(f"{c:>2d}/{n:<2d}" for c in s)
    head = f"{'':34s}" + "".join(f"{t:^24s}" for t in TASKS)
    sub = f"{'':34s}" + "".join(f"{'S1     S2     S3':^24s}" for _ in TASKS)
    lines = [head, sub]
    for (robot, variant), cells in sorted(rows.items()):
        lines.append(f"{robot + ', ' + variant:34s}" + "".join(f"{cells.get(t, '-'):^24s}" for t in TASKS))
    return "\n".join(lines)


def detail(reports: list[dict]) -> str:
    out = ["| task | robot | variant | S1 | S2 | S3 | failures | arm contact (inside padding) | pos. limit | vel/acc > limit (largest named) | time |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(reports, key=lambda r: (r["task"], r["robot"], r["variant"])):
        n, s = r["episodes"], r["stage_successes"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items(), key=lambda kv: -kv[1]))
        pos, dyn, worst = excursions(r)
        extra = " (interrupted)" if r.get("interrupted") else ""
        out.append(f"| {r['task']} | {r['robot']} | {r['variant']}{extra} | {s[0]}/{n} | {s[1]}/{n} | {s[2]}/{n} | "
                   f"{fails} | {_collisions(r)} | {pos} | {dyn} ({worst:.0f} %) | {r['wall_s']:.0f} s |")
    return "\n".join(out)


def _collisions(r: dict) -> str:
    """Episodes with contact (inside the padding); reports from before the split counted the
    padded check as a collision."""
    if "margin_intrusion_episodes" in r:
        return f"{r['arm_collision_episodes']} ({r['margin_intrusion_episodes']})"
    return f"{r['arm_collision_episodes']} (padded check)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="+", type=Path, help="eval.json files")
    a = ap.parse_args(argv)
    reports = load(a.reports)
    print(table_one(reports))
    print()
    print(detail(reports))
    return 0


if __name__ == "__main__":
    sys.exit(main())
