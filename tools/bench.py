#!/usr/bin/env python
"""agrt benchmark: every number the runtime spine promises, each next to a baseline measured
in the same run. Not a test: nothing here asserts; it prints.

    .venv/bin/python tools/bench.py [--load-s 20] [--skip-load]

1. IK per waypoint, warm-started along a path (vs cold start from home), per robot.
2. Planning a 20-step chunk for both arms with collision checks (vs cold-start IK).
3. Streamer tick compute time (2 arms: ruckig step + collision check + encode + put).
4. Setpoint lateness of the streamer process at 500 Hz, idle and while this process runs
   perception + the benchmark policy, vs an asyncio 500 Hz timer inside the loaded process.
5. zenoh setpoint one-way latency streamer process -> subscriber (vs in-process delivery).
6. Chunk boundaries with a 150 ms inference delay: RuckigTracker vs linear replace-the-future.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agrt import timing  # noqa: E402
from agrt.bus.messages import Setpoint  # noqa: E402
from agrt.bus.session import Bus  # noqa: E402
from agrt.timing import now_ns  # noqa: E402
from agrt.config import load_rig  # noqa: E402
from agrt.geometry import make_T, rot_z  # noqa: E402
from agrt.planning.planner import MotionPlanner  # noqa: E402
from agrt.runtime.assemble import build_arms, build_scene  # noqa: E402


def pct(a, *ps) -> list[float]:
    a = np.asarray(a, float)
    return [float(np.percentile(a, p)) for p in ps]


def line(label: str, vals: list[float], unit: str, names=("p50", "p99")) -> str:
    return f"  {label:<44}" + "  ".join(f"{n} {v:8.3f} {unit}" for n, v in zip(names, vals))


def bench_ik(rig_name: str, n: int = 400) -> None:
    rig = load_rig(rig_name)
    kin = build_arms(rig)
    for role, k in kin.items():
        q = k.config.q_home_rad
        T0 = k.fk(q)
        warm, cold = [], []
        for i in range(n):  # a circle of 3 cm radius, 1.5 deg twist per step: chunk-like steps
            a = 2 * np.pi * i / 60
            T = make_T(T0[:3, :3] @ rot_z(0.15 * np.sin(a)), T0[:3, 3] + 0.03 * np.array([np.cos(a) - 1, np.sin(a), 0]))
            t = timing.perf_s()
            r = k.ik(T, q)
            warm.append((timing.perf_s() - t) * 1e6)
            if r.converged:
                q = r.q_rad
            t = timing.perf_s()
            k.ik(T, k.config.q_home_rad + 0.3)
            cold.append((timing.perf_s() - t) * 1e6)
        w, c = pct(warm, 50, 99), pct(cold, 50, 99)
        print(line(f"IK {k.config.name} warm-started", w, "us") + f"   cold-start p50 {c[0]:.1f} us "
              f"(warm/cold {w[0] / c[0]:.2f}x)")


def _chunk(kin, rig, q_start):
    T_obj = kin["manip"].fk_ee(q_start["manip"]) @ np.linalg.inv(rig.task.T_obj_ee.T())
    goal = np.array([0.15, -0.10, 0.12])
    p0, d = T_obj[:3, 3], goal - T_obj[:3, 3]
    Ts_obj = np.stack([make_T(np.eye(3), p0 + d * min(1, k * 0.008 / np.linalg.norm(d))) for k in range(20)])
    Ts_head = np.stack([make_T(np.eye(3), [0.25 * min(np.linalg.norm(d), k * 0.008), 0, 0]) for k in range(20)])
    return Ts_obj, Ts_head


def bench_chunk(rig_name: str, n: int = 60) -> None:
    from agrt.runtime.pregrasp import pregrasp_targets

    rig = load_rig(rig_name)
    kin = build_arms(rig)
    pl = MotionPlanner(kin, build_scene(rig, kin), rig.planner, rig.task.T_obj_ee.T(), rig.perception.T_pflange_head.T())
    home = {r: k.config.q_home_rad for r, k in kin.items()}
    seg = pregrasp_targets(rig, pl, {r: (now_ns(), q) for r, q in home.items()})
    pl.attach_grasped(rig.task)
    q0 = {"manip": seg.end_state[1], "neck": home["neck"]}
    Ts_obj, Ts_head = _chunk(kin, rig, q0)
    T_head = kin["neck"].fk(home["neck"]) @ rig.perception.T_pflange_head.T()
    warm, cold, outcome = [], [], ""
    for i in range(n):
        t0 = now_ns()
        t = timing.perf_s()
        res = pl.plan_chunk(Ts_obj, Ts_head, t0, 0.1, t0, T_head, {r: (t0 - 1, q) for r, q in q0.items()})
        warm.append((timing.perf_s() - t) * 1e3)
        outcome = res.outcome
        t = timing.perf_s()  # baseline: the same chunk with every IK started from home
        for role, Ts in (("manip", res.targets["Ts_world_ee"]), ("neck", res.targets["Ts_world_pflange"])):
            for T in Ts:
                (kin[role].ik_ee if role == "manip" else kin[role].ik)(T, home[role])
        cold.append((timing.perf_s() - t) * 1e3)
    w, c = pct(warm, 50, 99), pct(cold, 50, 99)
    print(line(f"chunk plan {rig.manipulator.robot}+yam, 19 steps ({outcome})", w, "ms")
          + f"   cold-IK-only baseline p50 {c[0]:.2f} ms ({w[0] / c[0]:.2f}x)")


def bench_tick(rig_name: str, n: int = 3000) -> None:
    from agrt.streamer.baseline import LinearReplaceTracker
    from agrt.streamer.plan import JointPlan
    from agrt.streamer.tracker import RuckigTracker

    rig = load_rig(rig_name)
    kin = build_arms(rig)
    scene = build_scene(rig, kin)
    bus_cfg = rig.bus.model_copy(update={"rig_id": "benchtick", "base_port": 29400})
    with Bus(bus_cfg, "tool") as bus:
        pub = {r: bus.publisher(bus.keys.setpoint(r), realtime=True) for r in kin}
        out = {}
        for name, cls in (("ruckig", RuckigTracker), ("linear baseline", LinearReplaceTracker)):
            trs = {}
            t0 = now_ns()
            for r, k in kin.items():
                c = k.config
                tr = cls(c.dof, 0.002, c.v_max_rad_s, c.a_max_rad_s2, c.j_max_rad_s3, c.q_min_rad, c.q_max_rad)
                tr.reset(c.q_home_rad)
                t = t0 + (np.arange(1, 41) * 0.1e9).astype(np.int64)
                q = c.q_home_rad + 0.2 * np.sin(np.linspace(0, 3, 40))[:, None]
                tr.set_plan(JointPlan(t, q, None, 1), t0)
                trs[r] = tr
            dts = []
            for i in range(n):
                tn = t0 + i * 2_000_000
                t = timing.perf_s()
                qs = {r: tr.step(tn) for r, tr in trs.items()}
                scene.check({r: v[0] for r, v in qs.items()})
                for r, (q_, dq, ddq) in qs.items():
                    pub[r].put(Setpoint(r, i + 1, tn, tn + 20_000_000, q_, dq, ddq, None, 1).encode())
                dts.append((timing.perf_s() - t) * 1e6)
            out[name] = pct(dts, 50, 99, 99.9)
    r, b = out["ruckig"], out["linear baseline"]
    print(line("streamer tick compute, 2 arms", r, "us", ("p50", "p99", "p99.9"))
          + f"   linear-tracker tick p50 {b[0]:.1f} us ({r[0] / b[0]:.2f}x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--load-s", type=float, default=20.0)
    ap.add_argument("--skip-load", action="store_true")
    a = ap.parse_args()
    print("== kinematics and planning (this process) ==")
    for rig in ("ur5_yam", "flexiv_rizon4_yam"):
        bench_ik(rig)
    for rig in ("ur5_yam", "flexiv_rizon4_yam"):
        bench_chunk(rig)
    bench_tick("ur5_yam")
    if not a.skip_load:
        from bench_load import bench_streamer_under_load

        print("== streamer process, zenoh, under runtime load ==")
        bench_streamer_under_load(a.load_s)
    from bench_streamer import _print_comparison, chunk_boundary_comparison

    print("== chunk boundaries, inference delay 150 ms (simulated time) ==")
    _print_comparison(chunk_boundary_comparison(0.15))


if __name__ == "__main__":
    main()
