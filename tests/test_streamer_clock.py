"""PeriodicClock, try_realtime and LatenessStats (loose timing only; no tight wall-clock bounds)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from agrt.errors import ConfigError
from agrt.streamer import clock as clock_mod
from agrt.streamer.clock import LatenessStats, PeriodicClock, try_realtime


def test_ticks_at_the_right_average_period():
    clk = PeriodicClock(200.0)
    clk.start()
    deadlines, wakeups = [], []
    for _ in range(100):
        late_ns = clk.wait()
        assert late_ns >= 0
        deadlines.append(clk.deadline_ns)
        wakeups.append(time.monotonic_ns())
    grid = np.diff(deadlines)
    assert np.all(grid % clk.period_ns == 0)  # deadlines stay on the absolute grid
    mean_period_s = (wakeups[-1] - wakeups[0]) / 99 / 1e9
    assert 0.004 < mean_period_s < 0.010  # 5 ms nominal; loose for a loaded CI machine
    assert clk.ticks == 100


def test_blocked_tick_skips_ahead_and_counts_overruns():
    clk = PeriodicClock(200.0)
    clk.wait()
    first = clk.deadline_ns
    time.sleep(4.5 * clk.period_ns / 1e9)  # blocked: the next deadline is missed by >3 periods
    late_ns = clk.wait()
    woke_ns = clk.deadline_ns + late_ns
    assert late_ns >= 3 * clk.period_ns
    assert clk.overruns >= 3
    assert clk.overruns == late_ns // clk.period_ns
    clk.wait()  # the next tick lies after the late wake-up: no burst of catch-up ticks
    assert woke_ns < clk.deadline_ns <= woke_ns + clk.period_ns
    assert (clk.deadline_ns - first) % clk.period_ns == 0


def test_clock_rejects_bad_rates():
    with pytest.raises(ConfigError):
        PeriodicClock(0.0)
    with pytest.raises(ConfigError):
        PeriodicClock(100.0, spin_s=-1.0)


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
