#!/usr/bin/env python
"""Cost of the streamer's collision guard per 500 Hz tick, on the real Streamer, tracker and
fcl scene (UR5 + YAM rig), against the setpoint-only check measured in the same run.

    .venv/bin/python tools/bench_guard.py [--reps 3]

The arms follow an episode-like plan for both arms: rest, a slow move (0.05 rad/s), a fast
move (1 rad/s on the shoulder), rest. Variants: "setpoint only" (baseline: one fcl query per
tick), "braking path every tick" (two queries whenever anything moves), "braking point,
skipped below 5 mrad of travel" (what the streamer runs). Not a test: it prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt import timing  # noqa: E402
import agrt.streamer.process as sp  # noqa: E402
from agrt.bus.session import Bus  # noqa: E402
from agrt.config import load_rig  # noqa: E402
from agrt.runtime.assemble import build_arms, build_scene  # noqa: E402
from agrt.streamer.plan import JointPlan  # noqa: E402

DT_NS = 2_000_000


def _plan(home: np.ndarray, t0: int, slow: bool) -> JointPlan:
    """Rest 0.5 s, slow 0.1 rad in 2 s, fast 0.6 rad in 0.6 s on joint 1 (manip), rest 0.5 s."""
    q1 = home.copy()
    q1[1] -= 0.1
    q2 = q1.copy()
    q2[1] -= 0.6 if not slow else 0.0
    ts = np.array([0.5, 2.5, 3.1, 3.6]) * 1e9 + t0
    return JointPlan(ts.astype(np.int64), np.stack([home, q1, q2, q2]))


def run(variant: str, rig, kin, scene, bus) -> tuple[np.ndarray, int]:
    """Per-tick wall time (us) of Streamer._setpoints over the plan, and the ticks that ran the
    braking-point query."""
    s = sp.Streamer(rig, bus, kin, scene)
    home = {r: np.asarray(k.config.home_rad, float) for r, k in kin.items()}
    for r, q in home.items():
        s.trackers[r].reset(q)
    t = 10_000_000_000
    for r, q in home.items():
        s.trackers[r].set_plan(_plan(q, t, slow=r != "manip"), t)
    queried = 0
    real_check = s._check_stopping_points
    if variant == "setpoint only":
        s._check_stopping_points = lambda q: None
    else:
        def counted(q):
            nonlocal queried
            before = scene_calls[0]
            real_check(q)
            queried += scene_calls[0] > before
        s._check_stopping_points = counted
    sp.BRAKE_CHECK_MIN_RAD = 0.0 if variant == "braking path every tick" else 0.005
    out = []
    for _ in range(int(3.8e9 / DT_NS)):
        t += DT_NS
        t0 = timing.perf_s()
        s._setpoints(t)
        out.append((timing.perf_s() - t0) * 1e6)
    if s.stopped is not None:
        raise SystemExit(f"bench plan stopped: {s.stopped}")
    return np.asarray(out), queried


scene_calls = [0]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args(argv)
    rig = load_rig(None, manipulator="ur5")
    rig = rig.model_copy(update={"bus": rig.bus.model_copy(update={"rig_id": "benchguard", "base_port": 29500})})
    kin = build_arms(rig)
    scene = build_scene(rig, kin)
    check = scene.check

    def counting(q):
        scene_calls[0] += 1
        return check(q)
    scene.check = counting
    variants = ("setpoint only", "braking path every tick", "braking path, skipped below 5 mrad")
    res = {v: [] for v in variants}
    q_ticks = {}
    with Bus(rig.bus, "tool") as bus:
        for _ in range(a.reps):  # interleaved, so drift of the machine hits every variant alike
            for v in variants:
                us, q = run(v, rig, kin, scene, bus)
                res[v].append(us)
                q_ticks[v] = q
    sp.BRAKE_CHECK_MIN_RAD = 0.005
    base = np.concatenate(res[variants[0]])
    n = len(res[variants[0]][0])
    print(f"streamer tick (2 arms, UR5 + YAM, {n} ticks x {a.reps}): Streamer._setpoints wall time")
    for v in variants:
        x = np.concatenate(res[v])
        print(f"  {v:<38} mean {x.mean():7.1f} us  p99 {np.percentile(x, 99):7.1f} us  "
              f"x{x.mean() / base.mean():.2f} of baseline  braking queries on {q_ticks.get(v, 0)}/{n} ticks")


if __name__ == "__main__":
    main()
