"""Can this host run agrt's realtime path? (``agrt check --host``)

The realtime path is about six processes (streamer, two drivers, camera, runtime, policy in the
runtime) with three wall-clock loops at 500 Hz (the streamer and the two driver servo loops,
each a sleep-then-spin on a 2 ms grid, asking for SCHED_FIFO). Each check gives a verdict and a
one-line reason carrying the measured number. Thresholds (pass / warn / fail):

- ``cpu_cores``: cores in this process's affinity mask (``os.sched_getaffinity``), >= 6 / 4..5 /
  < 4. Four is one core per 500 Hz loop plus one for runtime, policy and camera; six is one per
  process.
- ``load``: 1-min load average per available core (``os.getloadavg``), < 0.5 / 0.5..1.0 / >= 1.0.
  At 1.0 every core is busy before agrt starts.
- ``sched_fifo``: SCHED_FIFO tried in a short-lived child thread (the caller stays SCHED_OTHER):
  granted at the streamer's priority (50) / granted at 1 only / refused. Refused, the loops run
  at SCHED_OTHER (drivers/sim_arm.py measured p99.9 6 ms vs 0.14 ms on a loaded 2-vCPU VM). RLIMIT_RTPRIO
  (soft/hard) is reported with it.
- ``clocksource``: ``tsc`` / anything else (hpet, acpi_pm: slow clock reads) or unreadable; never
  fails.
- ``cpu_governor``: ``performance`` on every readable available core / any other governor; never
  fails. No cpufreq in /sys (VMs) is a ``note``.
- ``timer_jitter``: p99 tick lateness (us) of 200 ms of 2 ms sleep-then-spin ticks on the wall
  clock (the scheme and ``spin_s`` of the streamer's ``agrt.timing.rate.RateLoop``) in the calling
  thread at SCHED_OTHER: <= 200 / <= 1000 / > 1000 us (half a period).

Verdicts are ``pass``, ``warn``, ``fail`` and ``note`` (information only, e.g. "not readable").
``HostReport.ok`` is true when no check failed; ``agrt check --host`` exits 0 then, else 1.

Every probe of the machine goes through :class:`HostProbe`, so tests feed fake /sys contents,
load and timings to :func:`check_host` without touching the host.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from agrt import timing
from agrt.config.rig import StreamerConfig

PASS, WARN, FAIL, NOTE = "pass", "warn", "fail", "note"

CORES_FAIL_BELOW = 4  # one per 500 Hz loop (streamer, 2 drivers) + one for runtime/policy/camera
CORES_WARN_BELOW = 6  # one per process of the realtime path
LOAD_PER_CORE_WARN = 0.5  # 1-min load average / available cores
LOAD_PER_CORE_FAIL = 1.0
_STREAMER = StreamerConfig()
RT_PRIORITY_NEEDED = _STREAMER.realtime_priority  # 50: the streamer's; the drivers ask for 40
JITTER_WARN_US = 200.0  # p99 tick lateness
JITTER_FAIL_US = 1000.0  # half a 500 Hz period
JITTER_DURATION_S = 0.2
JITTER_PERIOD_S = 0.002

CLOCKSOURCE_PATH = "/sys/devices/system/clocksource/clocksource0/current_clocksource"
GOVERNOR_PATH = "/sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor"


@dataclass(frozen=True)
class HostCheck:
    """One check: ``name``, ``verdict`` (pass | warn | fail | note), ``detail`` (one line)."""

    name: str
    verdict: str
    detail: str


@dataclass
class HostReport:
    checks: list[HostCheck] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when no check failed (warnings and notes allowed)."""
        return not self.failed

    @property
    def failed(self) -> list[HostCheck]:
        return [c for c in self.checks if c.verdict == FAIL]


@dataclass(frozen=True)
class FifoProbeResult:
    """Outcome of asking for SCHED_FIFO at each priority: ``None`` granted, else the error text."""

    outcomes: dict[int, str | None]


def _affinity() -> set[int]:
    if hasattr(os, "sched_getaffinity"):
        return set(os.sched_getaffinity(0))
    return set(range(os.cpu_count() or 1))


def _read_text(path: str) -> str:
    return Path(path).read_text()


def _rtprio_limit() -> tuple[int, int]:
    import resource

    return resource.getrlimit(resource.RLIMIT_RTPRIO)


def probe_sched_fifo(priorities: Sequence[int] = (1, RT_PRIORITY_NEEDED), timeout_s: float = 5.0) -> FifoProbeResult:
    """Try SCHED_FIFO at each priority in a short-lived child thread that drops back to
    SCHED_OTHER after each try. Linux schedules threads, so the calling thread is never changed."""
    outcomes: dict[int, str | None] = {p: "not tried (probe thread did not finish)" for p in priorities}
    if not hasattr(os, "sched_setscheduler"):
        return FifoProbeResult({p: "SCHED_FIFO unsupported on this platform" for p in priorities})

    def body() -> None:
        for p in priorities:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(p))
                outcomes[p] = None
            except OSError as e:
                outcomes[p] = str(e)
            finally:
                try:  # lowering to SCHED_OTHER is always allowed
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                except OSError:
                    pass

    t = threading.Thread(target=body, name="agrt-hostcheck-fifo", daemon=True)
    t.start()
    t.join(timeout_s)
    return FifoProbeResult(dict(outcomes))


