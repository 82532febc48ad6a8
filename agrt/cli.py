"""``agrt`` command line: deploy, check, calibrate, hil, eval."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from agrt.errors import AgrtError


def _cmd_deploy(a) -> int:
    from agrt.runtime.deploy import deploy

    from agrt.runtime.latency import parse_latency_ms

    return deploy(a.robot, a.policy, a.rig, a.dry_run, Path(a.run_dir) if a.run_dir else None, a.device,
                  record_observations=a.record_observations, realtime=a.realtime,
                  latency_model=a.latency_model, latency_ms=parse_latency_ms(a.latency_ms))


def add_sim_time_args(p) -> None:
    """The simulated-time flags of ``deploy --dry-run`` and ``eval``."""
    p.add_argument("--realtime", action="store_true",
                   help="dry run on the wall clock (the realtime rehearsal) instead of simulated time")
    p.add_argument("--latency-model", choices=("fixed", "measured"),
                   help="compute time charged to simulated time: fixed per-stage values (default, from the "
                        "rig's sim.latency) or each stage's process CPU time")
    p.add_argument("--latency-ms", help="fixed stage latencies overriding the rig, e.g. perception=30,policy=120,"
                                        "planning=20")


def _cmd_check(a) -> int:
    if not (a.robot or a.host):
        raise AgrtError("check: give --robot (configs), --host (this machine) or both")
    if not a.robot and (a.rig or a.policy):
        raise AgrtError("check: --rig and --policy need --robot")
    code = 0
    if a.host:
        from agrt.runtime.hostcheck import check_host, format_report

        report = check_host()
        print(format_report(report))
        code = 0 if report.ok else 1
    if not a.robot:
        return code
    from agrt.runtime.deploy import check_policy_against_rig
    from agrt.config import load_rig
    from agrt.runtime.assemble import build_arms, build_scene

    rig = load_rig(a.rig, manipulator=a.robot) if a.rig else load_rig(None, manipulator=a.robot)
    kin = build_arms(rig)
    scene = build_scene(rig, kin)
    home = {r: k.config.q_home_rad for r, k in kin.items()}
    contacts = scene.check(home)
    if contacts:
        raise AgrtError(f"rig '{rig.name}': home poses collide: {[(c.a, c.b) for c in contacts]}")
    print(f"rig {rig.name}: ok (manipulator {rig.manipulator.robot}, perception {rig.perception.robot}, "
          "homes collision-free)")
    if a.policy:
        from agrt.policy.loader import load_policy

        p = load_policy(a.policy, device=a.device)
        check_policy_against_rig(p.metadata, rig)
        m = p.metadata
        print(f"policy {m.name}: ok (T={m.horizon}, dt={m.dt_s} s, max_points={m.observation.max_points}, "
              f"warm-up {p.last_inference_ms:.1f} ms)")
    return code


def _cmd_calibrate(a) -> int:
    from agrt.runtime.calibrate_cmd import run_calibrate

    q = [float(x) for x in a.q_neck_rad.split(",")] if a.q_neck_rad else None
    return run_calibrate(a.robot, a.rig, Path(a.out), Path(a.recording) if a.recording else None, q, a.timeout_s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="agrt", description="Active-vision policy deployment runtime")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("deploy", help="run one episode of a policy on a rig")
    d.add_argument("--robot", required=True, help="manipulator: ur5 | flexiv_rizon4")
    d.add_argument("--policy", required=True, help="policy file (.pt TorchScript or .pt2 torch.export)")
    d.add_argument("--rig", help="rig file (default configs/rigs/<robot>_yam.yaml)")
    d.add_argument("--dry-run", action="store_true",
                   help="start simulated arms and camera instead of hardware (on simulated time unless --realtime)")
    d.add_argument("--run-dir", help="where logs and the report go (default runs/<time>-<robot>)")
    d.add_argument("--device", default="auto", help="policy device: auto | cpu | cuda | cuda:N")
    d.add_argument("--record-observations", action="store_true",
                   help="keep every policy input/output under <run-dir>/observations (npz)")
    add_sim_time_args(d)
    d.set_defaults(func=_cmd_deploy)
    c = sub.add_parser("check", help="validate configs (and a policy), or this host (--host), without moving anything",
                       epilog="exit status: 0 ok (warnings allowed), 1 a --host check failed, "
                              "2 a config or policy error")
    c.add_argument("--robot", help="manipulator whose rig to check: ur5 | flexiv_rizon4 (required unless --host)")
    c.add_argument("--host", action="store_true",
                   help="check this machine for the 500 Hz realtime path: cores, load, SCHED_FIFO, clock source, "
                        "CPU governor, timer jitter (exit 1 if any check fails)")
    c.add_argument("--rig")
    c.add_argument("--policy")
    c.add_argument("--device", default="auto")
    c.set_defaults(func=_cmd_check)
    k = sub.add_parser("calibrate", help="solve the world frame from the three spheres (moves nothing)")
    k.add_argument("--robot", required=True)
    k.add_argument("--rig")
    k.add_argument("--out", default="calibration.json")
    k.add_argument("--recording", help="a recorded episode directory instead of the live camera")
    k.add_argument("--q-neck-rad", help="neck joint state at the recorded frame, comma separated")
    k.add_argument("--timeout-s", type=float, default=10.0)
    k.set_defaults(func=_cmd_calibrate)
    from agrt.hil.setup import add_parser as add_hil_parser

    add_hil_parser(sub)
    from agrt.tasks.eval import add_parser as add_eval_parser

    add_eval_parser(sub)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return a.func(a)
    except AgrtError as e:
        print(f"agrt: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
