"""`agrt hil` against every hardware driver on its fake hardware, one summary table.

For each arm the fake runs as its own process (or, for the Flexiv, inside the driver process,
since the fake *is* the ``flexivrdk`` module the driver imports), then ``agrt hil --driver
<kind> --fake`` starts the real driver against it on an isolated bus (own rig id, free ports):

| robot          | driver   | fake                                                          |
|----------------|----------|---------------------------------------------------------------|
| ur5            | ur_rtde  | ``python -m drivers.fakes.ur_controller`` on a free 127.x.y.z |
| flexiv_rizon4  | flexiv   | ``drivers/fakes/flexivrdk`` on PYTHONPATH (RDK 2.0 API)       |
| yam            | yam_can  | ``python -m drivers.fakes.damiao_bus`` on udp_multicast       |

Every report (``hil_report.json``, ``hil_joints.png``, logs) lands in ``<out>/<robot>/``.
Exit 0 when every scenario of every arm passed (or was skipped), 1 otherwise.

    .venv/bin/python tools/hil_fakes.py [--out runs/hil-fakes] [--robot ur5 ...] [--scenario NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agrt import timing  # noqa: E402
from agrt.config import load_robot  # noqa: E402
from agrt.hil.setup import free_base_port  # noqa: E402

FAKES = REPO / "drivers" / "fakes"
# The Python fakes share a loaded 2-core host with the driver and the harness: their streams
# pause for tens of ms (measured up to ~60 ms), which a real controller's do not. The UR
# driver's stale-data limit (default 50 ms) is widened for them as in tests/contract_spec_ur5.py.
UR_FAKE_STALE_S = 0.3
# Likewise the Flexiv driver's own stall stop (default 0.1 s without a command sent while moving):
# the fake robot runs in the driver's interpreter, and the driver process stalled 106-132 ms here.
FLEXIV_FAKE_STALL_S = 0.3
# And the YAM driver's motor feedback timeout (default 50 ms): the simulated motors answer from
# another process over udp_multicast; measured gaps of 52-75 ms here (tests use 0.25 s in-process).
YAM_FAKE_FEEDBACK_S = 0.25
HIL_TIMEOUT_S = 240.0


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@contextmanager
def fake_ur(log: Path) -> Iterator[tuple[list[str], dict]]:
    from drivers.fakes.ur_process import FakeURProcess

    with FakeURProcess(load_robot("ur5").q_home_rad) as fake:
        log.write_text(f"fake UR controller on {fake.host} (pid {fake.proc.pid})\n")
        yield [f"--host={fake.host}", f"--stale-data-s={UR_FAKE_STALE_S}"], {}


@contextmanager
def fake_flexiv(log: Path) -> Iterator[tuple[list[str], dict]]:
    serial = "Rizon4-123456"
    home = load_robot("flexiv_rizon4").q_home_rad
    env = {"PYTHONPATH": os.pathsep.join(p for p in (str(FAKES), os.environ.get("PYTHONPATH", "")) if p),
           "AGRT_FAKE_FLEXIVRDK_VERSION": "2.0", "AGRT_FAKE_FLEXIVRDK_ROBOT": serial,
           "AGRT_FAKE_FLEXIVRDK_Q0": ",".join(repr(float(v)) for v in home),
           "AGRT_FAKE_FLEXIVRDK_RECORD": str(log)}
    yield [f"--serial={serial}", "--gripper-name=Flexiv-GN01", f"--stall-stop-s={FLEXIV_FAKE_STALL_S}"], env


@contextmanager
def fake_damiao(log: Path) -> Iterator[tuple[list[str], dict]]:
    group, port = f"239.74.{os.getpid() % 250}.9", 40000 + (os.getpid() * 37 + 9) % 20000
    q0 = [float(x) for x in load_robot("yam").q_home_rad] + [0.0]  # + the gripper motor, closed
    with open(log, "wb") as out:
        p = subprocess.Popen([sys.executable, "-m", "drivers.fakes.damiao_bus", "--interface", "udp_multicast",
                              "--channel", group, "--port", str(port), "--q0-rad=" + ",".join(map(str, q0))],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=out, text=True)
    try:
        line = p.stdout.readline()  # one line once its bus is open
        if "motors on" not in line:
            raise RuntimeError(f"simulated Damiao bus did not start: {line!r}; see {log}")
        yield ["--interface=udp_multicast", f"--channel={group}", f"--udp-port={port}",
               f"--feedback-timeout-s={YAM_FAKE_FEEDBACK_S}"], {}
    finally:
        _stop(p)


# robot -> (rig, driver kind, fake)
ARMS = {"ur5": ("ur5_yam", "ur_rtde", fake_ur),
        "flexiv_rizon4": ("flexiv_rizon4_yam", "flexiv", fake_flexiv),
        "yam": ("ur5_yam", "yam_can", fake_damiao)}


def run_arm(robot: str, out: Path, scenarios: list[str], index: int) -> tuple[int, dict | None, float]:
    """(exit code of `agrt hil`, its report or None, wall time s)."""
    rig, kind, fake = ARMS[robot]
    out.mkdir(parents=True, exist_ok=True)
    t0 = timing.perf_s()
    with fake(out / "fake.log") as (driver_args, env):
        argv = [sys.executable, "-m", "agrt.cli", "hil", "--robot", robot, "--rig", rig, "--driver", kind, "--fake",
                "--rig-id", f"hilfake{os.getpid()}x{index}", "--base-port", str(free_base_port()),
                "--out", str(out), *[f"--driver-arg={a}" for a in driver_args],
                *[f"--scenario={s}" for s in scenarios]]
        print(f"[hil_fakes] {robot}: {' '.join(argv[2:])}", flush=True)
        with open(out / "hil_stdout.log", "wb") as log:
            try:
                code = subprocess.run(argv, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                      env={**os.environ, **env}, timeout=HIL_TIMEOUT_S).returncode
            except subprocess.TimeoutExpired:
                code = 124
    report = out / "hil_report.json"
    return code, (json.loads(report.read_text()) if report.is_file() else None), timing.perf_s() - t0


def _check(rep: dict, scenario: str, metric: str) -> str:
    """'value/bound' in ms (``*_s``) or mrad (``*_rad``), '!' in front when the check failed."""
    for s in rep.get("scenarios", []):
        if s["name"] != scenario:
            continue
        for c in s["checks"]:
            if c["metric"] == metric:
                scale = 1e3 if metric.endswith(("_s", "_rad")) else 1.0
                v = "nan" if c["value"] is None else f"{c['value'] * scale:.1f}"
                return f"{'' if c['ok'] else '!'}{v}/{c['threshold'] * scale:.1f}"
        return "-" if s["status"] == "pass" else s["status"]
    return "n/a"


def _status(rep: dict, scenario: str) -> str:
    return next((s["status"] for s in rep.get("scenarios", []) if s["name"] == scenario), "n/a")


COLUMNS = [("track max mrad", "small_moves", "small_moves.err_max_rad"),
           ("track rms mrad", "small_moves", "small_moves.err_rms_rad"),
           ("apply p50 ms", "latency", "latency.apply_p50_s"), ("apply p99 ms", "latency", "latency.apply_p99_s"),
           ("stale stop ms", "stale_stream", "stale_stream.detect_s"),
           ("stale rest ms", "stale_stream", "stale_stream.rest_s"),
           ("estop ms", "estop", "estop.reaction_s"), ("estop rest ms", "estop", "estop.rest_s"),
           ("kill rest ms", "runtime_killed", "runtime_killed.rest_s"),
           ("restart ms", "restart", "restart.restart_s"), ("restart track mrad", "restart", "restart.err_max_rad")]


def summary(rows: list[tuple[str, int, dict | None, float]]) -> str:
    """One line per arm: measured/bound for each headline check (ms, mrad; '!' failed)."""
    head = ["robot", "exit", "wall s", *[c[0] for c in COLUMNS], "failed"]
    lines = [head]
    for robot, code, rep, wall_s in rows:
        if rep is None:
            lines.append([robot, str(code), f"{wall_s:.0f}", *["n/a"] * len(COLUMNS), "no report"])
            continue
        cells = []
        for _, scen, metric in COLUMNS:
            cell = _check(rep, scen, metric.split(".", 1)[1])
            cells.append(cell if _status(rep, scen) in ("pass", "fail") else _status(rep, scen))
        bad = [s["name"] + ":" + s["status"] for s in rep["scenarios"] if s["status"] not in ("pass", "skip")]
        lines.append([robot, str(code), f"{wall_s:.0f}", *cells, ",".join(bad) or "-"])
    width = [max(len(r[i]) for r in lines) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, width)) for r in lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "runs" / time.strftime("hil-fakes-%Y%m%d-%H%M%S"))
    ap.add_argument("--robot", action="append", choices=list(ARMS), help="repeatable; default: all three")
    ap.add_argument("--scenario", action="append", help="passed to agrt hil (repeatable; default: all)")
    a = ap.parse_args(argv)
    rows = []
    for i, robot in enumerate(a.robot or list(ARMS)):
        try:
            code, rep, wall_s = run_arm(robot, a.out / robot, a.scenario or [], i)
        except (RuntimeError, OSError) as e:  # the fake itself did not start
            print(f"[hil_fakes] {robot}: {e}", file=sys.stderr)
            code, rep, wall_s = 1, None, 0.0
        print(f"[hil_fakes] {robot}: exit {code}, report {a.out / robot / 'hil_report.json'}", flush=True)
        rows.append((robot, code, rep, wall_s))
    print("value/bound per check (ms, mrad; '!' = failed); full reports and plots under " + str(a.out))
    print(summary(rows))
    ok = all(code == 0 and rep is not None and rep.get("passed") for _, code, rep, _ in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
