"""``agrt eval``: seeded episodes of a task through the normal dry-run path (simulated arms and
stereo camera, depth, calibration, policy, planner, streamer), scored with the stage detectors.

    agrt eval --task book --robot ur5 --episodes 20 --seed 0 [--no-active-vision] [--out DIR]

Prints progress and a table in the form of the paper's Table I; writes ``DIR/eval.json``
(per-episode stages, failure class and reason, latencies) and ``DIR/ep_XXX/picture.png``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from agrt import timing
from agrt.config import load_rig
from agrt.config.load import REPO_ROOT
from agrt.errors import AgrtError
from agrt.runtime.assemble import build_arms, build_scene
from agrt.runtime.episode import load_report
from agrt.runtime.verify import collisions_in_log, command_limit_violations, command_log_digest
from agrt.tasks.pictures import episode_picture
from agrt.tasks.reference_policy import save_task_policy
from agrt.tasks.scene import episode_rig, sample_scene, write_rig
from agrt.tasks.spec import load_task
from agrt.tasks.stages import contacts, evaluate_stages, object_track

INTERRUPTED_EXIT = 130  # agrt.runtime.deploy's exit code for an episode stopped by a signal

# Failure classes, first match on the episode's reason (and last rejection) wins. Planner
# reasons read "<arm> <ik|limits|speed|collision> at step k: ..." (agrt.planning.checks).
FAILURE_CLASSES = (
    ("collision predicted and avoided", (" collision at step", "collision predicted", "predicted manip")),
    ("IK", (" ik at step",)),
    ("limits / speed", (" limits at step", " speed at step")),
    ("perception gate", ("perceptionerror", "gate", "no frame", "calibration", "points in the crop")),
    ("timeout", ("max_duration_s",)),
    ("driver / stalled process", ("state is", "watchdog", "driver", "not alive", "died")),
)


def classify(report: dict, stages: list[dict]) -> str:
    if all(s["reached"] for s in stages):
        return "success"
    text = f"{report.get('reason', '')} {' '.join(report.get('rejections', [])[-1:])}".lower()
    for name, keys in FAILURE_CLASSES:
        if any(k in text for k in keys):
            return name
    if report.get("outcome") == "terminated":
        return "wrong target (terminated elsewhere)"
    return f"other ({report.get('outcome')})"


def limit_violations(ep_dir: Path, kin: dict) -> dict[str, list[str]]:
    """Per arm: position / velocity / acceleration violations of the commands the simulated
    drivers applied (10 ms differences, 5 % tolerance: agrt.runtime.verify)."""
    from drivers.sim_log import load_sim_log

    return {r: command_limit_violations(load_sim_log(Path(ep_dir) / f"{r}.jsonl"), kin[r].config) for r in kin}


def run_episode(task, robot: str, policy_path: Path, seed: int, ep_dir: Path, base_port: int | None,
                timing_args: dict | None = None) -> dict:
    """One seeded episode through ``deploy --dry-run``; ``timing_args``: deploy's ``realtime``,
    ``latency_model``, ``latency_ms``."""
    from agrt.runtime.deploy import deploy

    base = load_rig(None, manipulator=robot)
    if base_port is not None:
        base = base.model_copy(update={"bus": base.bus.model_copy(update={"base_port": base_port,
                                                                          "rig_id": f"eval{base_port}"})})
    scene = sample_scene(task, seed)
    rig = episode_rig(base, task, scene)
    rig_path = write_rig(rig, ep_dir / "rig.yaml")
    t0 = timing.wall_monotonic_s()
    lines: list[str] = []
    code = deploy(robot, str(policy_path), str(rig_path), True, ep_dir, say=lines.append, record_observations=True,
                  **(timing_args or {}))
    (ep_dir / "deploy.log").write_text("\n".join(lines) + "\n")
    wall_s = timing.wall_monotonic_s() - t0
    rig = load_rig(rig_path)
    kin = build_arms(rig)
    report = load_report(ep_dir / "report.json")
    result = {"seed": seed, "scene": scene.summary(), "exit_code": code, "wall_s": round(wall_s, 1),
              "outcome": report["outcome"], "reason": report["reason"],
              "chunks": {k: report[k] for k in ("chunks_executed", "chunks_clipped", "chunks_rejected")},
              "rejections": report["rejections"][-3:], "skipped": report["skipped"], "latency_ms": report["latency"],
              "latency_model": report.get("latency_model", {}), "sim_s": report.get("clock", {}).get("sim_s"),
              "log_digest": command_log_digest(ep_dir)}
    track = None
    try:
        track = object_track(ep_dir, rig, kin)
        if len(track.t_ns) == 0:
            raise AgrtError(f"{ep_dir / 'manip.jsonl'}: no command was logged")
        hits = contacts(track, scene, rig.task.object_size_m)
        stages = evaluate_stages(task, scene, track, hits)
        # Contact (no padding) is a collision. Coming inside the planner's padding is reported
        # apart: the streamer's braking guard stops an arm whose stop would end there, so a
        # guarded stop may end inside the margin without touching anything.
        arm_hits = collisions_in_log(ep_dir, build_scene(rig, kin, padding_m=0.0))
        margin_hits = collisions_in_log(ep_dir, build_scene(rig, kin))
        result.update(stages=stages, failure=classify(report, stages), object_contacts=hits[:5],
                      arm_collisions=arm_hits[:5], margin_intrusions=margin_hits[:5],
                      limit_violations=limit_violations(ep_dir, kin))
    except (AgrtError, OSError, ValueError, KeyError) as e:  # a run without usable logs is a failed episode
        stages = [{"name": st.name, "reached": False, "t_s": None, "why_not": "no simulator log"} for st in task.stages]
        result.update(stages=stages, failure=f"no ground truth ({type(e).__name__}: {e})"[:160], object_contacts=[],
                      arm_collisions=[], margin_intrusions=[])
    title = f"{task.name} {robot} seed {seed}: {result['failure']}"
    if track is not None and len(track.t_ns):
        result["picture"] = str(episode_picture(ep_dir / "picture.png", rig, kin, track, scene, stages, title))
    return result


def table(task_name: str, rows: dict[str, list[dict]]) -> str:
    """Table I layout: one line per variant, stage successes out of N."""
    lines = [f"{'':28s}" + "".join(f"{'Stage ' + str(i + 1):>10s}" for i in range(3)) + f"  ({task_name})"]
    for variant, eps in rows.items():
        n = len(eps)
        cells = [sum(e["stages"][i]["reached"] for e in eps) for i in range(3)]
        lines.append(f"{variant:28s}" + "".join(f"{f'{c}/{n}':>10s}" for c in cells))
    return "\n".join(lines)


def run_eval(task_name: str, robot: str, episodes: int, seed: int, active_vision: bool, out: Path | None,
             base_port: int | None = None, say=print, timing_args: dict | None = None) -> dict:
    """Run the episodes; ``eval.json`` is rewritten after each one (a killed run keeps what it
    did). An interrupted episode (SIGINT/SIGTERM: deploy's exit code 130) ends the evaluation:
    the summary then says ``interrupted`` and counts only the episodes that ran."""
    task = load_task(task_name)
    variant = "active vision" if active_vision else "w/o active vision"
    out = out or REPO_ROOT / "runs" / f"eval-{task.name}-{robot}-{'av' if active_vision else 'fixed'}-s{seed}"
    out.mkdir(parents=True, exist_ok=True)
    policy_path = out / f"{task.name}_{'av' if active_vision else 'fixed'}.pt"
    save_task_policy(task, policy_path, active_vision)
    say(f"[agrt eval] {task.name} on {robot}, {variant}, {episodes} episodes from seed {seed} -> {out}")
    results: list[dict] = []
    t0 = timing.wall_monotonic_s()
    summary = _summary(task.name, robot, variant, seed, results, 0.0, False)
    for i in range(episodes):
        res = run_episode(task, robot, policy_path, seed + i, out / f"ep_{i:03d}", base_port, timing_args)
        interrupted = res["exit_code"] == INTERRUPTED_EXIT
        if not interrupted:
            results.append(res)
            marks = "".join("+" if s["reached"] else "-" for s in res["stages"])
            say(f"[agrt eval] {i + 1}/{episodes} seed {seed + i}: stages {marks} {res['failure']} "
                f"({res['wall_s']:.0f} s; {res['reason'][:90]})")
        summary = _summary(task.name, robot, variant, seed, results, timing.wall_monotonic_s() - t0, interrupted)
        (out / "eval.json").write_text(json.dumps(summary, indent=1, default=str))
        if interrupted:
            say(f"[agrt eval] interrupted in episode {i + 1}/{episodes} (seed {seed + i}, not counted); "
                f"{len(results)} episode(s) reported")
            break
    say(table(task.name, {variant: results}))
    say(f"[agrt eval] failures: {summary['failures']}; arm collisions (contact) in {summary['arm_collision_episodes']} "
        f"episodes, inside the planner padding in {summary['margin_intrusion_episodes']}, limit violations in "
        f"{summary['limit_violation_episodes']}; {summary['wall_s']:.0f} s total; report {out / 'eval.json'}")
    say(f"[agrt eval] clock: {summary['clock']}; latency model {summary['latency_model']}; simulated "
        f"{summary['sim_s']} s in {summary['wall_s']:.0f} s of wall time ({summary['sim_per_wall']}x); "
        f"command-log digest {summary['log_digest']}")
    return summary


def _summary(task_name: str, robot: str, variant: str, seed: int, results: list[dict], wall_s: float,
             interrupted: bool) -> dict:
    sim_s = sum(r.get("sim_s") or 0.0 for r in results)
    digest = hashlib.sha256("".join(r.get("log_digest", "") for r in results).encode()).hexdigest()[:16]
    models = {json.dumps(r.get("latency_model", {}), sort_keys=True) for r in results}
    return {"task": task_name, "robot": robot, "variant": variant, "episodes": len(results), "seed": seed,
            "interrupted": interrupted, "wall_s": round(wall_s, 1),
            "clock": "simulated" if sim_s else "wall", "sim_s": round(sim_s, 2),
            "sim_per_wall": round(sim_s / wall_s, 2) if sim_s and wall_s > 0 else None,
            "latency_model": json.loads(models.pop()) if len(models) == 1 else sorted(models),
            "log_digest": digest,
            "stage_successes": [sum(r["stages"][k]["reached"] for r in results) for k in range(3)],
            "failures": _count(r["failure"] for r in results),
            "arm_collision_episodes": sum(bool(r["arm_collisions"]) for r in results),
            "margin_intrusion_episodes": sum(bool(r.get("margin_intrusions")) for r in results),
            "limit_violation_episodes": sum(any(r.get("limit_violations", {}).values()) for r in results),
            "episodes_detail": results}


def _count(items) -> dict:
    d: dict[str, int] = {}
    for x in items:
        d[x] = d.get(x, 0) + 1
    return d


def add_parser(sub) -> None:
    e = sub.add_parser("eval", help="seeded simulated episodes of a task, scored by stage (Table I)")
    e.add_argument("--task", required=True, help="book | bread | pour (configs/tasks/<name>.yaml) or a file")
    e.add_argument("--robot", required=True, choices=["ur5", "flexiv_rizon4"])
    e.add_argument("--episodes", type=int, default=20)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--no-active-vision", action="store_true", help="fixed-head variant of the reference policy")
    e.add_argument("--out", type=Path, help="output directory (default runs/eval-...)")
    e.add_argument("--base-port", type=int, help="bus base port (default: the rig's)")
    from agrt.cli import add_sim_time_args

    add_sim_time_args(e)
    e.set_defaults(func=_main)


def _main(a) -> int:
    from agrt.runtime.latency import parse_latency_ms

    timing_args = {"realtime": a.realtime, "latency_model": a.latency_model,
                   "latency_ms": parse_latency_ms(a.latency_ms)}
    summary = run_eval(a.task, a.robot, a.episodes, a.seed, not a.no_active_vision, a.out, a.base_port,
                       timing_args=timing_args)
    return INTERRUPTED_EXIT if summary["interrupted"] else 0
