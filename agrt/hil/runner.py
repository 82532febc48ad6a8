"""``agrt hil``: start (or attach to) one driver, run the scenarios, write the report and plot.

Exit codes: 0 every scenario passed, 1 a scenario failed or errored, 2 bad input or refused
(nothing started), 130 interrupted (the arm was told to stop first).
"""

from __future__ import annotations

import logging
import sys

import numpy as np

from agrt.timing import now_ns
from agrt.errors import AgrtError, DriverError
from agrt.hil.client import ArmClient
from agrt.hil.context import HilContext
from agrt.hil.driverproc import DriverProcess, wait_until
from agrt.hil.plot import plot_joints
from agrt.hil.report import info_json, table, write_report
from agrt.hil.result import ScenarioResult
from agrt.hil.scenarios import SCENARIOS
from agrt.hil.setup import HilSetup

log = logging.getLogger(__name__)
CONNECT_TIMEOUT_S = 30.0
ATTEMPTS = 3  # a scenario spoiled by the harness's own stall is run again, at most this often


def run(s: HilSetup) -> int:
    proc = None if s.attach else DriverProcess(  # validates the kind before anything is created
        s.driver_kind, s.rig_path, s.arm, s.robot.name, s.bus.rig_id, s.bus.base_port, s.driver_args,
        s.out_dir / "driver.log")
    s.out_dir.mkdir(parents=True, exist_ok=True)
    client: ArmClient | None = None
    ctx: HilContext | None = None
    results: list[ScenarioResult] = []
    code, t0 = 1, now_ns()
    try:
        if proc is not None:
            proc.start()
        client = ArmClient(s.bus, s.arm)
        ctx = _connect(s, client, proc)
        for name in s.scenarios:
            results.append(_run_one(ctx, name))
            print(f"agrt hil: {name}: {results[-1].status}", flush=True)
        code = 0 if all(r.passed for r in results) else 1
    except KeyboardInterrupt:
        code = 130
    except AgrtError as e:
        print(f"agrt hil: error: {e}", file=sys.stderr)
        results.append(ScenarioResult("connect", "error", notes=[str(e)], t_start_ns=t0, t_end_ns=now_ns()))
    finally:
        if ctx is not None:  # only a driver we verified (not one that another streamer drives)
            _park(ctx.client)
        exit_code = proc.stop() if proc is not None else None
        _write(s, ctx, client, results, t0, exit_code)
        if client is not None:
            client.close()
    print(table(results))
    print(f"agrt hil: report {s.out_dir / 'hil_report.json'}, plot {s.out_dir / 'hil_joints.png'}")
    return code


def _connect(s: HilSetup, client: ArmClient, proc: DriverProcess | None) -> HilContext:
    """Wait for the driver's state, check that it serves the robot we think it does."""
    wait_until(lambda: client.last() is not None, CONNECT_TIMEOUT_S,
               f"state of arm '{s.arm}' on bus {s.bus.rig_id}:{s.bus.base_port}", proc)
    k = client.bus.keys
    for key in (k.streamer_alive, k.runtime_alive):  # they would stream too: two writers, one arm
        if client.bus.is_alive(key, timeout_s=0.3):
            raise DriverError(f"{key} is alive on bus {s.bus.rig_id}: stop the runtime/streamer before `agrt hil`")
    info = client.info()
    want = s.robot.joint_names
    if info.joint_names != want or info.robot != s.robot.name:
        raise DriverError(f"driver on '{s.arm}' serves robot '{info.robot}' with joints {info.joint_names}; "
                          f"expected '{s.robot.name}' with {want}")
    st = s.rig.streamer
    return HilContext(client, proc, info, s.robot.j_max_rad_s3, s.bus, s.out_dir, s.amplitude_rad, s.speed_scale,
                      st.rate_hz, st.setpoint_deadline_s, s.timing_tol_s, overrides=s.overrides)


