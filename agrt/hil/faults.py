"""Fail-closed scenarios: the stream goes silent, an e-stop, the streaming process is killed,
the driver process is killed and restarted. Each interrupts a slow move at its peak speed and
times the driver's reaction on the driver's own state clock (``ArmState.t_ns``).
"""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np

from agrt import timing
from agrt.timing import now_ns
from agrt.config.load import REPO_ROOT
from agrt.errors import DriverError
from agrt.hil import motion
from agrt.hil.client import read_record
from agrt.hil.context import HilContext
from agrt.hil.driverproc import die_with_parent, wait_until
from agrt.hil.result import ScenarioResult


def _move_setup(ctx: HilContext, reason: str):
    """(q0, state, delta, T_s, peak dq (n,)) of the interrupted move every fault scenario makes."""
    q0, st0 = ctx.prepare(reason)
    delta = motion.excursion(q0, ctx.info.q_min_rad, ctx.info.q_max_rad, ctx.amplitude_rad)
    T = motion.duration_s(delta, ctx.info.v_max_rad_s, ctx.info.a_max_rad_s2, ctx.speed_scale)
    return q0, st0, delta, T, delta * np.pi / (2 * T)


def _detect_default(ctx: HilContext) -> float:
    """The configured expiry plus one control period (+ coarser state, + scheduling slack)."""
    extra = max(0.0, ctx.state_period_s() - ctx.period_s)
    return ctx.expiry_s + ctx.period_s + extra + ctx.timing_tol_s


def stale_stream(ctx: HilContext, r: ScenarioResult) -> None:
    """Stop streaming at peak speed: the driver must stop once the last setpoint expires,
    come to rest within its limits, and then refuse a setpoint that is already past deadline."""
    q0, st0, delta, T, dq_peak = _move_setup(ctx, "hil stale_stream")
    plan = motion.cosine(q0, delta, T)
    sent = ctx.client.stream(plan, T / 2, ctx.rate_hz, ctx.deadline_s)
    t_last = int(sent.t_ns[-1])
    st_d, st_r = ctx.time_stop(r, t_last, dq_peak, ("detect_s", "stale_stream.detect_s", _detect_default(ctx)),
                               "stale_stream.rest_s")
    r.measure(expiry_s=ctx.expiry_s, detect_after_deadline_s=(st_d.t_ns - int(sent.deadline_ns[-1])) / 1e9,
              watchdog_trips=st_r.watchdog_trips - st0.watchdog_trips)
    overrun = np.abs(st_r.q_rad - plan((t_last - sent.t0_ns) / 1e9)[0])  # (n,) past the last command
    bound = np.abs(dq_peak) * (ctx.expiry_s + ctx.period_s + ctx.timing_tol_s + ctx.stop_bound_s(dq_peak)) + 1e-3
    r.measure(stop_overrun_rad=overrun.tolist())
    r.require("overrun_within_bound", bool(np.all(overrun <= bound)),
              f"moved {np.round(overrun, 4).tolist()} rad past the last setpoint (bound {np.round(bound, 4).tolist()})")
    r.require("nothing_applied_after_stream", st_r.last_applied_seq <= int(sent.seq[-1]),
              f"last_applied_seq {st_r.last_applied_seq} after the stream ended at seq {int(sent.seq[-1])}")
    t = now_ns()  # a setpoint already past its deadline must never be applied
    seq = ctx.client.put_one(st_r.q_rad, deadline_ns=t - 1_000_000, t_ns=t - 20_000_000)
    _, st = ctx.client.wait_state(lambda s: s.rejected > st_r.rejected, 1.0, "the expired setpoint rejected", t)
    r.require("expired_setpoint_rejected", st.last_applied_seq != seq and st.mode == "holding",
              f"expired setpoint seq {seq}: last_applied_seq {st.last_applied_seq}, mode {st.mode}")
    ctx.return_to(q0, "hil stale_stream return")


def estop(ctx: HilContext, r: ScenarioResult) -> None:
    """E-stop at peak speed while the stream goes on: mode estop within two control periods,
    at rest, every later setpoint rejected, clear_fault refused while engaged."""
    q0, st0, delta, T, dq_peak = _move_setup(ctx, "hil estop")
    seq_start = ctx.client.seq
    stop = threading.Event()
    th, _ = ctx.stream_async(motion.cosine(q0, delta, T), T, stop)
    t_e = 0
    try:
        half = seq_start + int(0.5 * T * ctx.rate_hz)
        ctx.client.wait_state(lambda s: s.mode == "tracking" and s.last_applied_seq >= half, T + 2.0,
                              "tracking at mid-move")
        t_e = ctx.client.estop(True, "hil estop scenario")
        react = ("reaction_s", "estop.reaction_s", 2 * ctx.period_s + ctx.timing_tol_s)
        st_d, st_r = ctx.time_stop(r, t_e, dq_peak, react, "estop.rest_s", ("estop",), ("estop",))
        t_rx = next(t for t, s in ctx.client.since(t_e) if s.seq == st_d.seq)
        r.measure(observed_s=(t_rx - t_e) / 1e9)
        th.join(T + 2.0)
        _, st = ctx.client.wait_state(lambda s: True, 1.0, "a state after the stream", now_ns())
        r.measure(rejected_after_estop=st.rejected - st_d.rejected)
        r.require("nothing_applied_after_estop", st.last_applied_seq == st_d.last_applied_seq,
                  f"last_applied_seq went {st_d.last_applied_seq} -> {st.last_applied_seq} after the e-stop")
        rep = ctx.client.control("clear_fault", "hil estop: still engaged")
        r.require("clear_refused_while_engaged", not rep.ok and rep.mode == "estop",
                  f"clear_fault while engaged answered ok={rep.ok} mode={rep.mode}: {rep.message}")
    finally:
        stop.set()
        th.join(2.0)
        if t_e:
            _release(ctx, r)
    ctx.return_to(q0, "hil estop return")


