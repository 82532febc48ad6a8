"""The streamer's RateLoop on the wall clock, try_realtime and LatenessStats (loose timing only;
no tight wall-clock bounds)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from agrt import timing
from agrt.errors import ConfigError
from agrt.streamer import clock as clock_mod
from agrt.streamer.clock import LatenessStats, try_realtime
from agrt.timing.rate import RateLoop


def test_ticks_at_the_right_average_period():
    wall = timing.WallClock()
    loop = RateLoop(200.0, clock=wall)
    loop.start()
    ticks, deadlines, wakeups = [], [], []
    for _ in range(100):
        ticks.append(loop.wait())
        woke = wall.monotonic_ns()
        assert loop.last_late_ns >= 0
        deadlines.append(loop.scheduled_monotonic_ns())
        wakeups.append(woke)
        assert woke >= deadlines[-1]  # never returns before its deadline
    assert np.all(np.diff(ticks) >= 1)
    grid = np.diff(deadlines)
    assert np.all(grid % loop.period_ns == 0)  # deadlines stay on the absolute grid
    assert np.all(grid // loop.period_ns == np.diff(ticks))  # the tick index is the grid index
    mean_period_s = (wakeups[-1] - wakeups[0]) / 99 / 1e9
    assert 0.004 < mean_period_s < 0.010  # 5 ms nominal; loose for a loaded CI machine
    assert loop.tick == ticks[-1] == 99 + loop.overruns
    assert loop.stats()["ticks"] == loop.tick + 1


def test_start_anchors_the_first_deadline():
    wall = timing.WallClock()
    loop = RateLoop(100.0, clock=wall)
    first_ns = wall.monotonic_ns() + 20_000_000
    loop.start(first_ns)
    assert loop.wait() == 0
    assert loop.scheduled_monotonic_ns() == first_ns and wall.monotonic_ns() >= first_ns
    assert loop.wait() == 1 + loop.overruns
    assert loop.scheduled_monotonic_ns() - first_ns == loop.tick * loop.period_ns


def test_blocked_tick_skips_ahead_and_counts_overruns():
    wall = timing.WallClock()
    loop = RateLoop(50.0, clock=wall)  # 20 ms period: room for a loaded machine
    assert loop.wait() == 0
    first = loop.scheduled_monotonic_ns()
    timing.wall_sleep_s(4.1 * loop.period_ns / 1e9)  # blocked: the next deadlines are missed by >3 periods
    tick = loop.wait()
    woke_ns = wall.monotonic_ns()
    assert loop.overruns >= 3
    assert tick == 1 + loop.overruns  # the missed ticks are skipped, not run
    late_deadline = loop.scheduled_monotonic_ns()
    assert (late_deadline - first) % loop.period_ns == 0 and late_deadline <= woke_ns
    assert 0 <= loop.last_late_ns < loop.period_ns  # the latest deadline passed, not a missed one
    overruns = loop.overruns
    nxt = loop.wait()  # the next tick lies after the late wake-up: no burst of catch-up ticks
    assert nxt == tick + 1 + (loop.overruns - overruns)
    assert woke_ns < loop.scheduled_monotonic_ns() <= woke_ns + (nxt - tick) * loop.period_ns
    assert (loop.scheduled_monotonic_ns() - first) % loop.period_ns == 0


def test_clock_rejects_bad_rates():
    with pytest.raises(ConfigError):
        RateLoop(0.0)
    with pytest.raises(ConfigError):
        RateLoop(float("nan"))
    with pytest.raises(ConfigError):
        RateLoop(100.0, spin_s=-1.0)


def test_try_realtime_permitted(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, pol, p: calls.append((pid, pol)))
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(50))
    got = try_realtime(50)
    assert isinstance(got, str) and got == "SCHED_FIFO 50"
    assert calls == [(0, os.SCHED_FIFO)]  # 0 = the calling thread


def test_try_realtime_refused(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: (_ for _ in ()).throw(
        OSError(22, "Invalid argument")))
    got = try_realtime(50, cpus={0})
    assert isinstance(got, str)
    assert got.startswith("SCHED_OTHER (SCHED_FIFO refused:") and "not permitted" in got
    assert "affinity refused" in got


def test_try_realtime_mlock_refusal_is_reported(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, pol, p: None)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(10))
    monkeypatch.setattr(clock_mod, "_mlockall", lambda: "mlockall refused: test")
    assert try_realtime(10, lock_memory=True) == "SCHED_FIFO 10, mlockall refused: test"


def test_try_realtime_rejects_out_of_range_priority():
    with pytest.raises(ConfigError):
        try_realtime(1000)


def test_lateness_stats_ring_buffer():
    st = LatenessStats(capacity=100)
    for v_us in range(150):  # the first 50 fall out of the buffer
        st.add(v_us * 1000, overruns=1 if v_us == 149 else 0)
    s = st.summary()
    assert s["n"] == 100 and st.count == 150 and s["overruns"] == 1
    assert s["max_us"] == 149.0
    assert s["p50_us"] == pytest.approx(99.5)
    assert 148.0 <= s["p99_us"] <= s["p999_us"] <= 149.0
    np.testing.assert_array_equal(st.values_us()[:2], [50.0, 51.0])  # oldest first
    assert np.isnan(LatenessStats(4).summary()["p50_us"])