def _run_one(ctx: HilContext, name: str) -> ScenarioResult:
    """Run a scenario; a failure while the harness's own stream stalled (a loaded host, not the
    driver) is retried up to ``ATTEMPTS`` times, each stall noted in the result."""
    stalls: list[str] = []
    t_first_ns = now_ns()
    for attempt in range(1, ATTEMPTS + 1):
        r = ScenarioResult(name, t_start_ns=now_ns())
        try:
            SCENARIOS[name](ctx, r)
        except AgrtError as e:
            r.status = "error"
            r.notes.append(f"{type(e).__name__}: {e}")
            _recover(ctx, r)
        finally:
            r.t_end_ns = now_ns()
        gap_s = ctx.max_send_gap_s(r.t_start_ns)
        r.measure(attempts=attempt, max_send_gap_s=gap_s)
        if r.passed or gap_s <= ctx.stall_limit_s or attempt == ATTEMPTS:
            if gap_s > ctx.stall_limit_s:
                r.notes.append(f"the harness's stream stalled {gap_s * 1e3:.0f} ms (limit "
                               f"{ctx.stall_limit_s * 1e3:.0f} ms): timing numbers include the host's stall")
            r.notes = stalls + r.notes
            r.t_start_ns = t_first_ns  # the span covers every attempt (duration, plot)
            return r
        why = [c.text() for c in r.checks if not c.ok] + r.notes
        stalls.append(f"attempt {attempt} {r.status} ({'; '.join(why)[:200]}) while the harness's stream "
                      f"stalled {gap_s * 1e3:.0f} ms: retried")
        _recover(ctx, r)
    return r  # not reached: the last attempt returns above


def _recover(ctx: HilContext, r: ScenarioResult) -> None:
    """After an error: a dead driver we own is restarted; the arm is stopped and un-latched."""
    try:
        if ctx.proc is not None and not ctx.proc.running():
            r.notes.append(f"driver process had exited (code {ctx.proc.proc.returncode}); restarting it")
            t = now_ns()
            ctx.proc.start()
            wait_until(lambda: bool(ctx.client.since(t)), CONNECT_TIMEOUT_S, "restarted driver's state", ctx.proc)
        ctx.client.estop(False, "hil recovery")
        ctx.client.control("stop", "hil recovery")
        ctx.client.control("clear_fault", "hil recovery")
    except AgrtError as e:
        r.notes.append(f"recovery failed: {e}")


def _park(client: ArmClient | None) -> None:
    """Stop, wait for rest, disable: the arm is left braked/held by its controller."""
    if client is None:
        return
    try:
        client.control("stop", "hil finished")
        client.wait_state(lambda st: st.mode != "stopping" and float(np.max(np.abs(st.dq_rad_s))) < 0.01, 5.0,
                          "arm at rest")
        client.control("disable", "hil finished")
    except AgrtError as e:
        log.warning("could not park the arm: %s", e)


def _write(s: HilSetup, ctx: HilContext | None, client: ArmClient | None, results: list[ScenarioResult],
           t0_ns: int, exit_code: int | None) -> None:
    header = {"robot": s.robot.name, "arm": s.arm, "rig": str(s.rig_path), "driver_kind": s.driver_kind,
              "driver_args": s.driver_args, "attach": s.attach, "real": s.real, "bus": s.bus.model_dump(),
              "speed_scale": s.speed_scale, "amplitude_rad": s.amplitude_rad, "timing_tol_s": s.timing_tol_s,
              "threshold_overrides": s.overrides, "started_ns": t0_ns,
              "driver_info": info_json(ctx.info if ctx else None), "driver_exit_code": exit_code,
              "setpoint_rate_hz": s.rig.streamer.rate_hz, "setpoint_deadline_s": s.rig.streamer.setpoint_deadline_s}
    write_report(s.out_dir / "hil_report.json", header, results)
    if client is None or not client.states:
        return
    t = np.array([st.t_ns for _, st in client.states], dtype=np.int64)
    q = np.array([st.q_rad for _, st in client.states])
    cmd = [(x.t_ns, x.q_rad) for x in client.sent_log if len(x.t_ns)]
    spans = [(r.name, r.t_start_ns, r.t_end_ns) for r in results]
    try:
        plot_joints(s.out_dir / "hil_joints.png", s.robot.joint_names, (t, q), cmd, spans, int(t[0]))
    except AgrtError as e:
        print(f"agrt hil: {e}", file=sys.stderr)