def _release(ctx: HilContext, r: ScenarioResult) -> None:
    """Release the harness's e-stop and clear the latch (retried: the release travels the bus)."""
    ctx.client.estop(False, "hil estop scenario over")
    deadline = timing.wall_monotonic_s() + 2.0
    while True:
        rep = ctx.client.control("clear_fault", "hil estop released")
        if rep.ok or timing.wall_monotonic_s() > deadline:
            break
        timing.wall_sleep_s(0.02)
    r.require("cleared_after_release", rep.ok and rep.mode in ("holding", "idle"),
              f"clear_fault after release: ok={rep.ok} mode={rep.mode}: {rep.message}")


def runtime_killed(ctx: HilContext, r: ScenarioResult) -> None:
    """A child process streams the move and is SIGKILLed at peak speed: the driver must stop."""
    q0, st0, delta, T, dq_peak = _move_setup(ctx, "hil runtime_killed")
    seq0 = ctx.client.seq + 1
    vec = lambda x: ",".join(f"{v:.9f}" for v in x)  # noqa: E731
    argv = [sys.executable, "-m", "agrt.hil.stream_child", "--rig-id", ctx.bus_cfg.rig_id, "--base-port",
            str(ctx.bus_cfg.base_port), "--arm", ctx.client.arm, f"--q0-rad={vec(q0)}", f"--delta-rad={vec(delta)}",
            "--duration-s", f"{T}", "--rate-hz", f"{ctx.rate_hz}", "--deadline-s", f"{ctx.deadline_s}",
            "--seq0", str(seq0), "--record", str(ctx.out_dir / "stream_child_setpoints.txt")]
    (ctx.out_dir / "stream_child_setpoints.txt").unlink(missing_ok=True)
    log = open(ctx.out_dir / "stream_child.log", "wb")
    child = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
    try:
        half = seq0 + int(0.5 * T * ctx.rate_hz)

        def mid_move() -> bool:
            if child.poll() is not None:
                raise DriverError(f"the streaming child exited early (code {child.returncode}); see stream_child.log")
            s = ctx.client.last()
            return s is not None and s.mode == "tracking" and s.last_applied_seq >= half

        wait_until(mid_move, 20.0, "the child's stream at mid-move")
        t_kill = now_ns()
        child.kill()
        child.wait()
        st_d, st_r = ctx.time_stop(r, t_kill, dq_peak, ("detect_s", "runtime_killed.detect_s",
                                                        _detect_default(ctx)), "runtime_killed.rest_s")
        r.measure(applied_seq_at_kill=st_d.last_applied_seq - seq0 + 1,
                  watchdog_trips=st_r.watchdog_trips - st0.watchdog_trips)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        log.close()
        sent = read_record(ctx.out_dir / "stream_child_setpoints.txt")
        ctx.client.sent_log.append(sent)  # for the plot and the stall check
    if len(sent.t_ns):  # the child's last setpoint, as it recorded it before the kill
        r.measure(n_child_setpoints=len(sent.t_ns), last_setpoint_to_kill_s=(t_kill - int(sent.t_ns[-1])) / 1e9,
                  detect_after_last_setpoint_s=(st_d.t_ns - int(sent.t_ns[-1])) / 1e9)
    ctx.client.seq = max(ctx.client.seq, (ctx.client.last() or st0).last_applied_seq)
    ctx.return_to(q0, "hil runtime_killed return")


def restart(ctx: HilContext, r: ScenarioResult) -> None:
    """SIGKILL the driver at rest, start it again: it must come back disabled, reconnect,
    enable and track a small move."""
    if ctx.proc is None:
        r.status = "skip"
        r.notes.append("attached to a running driver: the harness cannot restart it")
        return
    ctx.prepare("hil restart")
    t_kill = now_ns()
    ctx.proc.kill()
    t_gone = ctx.client.wait_alive(False, 3.0, t_kill)
    r.check("token_loss_s", (t_gone - t_kill) / 1e9, "<=", ctx.limit("restart.token_loss_s", 1.0))
    t_spawn = now_ns()
    ctx.proc.start()
    wait_until(lambda: bool(ctx.client.since(t_spawn)), 30.0, "state from the restarted driver", ctx.proc)
    t_rx, st = ctx.client.since(t_spawn)[0]
    r.check("restart_s", (t_rx - t_spawn) / 1e9, "<=", ctx.limit("restart.restart_s", 20.0))
    r.require("restarted_disabled", st.mode == "disabled", f"restarted driver came up in mode {st.mode}")
    info = ctx.client.info()
    r.require("same_joints", info.joint_names == ctx.info.joint_names,
              f"joints changed across the restart: {ctx.info.joint_names} -> {info.joint_names}")
    ctx.info = info
    q1, _ = ctx.prepare("hil restart: enable")
    delta = 0.5 * motion.excursion(q1, info.q_min_rad, info.q_max_rad, ctx.amplitude_rad)
    sent, plan = ctx.move(q1, delta, back=True)
    ctx.client.control("stop", "hil restart: done")
    _, st_end = ctx.client.wait_state(ctx.at_rest, 5.0, "arm at rest after the move")
    t, q = ctx.states_in(sent.t0_ns, int(sent.t_ns[-1]))
    err = motion.tracking_errors(t, q, plan, sent.t0_ns)
    r.check("err_max_rad", err["err_max_rad"], "<=", ctx.limit("restart.err_max_rad", 0.02))
    r.measure(final_err_rad=float(np.max(np.abs(st_end.q_rad - q1))))
