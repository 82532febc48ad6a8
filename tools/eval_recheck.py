#!/usr/bin/env python
"""Recount arm collisions of an `agrt eval` report as contact (no padding) and inside the
planner padding, from the episodes' simulator logs; writes eval_rechecked.json beside it.

    python tools/eval_recheck.py DIR/eval.json [...]

Reports written before `agrt eval` split the two counted the padded check as a collision.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt.config import load_rig  # noqa: E402
from agrt.runtime.assemble import build_arms, build_scene  # noqa: E402
from agrt.runtime.verify import collisions_in_log  # noqa: E402


def recheck(report_path: Path) -> dict:
    doc = json.loads(report_path.read_text())
    for i, ep in enumerate(doc["episodes_detail"]):
        ep_dir = report_path.parent / f"ep_{i:03d}"
        rig = load_rig(ep_dir / "rig.yaml")
        kin = build_arms(rig)
        ep["arm_collisions"] = collisions_in_log(ep_dir, build_scene(rig, kin, padding_m=0.0))[:5]
        ep["margin_intrusions"] = collisions_in_log(ep_dir, build_scene(rig, kin))[:5]
    doc["arm_collision_episodes"] = sum(bool(e["arm_collisions"]) for e in doc["episodes_detail"])
    doc["margin_intrusion_episodes"] = sum(bool(e["margin_intrusions"]) for e in doc["episodes_detail"])
    return doc


def main(argv: list[str] | None = None) -> int:
    for p in map(Path, argv if argv is not None else sys.argv[1:]):
        doc = recheck(p)
        (p.parent / "eval_rechecked.json").write_text(json.dumps(doc, indent=1, default=str))
        print(f"{p}: contact in {doc['arm_collision_episodes']} episode(s), inside the padding in "
              f"{doc['margin_intrusion_episodes']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
