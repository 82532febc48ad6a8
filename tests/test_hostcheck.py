"""`agrt check --host`: every verdict path with fake probes, the real SCHED_FIFO probe, the CLI."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from agrt.cli import main
from agrt.config.rig import StreamerConfig
from agrt.runtime import hostcheck as hc
from agrt.runtime.hostcheck import (CLOCKSOURCE_PATH, GOVERNOR_PATH, FifoProbeResult, HostProbe, TimerSample,
                                    check_host, format_report, probe_sched_fifo, realtime_host_warning)

NAMES = ["cpu_cores", "load", "sched_fifo", "clocksource", "cpu_governor", "timer_jitter"]
EPERM = "[Errno 1] Operation not permitted"


def fake_probe(n_cores=8, load_1min=0.5, files=None, fifo=None, rtprio=(99, 99), late_us=None, wake_us=None):
    """A host that passes everything unless told otherwise; ``files`` maps path -> text (None:
    unreadable)."""
    cpus = set(range(n_cores))
    if files is None:
        files = {CLOCKSOURCE_PATH: "tsc\n", **{GOVERNOR_PATH.format(cpu=c): "performance\n" for c in cpus}}

    def read_text(path):
        if files.get(path) is None:
            raise FileNotFoundError(2, "No such file or directory", path)
        return files[path]

    def load_avg():
        if load_1min is None:
            raise OSError("Load averages are unobtainable")
        return (load_1min, 0.0, 0.0)

    late = np.full(100, 5.0) if late_us is None else np.asarray(late_us, dtype=float)
    wake = np.full(late.size, 80.0) if wake_us is None else np.asarray(wake_us, dtype=float)
    return HostProbe(cpus=lambda: cpus, load_avg=load_avg, read_text=read_text,
                     sched_fifo=lambda: FifoProbeResult(fifo or {1: None, 50: None}),
                     rtprio_limit=lambda: rtprio, timer=lambda: TimerSample(late, wake))


def by_name(report):
    return {c.name: c for c in report.checks}


def test_healthy_host_passes_every_check():
    r = check_host(fake_probe())
    assert [c.name for c in r.checks] == NAMES
    assert {c.verdict for c in r.checks} == {"pass"} and r.ok
    assert realtime_host_warning(r) is None


@pytest.mark.parametrize("n_cores, verdict", [(2, "fail"), (3, "fail"), (4, "warn"), (5, "warn"), (6, "pass")])
def test_cpu_cores(n_cores, verdict):
    c = by_name(check_host(fake_probe(n_cores=n_cores, load_1min=0.0)))["cpu_cores"]
    assert c.verdict == verdict and f"{n_cores} available" in c.detail


@pytest.mark.parametrize("load_1min, verdict", [(3.9, "pass"), (4.0, "warn"), (7.9, "warn"), (8.0, "fail")])
def test_load_is_per_available_core(load_1min, verdict):
    c = by_name(check_host(fake_probe(n_cores=8, load_1min=load_1min)))["load"]
    assert c.verdict == verdict and f"{load_1min:.2f}" in c.detail and "8 cores" in c.detail


def test_unreadable_load_is_a_note():
    c = by_name(check_host(fake_probe(load_1min=None)))["load"]
    assert c.verdict == "note" and "not readable" in c.detail


def test_sched_fifo_verdicts_and_rlimit():
    ok = by_name(check_host(fake_probe(rtprio=(0, 0))))["sched_fifo"]
    assert ok.verdict == "pass" and "RLIMIT_RTPRIO 0/0" in ok.detail and "privileged" in ok.detail
    low = by_name(check_host(fake_probe(fifo={1: None, 50: EPERM}, rtprio=(10, 10))))["sched_fifo"]
    assert low.verdict == "warn" and "refused at 50" in low.detail and "RLIMIT_RTPRIO 10/10" in low.detail
    r = check_host(fake_probe(fifo={1: EPERM, 50: EPERM}, rtprio=(0, 0)))
    no = by_name(r)["sched_fifo"]
    assert no.verdict == "fail" and EPERM in no.detail and not r.ok
    assert "sched_fifo" in realtime_host_warning(r)


def test_clocksource():
    files = {CLOCKSOURCE_PATH: "hpet\n"}
    assert by_name(check_host(fake_probe(files=files)))["clocksource"].verdict == "warn"
    c = by_name(check_host(fake_probe(files={})))["clocksource"]
    assert c.verdict == "warn" and "not readable" in c.detail


def test_governor():
    files = {CLOCKSOURCE_PATH: "tsc", GOVERNOR_PATH.format(cpu=0): "performance", GOVERNOR_PATH.format(cpu=1):
             "powersave"}
    g = by_name(check_host(fake_probe(n_cores=2, files=files)))["cpu_governor"]
    assert g.verdict == "warn" and "powersave on 1" in g.detail
    none = by_name(check_host(fake_probe(files={CLOCKSOURCE_PATH: "tsc"})))["cpu_governor"]
    assert none.verdict == "note" and "not readable" in none.detail


@pytest.mark.parametrize("p99_us, verdict", [(150.0, "pass"), (500.0, "warn"), (1500.0, "fail")])
def test_timer_jitter(p99_us, verdict):
    late_us = np.full(100, 5.0)
    late_us[-2:] = p99_us  # the 99th percentile of 100 samples lies between the two worst
    c = by_name(check_host(fake_probe(late_us=late_us)))["timer_jitter"]
    assert c.verdict == verdict and f"p99 {p99_us:.0f} us" in c.detail


def test_report_and_warning_name_each_failure():
    r = check_host(fake_probe(n_cores=2, load_1min=5.0, late_us=np.full(100, 2000.0)))
    text = format_report(r)
    assert len(text.splitlines()) == len(NAMES) + 1 and all(n in text for n in NAMES)
    w = realtime_host_warning(r)
    assert "\n" not in w and all(n in w for n in ("cpu_cores", "load", "timer_jitter"))
    assert "clocksource" not in w


def test_fifo_probe_leaves_the_calling_thread_at_sched_other():
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    res = probe_sched_fifo()
    assert os.sched_getscheduler(0) == os.SCHED_OTHER and os.sched_getparam(0).sched_priority == 0
    # its own thread is gone (other tests' threads may come and go meanwhile)
    assert set(res.outcomes) == {1, 50}
    assert not [t for t in threading.enumerate() if t.name == "agrt-hostcheck-fifo"]


def test_real_timer_measures_every_tick():
    s = hc.measure_timer(duration_s=0.02, period_s=0.002)
    assert s.late_us.shape == s.wake_overshoot_us.shape == (10,) and (s.late_us >= 0).all()


def test_needed_priority_is_the_streamers():
    cfg = StreamerConfig()
    assert hc.RT_PRIORITY_NEEDED == cfg.realtime_priority


def test_cli_host_only(capsys):
    code = main(["check", "--host"])
    out = capsys.readouterr().out
    assert code in (0, 1) and all(n in out for n in NAMES)
    assert code == (0 if "host: ok" in out else 1)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_cli_needs_robot_or_host(capsys):
    assert main(["check"]) == 2
    assert "--host" in capsys.readouterr().err
    assert main(["check", "--host", "--policy", "x.pt"]) == 2


def test_cli_host_and_robot(capsys, monkeypatch):
    monkeypatch.setattr(hc, "HostProbe", lambda: fake_probe(n_cores=2))
    code = main(["check", "--host", "--robot", "ur5"])
    out = capsys.readouterr().out
    assert code == 1 and "[fail] cpu_cores" in out and "homes collision-free" in out
