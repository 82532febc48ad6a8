"""Kinematics and collision timings: warm-started IK per waypoint, collision check per call.

    .venv/bin/python tools/bench_kinematics.py [--n 2000] [--seed 0]

IK: the target moves 1-3 cm and 1-3 degrees from the seed's flange pose (a policy waypoint
following the previous one); the seed is a random in-limit configuration near home.
Collision: UR5 + YAM + table in the rig-like placement of the tests, configurations near
home (all free). Timings wrap only the call, with ``agrt.timing.perf_s``.
The main benchmark imports :func:`bench_ik` and :func:`bench_collision`.
"""

from __future__ import annotations

import argparse

import numpy as np

from agrt import timing
from agrt.config import load_robot
from agrt.geometry import exp_SO3, xyz_rpy_to_T
from agrt.robot.collision import CollisionScene
from agrt.robot.kinematics import ArmKinematics

# Rig-like placement (world = table frame, z up, table top at z = -0.02).
T_WORLD_MBASE = xyz_rpy_to_T([0.30, -0.40, -0.02], [0.0, 0.0, np.pi / 2])
T_WORLD_PBASE = xyz_rpy_to_T([-0.35, 0.05, 0.20], [0.0, 0.0, 0.0])
TABLE_BOX = ("table", xyz_rpy_to_T([0.3, 0.05, -0.045], [0.0, 0.0, 0.0]), (1.2, 1.0, 0.05))


def rig_scene(manip: str = "ur5", neck: str = "yam") -> CollisionScene:
    """Manipulator ("manip") + perception arm ("neck") + table, manip base ignored vs table."""
    arms = {
        "manip": ArmKinematics(load_robot(manip), T_WORLD_MBASE),
        "neck": ArmKinematics(load_robot(neck), T_WORLD_PBASE),
    }
    base = arms["manip"].config.base_link
    return CollisionScene(arms, [TABLE_BOX], ignore_static={"manip": [base]})


def _stats_us(ts_ns: list[int]) -> dict:
    a = np.asarray(ts_ns) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "n": len(a)}


def _waypoint(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """T moved 1-3 cm in a random direction and rotated 1-3 deg about a random axis."""
    d = rng.normal(size=3)
    w = rng.normal(size=3)
    out = T.copy()
    out[:3, 3] += d / np.linalg.norm(d) * rng.uniform(0.01, 0.03)
    out[:3, :3] = exp_SO3(w / np.linalg.norm(w) * np.deg2rad(rng.uniform(1.0, 3.0))) @ T[:3, :3]
    return out


def bench_ik(robot_name: str, n: int = 2000, seed: int = 0) -> dict:
    """Warm-started IK per waypoint: median/p99 in µs, mean iterations, convergence rate."""
    kin = ArmKinematics(load_robot(robot_name))
    rng = np.random.default_rng(seed)
    q_home = kin.config.q_home_rad
    ts, iters, ok = [], [], 0
    for _ in range(n):
        q_seed = np.clip(q_home + rng.uniform(-0.3, 0.3, kin.dof), kin.q_min_rad, kin.q_max_rad)
        T_target = _waypoint(kin.fk(q_seed), rng)
        t0 = timing.perf_s()
        res = kin.ik(T_target, q_seed)
        ts.append((timing.perf_s() - t0) * 1e9)  # ns
        iters.append(res.iterations)
        ok += res.converged
    return {"robot": robot_name, **_stats_us(ts), "iterations_mean": float(np.mean(iters)),
            "converged_frac": ok / n}


def bench_collision(n: int = 2000, seed: int = 0) -> dict:
    """CollisionScene.check for UR5 + YAM + table near home: median/p99 in µs."""
    scene = rig_scene()
    rng = np.random.default_rng(seed)
    arms = scene.arms
    qs = [{r: a.config.q_home_rad + rng.uniform(-0.2, 0.2, a.dof) for r, a in arms.items()}
          for _ in range(n)]
    ts, n_colliding = [], 0
    for q in qs:
        t0 = timing.perf_s()
        contacts = scene.check(q)
        ts.append((timing.perf_s() - t0) * 1e9)  # ns
        n_colliding += bool(contacts)
    n_shapes = sum(len(a.urdf.links[ln].collisions)
                   for a in arms.values() for ln in a.collision_links)
    return {"scene": "ur5+yam+table", **_stats_us(ts), "shapes": n_shapes + 1,
            "pairs": len(scene.pair_names), "colliding_frac": n_colliding / n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="samples per benchmark")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for name in ("ur5", "flexiv_rizon4", "yam"):
        r = bench_ik(name, args.n, args.seed)
        print(f"IK {name:14s} median {r['median_us']:6.1f} us  p99 {r['p99_us']:6.1f} us  "
              f"iters {r['iterations_mean']:.2f}  converged {r['converged_frac']:.3f}")
    r = bench_collision(args.n, args.seed)
    print(f"collision {r['scene']}  median {r['median_us']:6.1f} us  p99 {r['p99_us']:6.1f} us  "
          f"({r['shapes']} shapes, {r['pairs']} pairs, colliding {r['colliding_frac']:.3f})")


if __name__ == "__main__":
    main()
