"""Which policy waypoints the post-run check holds the arm to."""

from __future__ import annotations

import numpy as np

from agrt.runtime.verify import reached_waypoints


def _chunk(sent_ns: int, t0_ns: int, n: int = 5, step_ns: int = 100) -> dict:
    return {"kind": "policy", "sent_ns": sent_ns, "t_ns": [t0_ns + k * step_ns for k in range(n)]}


def test_waypoints_after_a_streamer_stop_are_not_held_against_the_arm():
    report = {"chunks": [{"kind": "home", "sent_ns": 0, "t_ns": [0]}, _chunk(1000, 1100), _chunk(2000, 2100)],
              "states": [["motion", 900], ["terminate", 2350]],
              "stops": [[500, "before the first chunk"], [1250, "step skipped: stale frame"]]}
    (c1, m1), (c2, m2) = reached_waypoints(report)
    assert m1.tolist() == [True, True, False, False, False]  # 1100, 1200 <= stop at 1250
    assert m2.tolist() == [True, True, True, False, False]  # until the episode stopped at 2350
    assert c2["sent_ns"] == 2000


def test_without_stops_a_chunk_runs_until_the_next_one_is_sent():
    report = {"chunks": [_chunk(1000, 1100), _chunk(1300, 1400)], "states": []}
    (_, m1), (_, m2) = reached_waypoints(report)
    assert m1.tolist() == [True, True, True, False, False]
    assert np.all(m2)


def _cmd_log(kinks_at: list[int], late_at: list[int], n: int = 500, dt_ns: int = 2_000_000) -> dict:
    """A 500 Hz command log at rest with a 0.2 mrad position step at each index in ``kinks_at``
    and the setpoint of each tick in ``late_at`` extrapolated 12 ms."""
    t = np.arange(n, dtype=np.int64) * dt_ns + 10**10
    q = np.zeros((n, 1))
    for i in kinks_at:
        q[i:, 0] += 2e-4  # over 10 ms windows: ~2 rad/s² either way
    t_sp = t - 1_000_000
    t_sp[late_at] = t[late_at] - 12_000_000
    return {"t_ns": t, "t_sp_ns": t_sp, "q_cmd": q, "seq": np.arange(n), "src": np.array(["setpoint"] * n)}


def test_limit_check_leaves_out_late_ticks_and_the_blend_after_them_only():
    from types import SimpleNamespace

    from agrt.runtime.verify import command_limit_violations

    cfg = SimpleNamespace(q_min_rad=np.array([-1.0]), q_max_rad=np.array([1.0]), v_max_rad_s=np.array([1.0]),
                          a_max_rad_s2=np.array([1.0]))
    assert command_limit_violations(_cmd_log([100], [100]), cfg)  # counted without a skip
    assert command_limit_violations(_cmd_log([100], [100]), cfg, skip_late_s=0.008) == []
    # 40 ms after the late tick: inside the blend span only when it is asked for
    assert command_limit_violations(_cmd_log([120], [100]), cfg, skip_late_s=0.008)
    assert command_limit_violations(_cmd_log([120], [100]), cfg, skip_late_s=0.008, skip_after_s=0.1) == []
    # and never further away, nor before
    assert command_limit_violations(_cmd_log([200], [100]), cfg, skip_late_s=0.008, skip_after_s=0.1)
    assert command_limit_violations(_cmd_log([60], [100]), cfg, skip_late_s=0.008, skip_after_s=0.1)