@dataclass(frozen=True)
class TimerSample:
    """Per tick of a sleep-then-spin clock: ``late_us``, how late the tick returned after its
    deadline, and ``wake_overshoot_us``, how late the sleep woke after its target (the spin
    hides overshoots shorter than ``spin_s``). Both (n_ticks,) in us."""

    late_us: np.ndarray
    wake_overshoot_us: np.ndarray


def measure_timer(duration_s: float = JITTER_DURATION_S, period_s: float = JITTER_PERIOD_S,
                  spin_s: float = _STREAMER.spin_s) -> TimerSample:
    """Run a ``period_s`` grid for ``duration_s`` in the calling thread the way the streamer's
    ``RateLoop`` does on the wall clock (sleep to ``spin_s`` before each deadline, then spin).
    Always the host's wall clock, whatever clock the process installed: this measures the host."""
    wall = timing.WallClock()
    period_ns, spin_ns = int(round(period_s * 1e9)), int(round(spin_s * 1e9))
    n_ticks = max(1, int(round(duration_s / period_s)))
    late_ns = np.empty(n_ticks, dtype=np.int64)  # (n_ticks,)
    wake_ns = np.empty(n_ticks, dtype=np.int64)  # (n_ticks,)
    deadline = wall.monotonic_ns() + period_ns
    for i in range(n_ticks):
        target = deadline - spin_ns
        now = wall.monotonic_ns()
        if target > now:
            timing.wall_sleep_s((target - now) * 1e-9)
        now = wall.monotonic_ns()
        wake_ns[i] = max(now - target, 0)
        while now < deadline:
            now = wall.monotonic_ns()
        late_ns[i] = now - deadline
        deadline += (late_ns[i] // period_ns + 1) * period_ns  # skip missed ticks (no catch-up burst)
    return TimerSample(late_ns / 1e3, wake_ns / 1e3)


@dataclass
class HostProbe:
    """Everything :func:`check_host` reads from the machine; replace any field in tests.

    ``read_text(path)`` raises OSError when unreadable; ``load_avg()`` returns the 1/5/15-min
    load averages (OSError when unavailable); ``rtprio_limit()`` the (soft, hard) RLIMIT_RTPRIO.
    """

    cpus: Callable[[], set[int]] = _affinity
    load_avg: Callable[[], tuple[float, float, float]] = os.getloadavg
    read_text: Callable[[str], str] = _read_text
    sched_fifo: Callable[[], FifoProbeResult] = probe_sched_fifo
    rtprio_limit: Callable[[], tuple[int, int]] = _rtprio_limit
    timer: Callable[[], TimerSample] = measure_timer


def _check_cores(n_cores: int) -> HostCheck:
    need = f"need >= {CORES_FAIL_BELOW}, want >= {CORES_WARN_BELOW} for ~6 processes, 3 loops at 500 Hz"
    verdict = FAIL if n_cores < CORES_FAIL_BELOW else WARN if n_cores < CORES_WARN_BELOW else PASS
    return HostCheck("cpu_cores", verdict, f"{n_cores} available to this process ({need})")


def _check_load(probe: HostProbe, n_cores: int) -> HostCheck:
    try:
        load_1min = float(probe.load_avg()[0])
    except OSError as e:
        return HostCheck("load", NOTE, f"load average not readable ({e})")
    per_core = load_1min / max(n_cores, 1)
    verdict = FAIL if per_core >= LOAD_PER_CORE_FAIL else WARN if per_core >= LOAD_PER_CORE_WARN else PASS
    return HostCheck("load", verdict, f"1-min load {load_1min:.2f} on {n_cores} cores = {per_core:.2f}/core "
                                      f"(warn >= {LOAD_PER_CORE_WARN}, fail >= {LOAD_PER_CORE_FAIL})")


def _fmt_limit(v: int) -> str:
    import resource

    return "unlimited" if v == resource.RLIM_INFINITY else str(v)


def _check_fifo(probe: HostProbe) -> HostCheck:
    try:
        soft, hard = probe.rtprio_limit()
        limit = f"RLIMIT_RTPRIO {_fmt_limit(soft)}/{_fmt_limit(hard)} soft/hard"
    except (OSError, ImportError, AttributeError) as e:
        soft, limit = None, f"RLIMIT_RTPRIO not readable ({e})"
    res = probe.sched_fifo().outcomes
    granted = sorted(p for p, err in res.items() if err is None)
    top = max(res)
    if granted and granted[-1] >= top:
        how = " (above the rlimit: privileged, CAP_SYS_NICE)" if soft is not None and 0 <= soft < top else ""
        return HostCheck("sched_fifo", PASS, f"granted at priority {top}; {limit}{how}")
    if granted:
        return HostCheck("sched_fifo", WARN, f"granted at {granted[-1]}, refused at {top} (the streamer's): "
                                             f"{res[top]}; {limit}: raise rtprio to >= {top} or lower "
                                             "streamer.realtime_priority")
    low = min(res)
    return HostCheck("sched_fifo", FAIL, f"refused at priority {low}: {res[low]}; {limit}; the loops fall back "
                                         "to SCHED_OTHER (raise rtprio in limits.conf or grant CAP_SYS_NICE)")


def _check_clocksource(probe: HostProbe) -> HostCheck:
    try:
        src = probe.read_text(CLOCKSOURCE_PATH).strip()
    except OSError as e:
        return HostCheck("clocksource", WARN, f"not readable ({CLOCKSOURCE_PATH}: {e})")
    if src == "tsc":
        return HostCheck("clocksource", PASS, "tsc")
    return HostCheck("clocksource", WARN, f"{src or '(empty)'} (tsc expected: other sources make every clock "
                                          "read slower)")


def _check_governor(probe: HostProbe, cpus: set[int]) -> HostCheck:
    seen: dict[str, list[int]] = {}
    for cpu in sorted(cpus):
        try:
            gov = probe.read_text(GOVERNOR_PATH.format(cpu=cpu)).strip()
        except OSError:
            continue
        seen.setdefault(gov, []).append(cpu)
    if not seen:
        return HostCheck("cpu_governor", NOTE, "not readable (no cpufreq in /sys; common in VMs)")
    n_read = sum(len(v) for v in seen.values())
    summary = ", ".join(f"{g} on {len(c)}" for g, c in sorted(seen.items()))
    if set(seen) == {"performance"}:
        return HostCheck("cpu_governor", PASS, f"performance on {n_read} of {len(cpus)} cores")
    return HostCheck("cpu_governor", WARN, f"{summary} of {len(cpus)} cores (performance expected: frequency "
                                           "scaling adds wake-up latency)")


def _us(x_us: float) -> str:
    return f"{x_us:.1f}" if x_us < 10 else f"{x_us:.0f}"


def _check_jitter(probe: HostProbe) -> HostCheck:
    sample = probe.timer()
    late_us = np.asarray(sample.late_us, dtype=np.float64)  # (n_ticks,)
    wake_us = np.asarray(sample.wake_overshoot_us, dtype=np.float64)  # (n_ticks,)
    if late_us.size == 0:
        return HostCheck("timer_jitter", FAIL, "no ticks measured")
    p99_us = float(np.percentile(late_us, 99))
    verdict = FAIL if p99_us > JITTER_FAIL_US else WARN if p99_us > JITTER_WARN_US else PASS
    wake = f", sleep overshoot p99 {_us(float(np.percentile(wake_us, 99)))} us" if wake_us.size else ""
    return HostCheck("timer_jitter", verdict,
                     f"tick lateness p99 {_us(p99_us)} us, max {_us(float(late_us.max()))} us{wake} over "
                     f"{late_us.size} ticks of {JITTER_PERIOD_S * 1e3:.0f} ms (SCHED_OTHER; warn > "
                     f"{JITTER_WARN_US:.0f}, fail > {JITTER_FAIL_US:.0f} us)")


def check_host(probe: HostProbe | None = None) -> HostReport:
    """Run every check (about 0.25 s with the real probes: the timer measurement is 0.2 s)."""
    probe = probe or HostProbe()
    cpus = set(probe.cpus())
    return HostReport([
        _check_cores(len(cpus)),
        _check_load(probe, len(cpus)),
        _check_fifo(probe),
        _check_clocksource(probe),
        _check_governor(probe, cpus),
        _check_jitter(probe),
    ])


def format_report(report: HostReport) -> str:
    """One line per check, ``[verdict] name  detail``, then a summary line."""
    width = max((len(c.name) for c in report.checks), default=0)
    lines = [f"[{c.verdict}] {c.name:<{width}}  {c.detail}" for c in report.checks]
    n_warn = sum(c.verdict == WARN for c in report.checks)
    if report.ok:
        lines.append(f"host: ok for the realtime path ({n_warn} warning{'s' if n_warn != 1 else ''})")
    else:
        lines.append(f"host: NOT fit for the realtime path (failed: {', '.join(c.name for c in report.failed)})")
    return "\n".join(lines)


def realtime_host_warning(report: HostReport) -> str | None:
    """One line naming the failed checks (for ``agrt deploy`` to print), or None when ok."""
    if report.ok:
        return None
    parts = "; ".join(f"{c.name}: {c.detail}" for c in report.failed)
    return f"this host failed realtime checks ({parts}); see `agrt check --host`"
