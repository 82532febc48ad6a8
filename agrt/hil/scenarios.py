"""Motion scenarios: ``small_moves`` (tracking) and ``latency`` (setpoint -> applying tick).

Each scenario takes a :class:`HilContext` and a fresh :class:`ScenarioResult`, leaves the arm
enabled and at rest where it started, and records numbers and checks in the result. The fault
scenarios are in :mod:`agrt.hil.faults`; ``SCENARIOS`` lists all of them in run order.
"""

from __future__ import annotations

import numpy as np

from agrt.hil import faults, motion
from agrt.hil.context import HilContext
from agrt.hil.result import SCENARIO_NAMES, ScenarioResult


def small_moves(ctx: HilContext, r: ScenarioResult) -> None:
    """Every joint out by <= amplitude (towards its farther limit) and back, together, at
    ``speed_scale`` of the velocity and acceleration limits; measured vs commanded."""
    q0, st0 = ctx.prepare("hil small_moves")
    delta = motion.excursion(q0, ctx.info.q_min_rad, ctx.info.q_max_rad, ctx.amplitude_rad)
    sent, plan = ctx.move(q0, delta, back=True)
    _, st1 = ctx.client.wait_state(lambda s: s.last_applied_seq >= int(sent.seq[-1]) - 2, 2.0,
                                   "the last setpoints applied")
    ctx.client.control("stop", "hil small_moves: done")
    _, st_end = ctx.client.wait_state(ctx.at_rest, 5.0, "arm at rest after the moves")
    t, q = ctx.states_in(sent.t0_ns, int(sent.t_ns[-1]))
    err = motion.tracking_errors(t, q, plan, sent.t0_ns)
    r.measure(delta_rad=delta.tolist(), peak_speed_rad_s=(np.abs(delta) * np.pi / 2 / _leg_s(ctx, delta)).tolist(),
              n_setpoints=len(sent.seq), n_states=len(t), lag_s=err["lag_s"],
              err_rms_at_lag_rad=err["err_rms_at_lag_rad"], rejected=st_end.rejected - st0.rejected,
              watchdog_trips=st_end.watchdog_trips - st0.watchdog_trips)
    r.check("err_max_rad", err["err_max_rad"], "<=", ctx.limit("small_moves.err_max_rad", 0.02))
    r.check("err_rms_rad", err["err_rms_rad"], "<=", ctx.limit("small_moves.err_rms_rad", 0.01))
    r.check("final_err_rad", float(np.max(np.abs(st_end.q_rad - q0))), "<=",
            ctx.limit("small_moves.final_err_rad", 0.005))
    r.check("clamps", st_end.clamps - st0.clamps, "<=", ctx.limit("small_moves.clamps", 0))
    r.require("no_fault", st_end.mode not in ("fault", "estop"), f"driver ended in {st_end.mode}: {st_end.faults}")


def _leg_s(ctx: HilContext, delta: np.ndarray) -> float:
    return motion.duration_s(delta, ctx.info.v_max_rad_s, ctx.info.a_max_rad_s2, ctx.speed_scale)


def latency(ctx: HilContext, r: ScenarioResult, duration_s: float = 1.0) -> None:
    """Stream the resting pose (nothing moves) and time each setpoint from its send to the
    first state whose ``last_applied_seq`` reaches it: that state's ``t_ns`` is the start of
    the tick that applied it, so the resolution is one state period."""
    q0, st0 = ctx.prepare("hil latency")
    z = np.zeros_like(q0)
    sent = ctx.client.stream(lambda _t: (q0, z, z), duration_s, ctx.rate_hz, ctx.deadline_s)
    ctx.client.wait_state(lambda s: s.last_applied_seq >= int(sent.seq[-1]) or s.mode != "tracking", 1.0,
                          "the last setpoint applied or expired")
    ctx.client.control("stop", "hil latency: done")
    _, st_end = ctx.client.wait_state(ctx.at_rest, 5.0, "arm at rest")
    states = [(t_rx, s) for t_rx, s in ctx.client.since(sent.t0_ns) if s.t_ns >= sent.t0_ns]
    t_st = np.array([s.t_ns for _, s in states], dtype=np.int64)
    t_rx = np.array([t for t, _ in states], dtype=np.int64)
    applied = np.maximum.accumulate(np.array([s.last_applied_seq for _, s in states], dtype=np.int64))
    idx = np.searchsorted(applied, sent.seq, side="left")  # first state that has applied seq
    ok = idx < len(states)
    lat_s = (t_st[idx[ok]] - sent.t_ns[ok]) / 1e9
    deliv_s = (t_rx - t_st) / 1e9
    dt_s = np.diff(t_st) / 1e9
    p50, p99 = (np.percentile(lat_s, [50, 99]) if lat_s.size else (np.nan, np.nan))
    r.measure(n_setpoints=len(sent.seq), n_states=len(states), apply_max_s=float(lat_s.max()) if lat_s.size else np.nan,
              apply_jitter_s=float(p99 - p50), state_period_s=float(np.median(dt_s)) if dt_s.size else np.nan,
              state_interval_p99_s=float(np.percentile(dt_s, 99)) if dt_s.size else np.nan,
              state_delivery_p50_s=float(np.percentile(deliv_s, 50)) if deliv_s.size else np.nan,
              state_delivery_p99_s=float(np.percentile(deliv_s, 99)) if deliv_s.size else np.nan,
              rejected=st_end.rejected - st0.rejected, resolution_s=ctx.state_period_s())
    r.check("apply_p50_s", float(p50), "<=", ctx.limit("latency.apply_p50_s", 2 * ctx.period_s + 0.002))
    r.check("apply_p99_s", float(p99), "<=", ctx.limit("latency.apply_p99_s", ctx.deadline_s))
    r.check("unapplied_frac", float(1 - ok.mean()) if ok.size else np.nan, "<=",
            ctx.limit("latency.unapplied_frac", 0.02))
    # A state stamped before the setpoint it reports: the two hosts' clocks disagree.
    r.measure(apply_min_s=float(lat_s.min()) if lat_s.size else np.nan)
    if lat_s.size and lat_s.min() < -0.001:
        r.notes.append(f"a state stamped {-lat_s.min() * 1e3:.1f} ms before the setpoint it applied: clock skew?")


SCENARIOS = {"small_moves": small_moves, "latency": latency, "stale_stream": faults.stale_stream,
             "estop": faults.estop, "runtime_killed": faults.runtime_killed, "restart": faults.restart}
if tuple(SCENARIOS) != SCENARIO_NAMES:  # the command line lists SCENARIO_NAMES without importing this module
    raise ImportError(f"agrt.hil.scenarios: SCENARIOS {list(SCENARIOS)} != result.SCENARIO_NAMES {SCENARIO_NAMES}")
