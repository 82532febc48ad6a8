#!/usr/bin/env python
"""Build a task's reference policy (agrt.tasks.reference_policy) as a policy file.

    python tools/build_task_policy.py --task book --out book_av.pt [--no-active-vision]

The module reads only the point cloud; ``--no-active-vision`` builds the fixed-head variant
(same module and parameters, head output always identity). No learned weights.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt.tasks.reference_policy import save_task_policy  # noqa: E402
from agrt.tasks.spec import load_task  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True, help="task name (configs/tasks/<name>.yaml) or file")
    ap.add_argument("--out", required=True, type=Path, help="output file (.pt or .pt2)")
    ap.add_argument("--no-active-vision", action="store_true", help="fixed-head variant")
    args = ap.parse_args(argv)
    meta = save_task_policy(load_task(args.task), args.out, not args.no_active_vision)
    print(f"wrote {args.out} ({meta.name}, content_hash {meta.content_hash[:12]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
