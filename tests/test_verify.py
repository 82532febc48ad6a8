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
