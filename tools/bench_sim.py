"""How fast the dry run goes on simulated time, against the wall-clock rehearsal in the same run.

    python tools/bench_sim.py [--robot ur5] [--step-ms 2,10] [--no-baseline] [--out DIR]

Runs the README demo (`agrt deploy --robot R --policy book.pt --dry-run`) once with
`--realtime` (the baseline: simulated time = wall time by construction) and once per step size
on simulated time. Prints per run: wall seconds of the episode, simulated seconds, their ratio,
CPU seconds of all processes, the ratio against the baseline's wall time, and which participant
held the steps how long (the clock authority's accounting: the participant that acknowledged a
step last held it). The episodes must also end the same way (terminated).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt import timing  # noqa: E402
from agrt.config.load import REPO_ROOT  # noqa: E402


def _rig_with_step(tmp: Path, robot: str, step_ms: float) -> Path:
    d = yaml.safe_load((REPO_ROOT / "configs" / "rigs" / f"{robot}_yam.yaml").read_text())
    d.setdefault("sim", {})["step_ms"] = step_ms
    p = tmp / f"{robot}_step{step_ms:g}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _cpu_children_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    s = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime + s.ru_utime + s.ru_stime


def _episode(robot: str, policy: Path, rig: Path, run_dir: Path, realtime: bool) -> dict:
    from agrt.runtime.deploy import deploy

    lines: list[str] = []
    c0, t0 = _cpu_children_s(), timing.perf_s()
    code = deploy(robot, str(policy), str(rig), True, run_dir, say=lines.append, realtime=realtime)
    wall_s, cpu_s = timing.perf_s() - t0, _cpu_children_s() - c0
    report = json.loads((run_dir / "report.json").read_text())
    states = report["states"]
    ep_s = (states[-1][1] - states[0][1]) / 1e9 if states else float("nan")  # connect .. last state
    return {"code": code, "outcome": report["outcome"], "wall_s": wall_s, "cpu_s": cpu_s, "episode_s": ep_s,
            "clock": report.get("clock", {})}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="ur5", choices=["ur5", "flexiv_rizon4"])
    ap.add_argument("--step-ms", default="2,10", help="comma-separated lockstep step sizes")
    ap.add_argument("--no-baseline", action="store_true", help="skip the --realtime run")
    ap.add_argument("--out", type=Path, help="keep the run directories here")
    a = ap.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp(prefix="bench_sim_"))
    sys.path.insert(0, str(REPO_ROOT / "tools"))
    from build_reference_policy import build_reference_policy

    policy = out / "book.pt"
    build_reference_policy(policy, "book")
    rows = []
    if not a.no_baseline:
        rig = REPO_ROOT / "configs" / "rigs" / f"{a.robot}_yam.yaml"
        rows.append(("realtime (wall clock)", _episode(a.robot, policy, rig, out / "realtime", True)))
    for step in (float(x) for x in a.step_ms.split(",") if x.strip()):
        rig = _rig_with_step(out, a.robot, step)
        rows.append((f"simulated, step {step:g} ms", _episode(a.robot, policy, rig, out / f"sim{step:g}", False)))
    base = rows[0][1]["wall_s"] if not a.no_baseline else None
    print(f"\ndry run of the README demo ({a.robot}); run dirs under {out}")
    print(f"{'run':28s}{'outcome':>12s}{'wall s':>9s}{'sim s':>8s}{'sim/wall':>10s}{'CPU s':>8s}{'vs wall':>9s}")
    for name, r in rows:
        c = r["clock"]
        sim_s = c.get("sim_s", r["episode_s"])
        ratio = f"{base / r['wall_s']:.2f}x" if base else "-"
        sim_wall = c.get("sim_per_wall", 1.0)
        print(f"{name:28s}{r['outcome']:>12s}{r['wall_s']:9.1f}{sim_s:8.1f}{sim_wall:10.2f}{r['cpu_s']:8.1f}{ratio:>9s}")
    for name, r in rows:
        held = r["clock"].get("held_wall_s")
        if held:
            print(f"  {name}: steps held by {held} (s of wall time); startup {r['clock']['startup_s']:.1f} s")
    return 0 if all(r["outcome"] == "terminated" for _, r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
