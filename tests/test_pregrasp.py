"""Pre-grasp: the lift is a separate plan that starts only once the measured gripper closed."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import numpy as np
import pytest

from agrt.timing import now_ns
from agrt.config import load_rig
from agrt.errors import SafetyStop
from agrt.planning.planner import MotionPlanner
from agrt.runtime.assemble import build_arms, build_scene
from agrt.runtime.loop import Runtime as Loop
from agrt.runtime.pregrasp import START_MARGIN_S, pregrasp_targets


@pytest.fixture(scope="module")
def plan():
    rig = load_rig("ur5_yam")
    kin = build_arms(rig)
    pl = MotionPlanner(kin, build_scene(rig, kin), rig.planner, rig.task.T_obj_ee.T(), rig.perception.T_pflange_head.T())
    home = {r: k.config.q_home_rad for r, k in kin.items()}
    return kin, pregrasp_targets(rig, pl, {r: (now_ns(), q) for r, q in home.items()})


def test_close_and_lift_parts_split_the_grasp_at_the_closed_hold(plan):
    kin, seg = plan
    close, lift = seg.close_part(), seg.lift_part()
    n = len(seg.grasp.t_ns)
    assert len(close.t_ns) + len(lift.t_ns) == n and len(lift.t_ns) > 0
    g = close.gripper_m["manip"]
    assert np.nanmin(g) == pytest.approx(0.0) and np.all(np.isnan(lift.gripper_m["manip"]))  # closed before the lift
    np.testing.assert_allclose(close.q_rad["manip"][-1], close.q_rad["manip"][-2], atol=1e-9)  # at rest: the hold
    np.testing.assert_allclose(lift.q_rad["manip"], seg.grasp.q_rad["manip"][len(close.t_ns):])
    T_hold, T_top = kin["manip"].fk_ee(close.q_rad["manip"][-1]), kin["manip"].fk_ee(lift.q_rad["manip"][-1])
    assert T_top[2, 3] - T_hold[2, 3] == pytest.approx(0.10, abs=1e-3)  # rig task.pregrasp.lift_m
    for part in (close, lift):  # each re-timed to start shortly after now
        assert abs((part.t_ns[0] - now_ns()) / 1e9 - START_MARGIN_S) < 0.05


def _loop(widths, open_m=0.085):
    """The two attributes _await_gripper_closed reads, the gripper width following ``widths``."""
    it = iter(widths)
    state = SimpleNamespace(gripper_m=None)

    def check():
        state.gripper_m = next(it, state.gripper_m)

    gripper = SimpleNamespace(kind="robotiq_2f85", open_width_m=open_m)
    return SimpleNamespace(planner=SimpleNamespace(kin={"manip": SimpleNamespace(config=SimpleNamespace(gripper=gripper))}),
                           peers=SimpleNamespace(states={"manip": state}), _check_peers=check)


def test_the_lift_waits_for_a_closing_gripper_to_settle():
    closing = list(np.linspace(0.085, 0.052, 20)) + [0.052] * 50  # stalls on a 5 cm object
    lp = _loop(closing)
    asyncio.run(Loop._await_gripper_closed(lp, timeout_s=3.0))
    assert lp.peers.states["manip"].gripper_m == pytest.approx(0.052)


@pytest.mark.parametrize("widths, needle", [([0.085] * 200, "did not close"), ([None] * 200, "width None")])
def test_a_gripper_that_does_not_close_stops_the_episode(widths, needle):
    with pytest.raises(SafetyStop, match=needle):
        asyncio.run(Loop._await_gripper_closed(_loop(widths), timeout_s=0.3))


def _streamer_loop(statuses):
    """What _await_tracked reads: the streamer status, advanced through ``statuses`` per check."""
    it = iter(statuses)
    peers = SimpleNamespace(streamer=None)

    def check():
        peers.streamer = next(it, peers.streamer)

    return SimpleNamespace(peers=peers, _check_peers=check)


def _status(t_ns, plan_id, stop_reason="", mode="tracking"):
    return SimpleNamespace(t_ns=t_ns, plan_id=plan_id, stop_reason=stop_reason, mode=mode)


def test_a_scripted_motion_the_streamer_stopped_ends_the_episode_with_its_reason():
    t0 = now_ns()
    why = "driver manip stopped tracking the stream (mode stopping: setpoint stream expired after seq 9)"
    statuses = [_status(t0 - 1, 3, "earlier stop")] * 3 + [_status(t0 + 200_000_000, 4, why)]
    t_start = time.monotonic()
    with pytest.raises(SafetyStop, match=r"pre_grasp motion \(plan 4\) interrupted: driver manip stopped"):
        asyncio.run(Loop._await_tracked(_streamer_loop(statuses), 4, t0, t0 + 5_000_000_000, "pre_grasp"))
    assert time.monotonic() - t_start < 1.0  # at once, not at the end of the plan


def test_a_scripted_motion_tracked_to_its_end_passes_and_one_never_taken_stops():
    t0 = now_ns()
    # a stop reason from before the resume (status not newer than the settle time) is not this plan's
    ok = [_status(t0 + 1, 3, "episode stopped before"), _status(t0 + 200_000_000, 4, mode="holding")]
    asyncio.run(Loop._await_tracked(_streamer_loop(ok), 4, t0, t0 + 300_000_000, "home"))
    t0 = now_ns()
    with pytest.raises(SafetyStop, match=r"home motion \(plan 4\) was not taken by the streamer \(it reports plan 3"):
        asyncio.run(Loop._await_tracked(_streamer_loop([_status(t0 + 200_000_000, 3, mode="holding")]), 4, t0,
                                        t0 + 300_000_000, "home"))
