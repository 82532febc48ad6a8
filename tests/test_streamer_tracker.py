"""RuckigTracker / LinearReplaceTracker / JointPlan: behaviour in simulated time."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import ruckig

from agrt.errors import AgrtError, ConfigError, PlanningError
from agrt.streamer.baseline import LinearReplaceTracker
from agrt.streamer.plan import JointPlan, PlanError
from agrt.streamer.tracker import RuckigTracker

DT_S, DT_NS = 0.002, 2_000_000
T0_NS = 1_700_000_000_000_000_000
V_MAX, A_MAX, J_MAX = 2.0, 8.0, 80.0
REL = 1e-6


def make(cls=RuckigTracker, dof=6, q0=None, **kw):
    tr = cls(dof, DT_S, V_MAX, A_MAX, J_MAX, q_min=kw.pop("q_min", -3.0),
             q_max=kw.pop("q_max", 3.0))
    tr.reset(np.zeros(dof) if q0 is None else q0)
    return tr


def min_jerk_plan(q_a, q_b, t_start_ns, duration_s, wp_dt_s=0.1, rest_wps=1, plan_id=1):
    """Waypoints (on the tick grid) of a curved minimum-jerk move q_a -> q_b, at rest at both
    ends, preceded by ``rest_wps`` waypoints at q_a."""
    q_a, q_b = np.asarray(q_a, float), np.asarray(q_b, float)
    n_move = int(round(duration_s / wp_dt_s))
    x = np.concatenate([np.zeros(rest_wps), np.arange(1, n_move + 1) / n_move])  # (K,)
    m = 10 * x**3 - 15 * x**4 + 6 * x**5
    bulge = 0.1 * np.sin(np.pi * m)[:, None] * np.linspace(1.0, -1.0, q_a.size)
    q = q_a + m[:, None] * (q_b - q_a) + bulge  # (K, n)
    t = t_start_ns + np.round(wp_dt_s * 1e9).astype(np.int64) * np.arange(1, len(x) + 1)
    return JointPlan(t, q, plan_id=plan_id)


def run(tr, now_ns, n_ticks, plans=None):
    """Step n_ticks from now_ns; plans maps tick index -> plan. Returns t_out (N,), q, dq, ddq."""
    plans = plans or {}
    t_out, qs, dqs, ddqs = [], [], [], []
    for i in range(n_ticks):
        now = now_ns + i * DT_NS
        if i in plans:
            tr.set_plan(plans[i], now)
        q, dq, ddq = tr.step(now)
        t_out.append(now + DT_NS)
        qs.append(q)
        dqs.append(dq)
        ddqs.append(ddq)
    return np.array(t_out), np.array(qs), np.array(dqs), np.array(ddqs)


def assert_within_limits(q0, q, dq, ddq, ddq0=None):
    """Per-tick output respects v/a/j limits; q moves consistently with the limits."""
    assert np.abs(dq).max() <= V_MAX * (1 + REL)
    assert np.abs(ddq).max() <= A_MAX * (1 + REL)
    ddq_all = np.vstack([np.zeros_like(ddq[:1]) if ddq0 is None else ddq0[None], ddq])
    assert np.abs(np.diff(ddq_all, axis=0)).max() / DT_S <= J_MAX * (1 + REL)
    q_all = np.vstack([q0[None], q])
    assert np.abs(np.diff(q_all, axis=0)).max() <= V_MAX * DT_S * (1 + REL)


# ------------------------------------------------------------------------- tracking
def test_feasible_plan_passes_through_every_waypoint_on_time():
    q_a, q_b = np.zeros(7), np.linspace(0.3, -0.4, 7)
    tr = make(dof=7, q0=q_a)
    plan = min_jerk_plan(q_a, q_b, T0_NS, 2.0)
    n = int((plan.t_ns[-1] - T0_NS) // DT_NS) + 200
    t_out, q, dq, ddq = run(tr, T0_NS, n, {0: plan})
    for t_k, q_k in zip(plan.t_ns, plan.q_rad):
        i = int(np.flatnonzero(t_out == t_k)[0])
        assert np.abs(q[i] - q_k).max() < 1e-4
    assert_within_limits(q_a, q, dq, ddq)
    assert tr.mode == "idle" and not tr.is_moving
    np.testing.assert_allclose(q[-1], plan.q_rad[-1], atol=1e-9)


def test_infeasible_plan_respects_limits_and_lags():
    q_a = np.zeros(6)
    q_b = np.array([1.5, -1.2, 0.8, 0.0, 1.0, -0.5])  # in 0.3 s: far beyond a_max and j_max
    tr = make(q0=q_a)
    plan = min_jerk_plan(q_a, q_b, T0_NS, 0.3, rest_wps=0)
    t_out, q, dq, ddq = run(tr, T0_NS, 800, {0: plan})
    assert_within_limits(q_a, q, dq, ddq)
    i_last = int(np.flatnonzero(t_out == plan.t_ns[-1])[0])
    assert np.abs(q[i_last] - q_b).max() > 0.1  # behind the plan at its end ...
    assert tr.lag_s == 0.0 and tr.mode == "idle"  # ... and at rest on it later
    np.testing.assert_allclose(q[-1], q_b, atol=1e-9)
    assert np.all(dq[-1] == 0.0)


def test_step_returns_the_setpoint_one_tick_ahead():
    tr = make()
    tr.step(T0_NS)
    assert tr.t_cmd_ns == T0_NS + DT_NS
    q1 = tr.step(T0_NS + DT_NS)[0]
    q1_again = tr.step(T0_NS + DT_NS)[0]  # same tick twice: no second advance
    assert tr.t_cmd_ns == T0_NS + 2 * DT_NS
    np.testing.assert_array_equal(q1, q1_again)


def test_stop_decelerates_within_limits_then_holds():
    q_a, q_b = np.zeros(6), np.full(6, 1.0)
    tr = make(q0=q_a)
    _, q, dq, ddq = run(tr, T0_NS, 400, {0: min_jerk_plan(q_a, q_b, T0_NS, 1.5)})
    assert np.abs(dq[-1]).max() > 0.5  # well under way
    tr.stop("e-stop")
    assert tr.mode == "stopping" and tr.stop_reason == "e-stop"
    _, q2, dq2, ddq2 = run(tr, T0_NS + 400 * DT_NS, 300)
    assert_within_limits(q[-1], q2, dq2, ddq2, ddq0=ddq[-1])
    assert tr.mode == "holding" and not tr.is_moving
    assert np.all(dq2[-1] == 0.0) and np.all(ddq2[-1] == 0.0)
    np.testing.assert_array_equal(q2[-1], q2[-50])  # holds still
    v_along = dq2 @ np.ones(6)
    assert np.all(v_along >= -1e-9)  # decelerates along the path, no reversal


def test_braking_path_is_the_stop_that_stop_makes():
    """The streamer's guard checks braking_at(): it must be where stop() then takes the arm,
    tick by tick (a curved, not straight-line, stop: joints finish in step, not in line)."""
    q_a, q_b = np.zeros(6), np.array([1.0, -0.6, 0.3, 0.8, -1.0, 0.2])
    tr = make(q0=q_a)
    _, q, dq, ddq = run(tr, T0_NS, 300, {0: min_jerk_plan(q_a, q_b, T0_NS, 1.2)})
    assert np.abs(dq[-1]).max() > 0.3 and np.abs(ddq[-1]).max() > 0.1  # moving and accelerating
    T = tr.braking_duration_s()
    predicted = [tr.braking_at(k * DT_S) for k in range(1, int(T / DT_S) + 1)]
    tr.stop("test")
    _, q2, dq2, _ = run(tr, T0_NS + 300 * DT_NS, int(T / DT_S) + 20)
    np.testing.assert_allclose(np.array(predicted), q2[: len(predicted)], atol=1e-6)
    assert not tr.is_moving and tr.braking_duration_s() is None
    np.testing.assert_allclose(q2[-1], predicted[-1], atol=1e-6)
    travel = q2[-1] - q[-1]
    assert np.ptp(travel / dq[-1]) > 0.01  # not proportional to the velocity: a straight line would miss it


def test_new_chunk_mid_motion_is_continuous():
    q_a = np.zeros(6)
    tr = make(q0=q_a)
    first = min_jerk_plan(q_a, np.full(6, 0.8), T0_NS, 2.0, plan_id=1)
    i_new = 300
    now_new = T0_NS + i_new * DT_NS
    q_mid = first.sample(now_new)
    second = min_jerk_plan(q_mid + 0.05, np.full(6, -0.2), now_new - 100_000_000, 2.0,
                           rest_wps=0, plan_id=2)  # computed 0.1 s ago, disagrees by 50 mrad
    _, q, dq, ddq = run(tr, T0_NS, 700, {0: first, i_new: second})
    assert_within_limits(q_a, q, dq, ddq)
    jump = np.abs(q[i_new] - q[i_new - 1]).max()
    assert jump <= V_MAX * DT_S * (1 + REL)  # no jump larger than one tick at max velocity
    assert np.abs(dq[i_new] - dq[i_new - 1]).max() <= A_MAX * DT_S * (1 + REL)
    assert np.abs(ddq[i_new] - ddq[i_new - 1]).max() <= J_MAX * DT_S * (1 + REL)
    assert tr.plan_id == 2


def test_new_plan_starts_from_commanded_state():
    tr = make()
    run(tr, T0_NS, 200, {0: min_jerk_plan(np.zeros(6), np.full(6, 0.5), T0_NS, 1.0)})
    q_cmd, dq_cmd, _ = tr.state
    now = T0_NS + 200 * DT_NS
    tr.set_plan(min_jerk_plan(q_cmd, q_cmd, now, 0.5), now)
    np.testing.assert_array_equal(tr.state[0], q_cmd)  # set_plan alone moves nothing
    q_next, dq_next, _ = tr.step(now)
    np.testing.assert_allclose(q_next, q_cmd + dq_cmd * DT_S, atol=A_MAX * DT_S**2)


# ------------------------------------------------------------------------- roll-back
def delayed_chunks(n_chunks=8, period_s=0.2, delay_s=0.15, speed=0.5):
    """Chunks anchored at the (perfect) observed state: joint 0 advances at `speed` rad/s."""
    chunks = {}
    for c in range(n_chunks):
        t_obs_s = c * period_s
        t_s = t_obs_s + 0.1 * np.arange(20)
        q = np.zeros((20, 6))
        q[:, 0] = speed * t_s + 0.002 * (-1) ** c  # consecutive chunks disagree slightly
        q[:, 1] = 0.2 * np.sin(t_s)
        plan = JointPlan(T0_NS + np.round(t_s * 1e9).astype(np.int64), q, plan_id=c)
        chunks[int(round((t_obs_s + delay_s) / DT_S))] = plan
    return chunks


def test_delayed_chunks_ruckig_never_moves_backwards_baseline_does():
    chunks = delayed_chunks()
    _, _, dq_r, _ = run(make(), T0_NS, 900, chunks)
    _, _, dq_b, _ = run(make(LinearReplaceTracker), T0_NS, 900, chunks)
    start = min(chunks)
    assert dq_r[start:, 0].min() >= -1e-9  # the dominant joint never reverses
    assert dq_b[start:, 0].min() < -0.5  # the baseline is yanked back at every arrival


def test_chunk_boundary_benchmark_rollback_and_jerk():
    path = Path(__file__).resolve().parents[1] / "tools" / "bench_streamer.py"
    spec = importlib.util.spec_from_file_location("bench_streamer", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    res = bench.chunk_boundary_comparison(inference_delay_s=0.15, duration_s=3.0)
    r, b = res["ruckig"], res["baseline"]
    assert r["rollback_count"] == 0 and r["rollback_max_rad"] < 1e-4
    assert b["rollback_count"] >= 5 and b["rollback_max_rad"] > 0.05
    assert r["peak_jerk"] <= res["config"]["j_max"] * (1 + REL)
    assert b["peak_jerk_near_arrival"] > 100 * res["config"]["j_max"]
    assert r["progress_ratio"] > 0.9 > b["progress_ratio"]
    assert r["errors"] == 0


# ------------------------------------------------------------------------- limits, errors
def test_position_targets_are_clamped_and_counted():
    tr = make(q_min=-1.0, q_max=0.5)
    plan = min_jerk_plan(np.zeros(6), np.array([0.8, 0.2, 0, 0, 0, 0]), T0_NS, 1.0)
    tr.set_plan(plan, T0_NS)
    assert tr.clamp_count > 0
    _, q, _, _ = run(tr, T0_NS, 700)
    assert q[:, 0].max() <= 0.5 + 1e-9
    assert q[-1, 0] == pytest.approx(0.5, abs=1e-9)


class FailingOtg:
    """Wraps ruckig.Ruckig; fails position-control updates (and velocity ones if asked)."""

    def __init__(self, otg, how="raise", fail_stop=False):
        self.otg, self.how, self.fail_stop = otg, how, fail_stop

    def __getattr__(self, name):
        return getattr(self.otg, name)

    def update(self, inp, out):
        if inp.control_interface == ruckig.ControlInterface.Position or self.fail_stop:
            if self.how == "raise":
                raise ruckig.RuckigError("injected failure")
            return ruckig.Result.ErrorInvalidInput
        return self.otg.update(inp, out)


@pytest.mark.parametrize("how", ["raise", "code"])
def test_ruckig_error_goes_to_controlled_stop(how):
    tr = make()
    _, q, dq, ddq = run(tr, T0_NS, 300, {0: min_jerk_plan(np.zeros(6), np.ones(6), T0_NS, 1.5)})
    tr._otg = FailingOtg(tr._otg, how)
    tr.set_plan(min_jerk_plan(q[-1], np.zeros(6), T0_NS + 300 * DT_NS, 1.0), T0_NS + 300 * DT_NS)
    _, q2, dq2, ddq2 = run(tr, T0_NS + 300 * DT_NS, 300)
    assert tr.error_count >= 1 and tr.fault is not None
    assert tr.stop_reason.startswith("tracking failed")
    assert tr.mode == "holding" and np.all(dq2[-1] == 0.0)
    assert np.all(np.isfinite(q2))
    assert_within_limits(q[-1], q2, dq2, ddq2, ddq0=ddq[-1])


def test_stop_that_ruckig_cannot_compute_still_brakes_to_rest():
    tr = make()
    _, q, dq, _ = run(tr, T0_NS, 300, {0: min_jerk_plan(np.zeros(6), np.ones(6), T0_NS, 1.5)})
    tr._otg = FailingOtg(tr._otg, fail_stop=True)
    _, q2, dq2, ddq2 = run(tr, T0_NS + 300 * DT_NS, 300)
    assert tr.mode == "holding" and np.all(dq2[-1] == 0.0)
    assert np.abs(ddq2).max() <= A_MAX * (1 + REL)
    assert np.abs(np.diff(np.vstack([q[-1:], q2]), axis=0)).max() <= V_MAX * DT_S * (1 + REL)


def test_set_plan_rejects_stale_and_mismatched_plans_without_changing_state():
    tr = make()
    run(tr, T0_NS, 100, {0: min_jerk_plan(np.zeros(6), np.ones(6), T0_NS, 1.0)})
    before, mode = tr.state[0], tr.mode
    now = T0_NS + 100 * DT_NS
    stale = JointPlan(np.array([now - 10, now + DT_NS]), np.zeros((2, 6)))
    with pytest.raises(PlanError, match="stale"):
        tr.set_plan(stale, now)
    with pytest.raises(PlanError, match="joints"):
        tr.set_plan(JointPlan(np.array([now + 10**8]), np.zeros((1, 5))), now)
    np.testing.assert_array_equal(tr.state[0], before)
    assert tr.mode == mode


def test_pause_at_a_pose_is_held_until_the_plan_moves_on():
    t = T0_NS + np.arange(1, 8) * 200_000_000
    q = np.zeros((7, 6))
    q[:, 0] = [0.0, 0.01, 0.01, 0.01, 0.01, 0.01, 0.02]  # waits 0.8 s at 0.01 (e.g. grasping)
    tr = make()
    t_out, q_out, _, _ = run(tr, T0_NS, 800, {0: JointPlan(t, q)})
    i_wait = int(np.flatnonzero(t_out == t[4])[0])
    assert q_out[i_wait, 0] == pytest.approx(0.01, abs=1e-4)
    i_end = int(np.flatnonzero(t_out == t[-1])[0])
    assert q_out[i_end, 0] == pytest.approx(0.02, abs=1e-4)  # the plan was not cut short
    assert tr.mode == "idle"


def test_gripper_commands_follow_waypoint_times():
    tr = make()
    plan = JointPlan(T0_NS + np.array([1, 2, 3]) * 100_000_000, np.zeros((3, 6)),
                     gripper=np.array([0.08, np.nan, 0.02]))
    run(tr, T0_NS, 60, {0: plan})
    assert tr.gripper == pytest.approx(0.08)  # first waypoint passed, NaN = no change
    run(tr, T0_NS + 60 * DT_NS, 100)
    assert tr.gripper == pytest.approx(0.02)


def test_tracker_needs_a_state_and_valid_limits():
    tr = RuckigTracker(6, DT_S, V_MAX, A_MAX, J_MAX)
    with pytest.raises(AgrtError):
        tr.step(T0_NS)
    with pytest.raises(ConfigError):
        RuckigTracker(6, DT_S, -1.0, A_MAX, J_MAX)
    with pytest.raises(ConfigError):
        RuckigTracker(6, DT_S, V_MAX, A_MAX, J_MAX, q_min=1.0, q_max=0.0)


# ------------------------------------------------------------------------- JointPlan
def test_plan_validation_errors():
    t = T0_NS + np.arange(3) * 10**8
    q = np.zeros((3, 2))
    assert issubclass(PlanError, PlanningError)
    bad = q.copy()
    bad[1, 1] = np.nan
    cases = [
        ((t, bad), "not finite"),
        ((t[::-1], q), "strictly increasing"),
        ((np.array([t[0], t[0], t[1]]), q), "strictly increasing"),
        ((t, np.zeros((2, 2))), "shape"),
        ((t, np.zeros(3)), "shape"),
        ((np.array([], dtype=np.int64), np.zeros((0, 2))), "K >= 1"),
        ((np.array([0.5, 1.5, 2.5]), q), "whole nanoseconds"),
    ]
    for args, msg in cases:
        with pytest.raises(PlanError, match=msg):
            JointPlan(*args)
    with pytest.raises(PlanError, match="gripper"):
        JointPlan(t, q, gripper=np.zeros(2))
    with pytest.raises(PlanError, match="gripper"):
        JointPlan(t, q, gripper=np.array([0.1, np.inf, 0.1]))
    with pytest.raises(PlanError, match="plan_id"):
        JointPlan(t, q, plan_id="3")


def test_plan_velocities_and_sampling():
    t = T0_NS + np.array([0, 1, 3]) * 10**8  # non-uniform
    q = np.array([[0.0], [0.1], [0.5]])
    plan = JointPlan(t, q)
    v = plan.velocities()
    np.testing.assert_allclose(v[:, 0], [1.0, 0.5 / 0.3, 0.0])
    np.testing.assert_allclose(plan.sample(T0_NS + 2 * 10**8), [0.3])
    np.testing.assert_allclose(plan.sample(T0_NS - 1), [0.0])
    np.testing.assert_allclose(plan.sample(T0_NS + 10**9), [0.5])
    assert not plan.q_rad.flags.writeable
    assert len(plan.after(T0_NS + 10**8)) == 1
    with pytest.raises(PlanError, match="past"):
        plan.after(int(t[-1]))
