"""Setpoint-streamer benchmarks: chunk-boundary behaviour and servo-clock lateness.

    .venv/bin/python tools/bench_streamer.py                 # both, printed as tables
    .venv/bin/python tools/bench_streamer.py --delay 0.3 --no-clock --policy time

chunk_boundary_comparison: a 6-DoF arm follows a smooth reference path q_ref(s) in joint space.
Every chunk_period_s a "policy" observes the arm at t_obs and emits 20 waypoints at
t_obs + k * 0.1 s that continue the path from where it sees the arm (policy "state", like a
learned policy) or follow q_ref(t) regardless of the arm (policy "time"), plus a small
per-chunk offset and drift so consecutive chunks disagree. The chunk arrives
inference_delay_s later. RuckigTracker and the baseline LinearReplaceTracker each run this
closed loop with the same noise at 500 Hz in simulated time (no sleeping). Roll-back is the
commanded position moving backwards along the path (projection onto q_ref, arc length in rad).
"""

from __future__ import annotations

import argparse
import threading

import numpy as np

from agrt import timing
from agrt.streamer.baseline import LinearReplaceTracker
from agrt.streamer.clock import LatenessStats, drop_realtime, try_realtime
from agrt.streamer.plan import NS_PER_S, JointPlan
from agrt.streamer.tracker import RuckigTracker
from agrt.timing.rate import RateLoop

T0_NS = 1_700_000_000 * NS_PER_S  # simulated bus time of t = 0
AMP_RAD = np.array([0.0, 0.30, 0.25, 0.35, 0.20, 0.30])  # (6,) sinusoid amplitudes
FREQ = np.array([0.0, 1.1, 1.5, 0.9, 1.9, 1.3])  # (6,) rad per unit of s
PHASE = np.array([0.0, 0.3, 1.1, 2.0, 0.7, 1.6])
DOMINANT_RAD_PER_S = 0.4  # joint 0 moves monotonically: q0 = 0.4 * s


def reference_q(s: np.ndarray) -> np.ndarray:
    """Reference path q_ref(s): (M,) path parameter -> (M, 6) joint positions in rad."""
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))[:, None]
    q = AMP_RAD * np.sin(FREQ * s + PHASE)
    q[:, 0] = DOMINANT_RAD_PER_S * s[:, 0]
    return q


def path_s(t_s: np.ndarray, ramp_s: float = 1.0) -> np.ndarray:
    """Path parameter at time t: ds/dt ramps smoothly (smoothstep) from 0 to 1 over ramp_s."""
    t = np.maximum(np.asarray(t_s, dtype=np.float64), 0.0)
    x = np.minimum(t / ramp_s, 1.0)
    return np.where(t < ramp_s, ramp_s * (x**3 - 0.5 * x**4), 0.5 * ramp_s + (t - ramp_s))


def make_chunk(t_obs_s: float, s_obs: float, i: int, rng, n_wp: int, wp_dt_s: float,
               noise_rad: float) -> JointPlan:
    """The chunk a policy emits for an observation at t_obs: waypoints at t_obs + k * wp_dt_s
    (absolute), continuing the path from s_obs at the nominal rate, plus a per-chunk offset
    and drift (rad)."""
    t_s = t_obs_s + wp_dt_s * np.arange(n_wp)  # (K,)
    s_k = s_obs + path_s(t_s) - path_s(t_obs_s)  # (K,)
    offset = rng.normal(0.0, noise_rad, 6)
    drift = rng.normal(0.0, noise_rad, 6) / (n_wp * wp_dt_s)
    q = reference_q(s_k) + offset + drift * (t_s - t_obs_s)[:, None]  # (K, 6)
    return JointPlan(T0_NS + np.round(t_s * NS_PER_S).astype(np.int64), q, plan_id=i)


class PathProjector:
    """Nearest point on the reference path, tracked locally: arc length (rad, joint-space
    Euclidean, from s = -0.5) and distance to the path (rad)."""

    def __init__(self, s_max: float, ds: float = 2e-3, window: int = 600) -> None:
        self.s_grid = np.arange(-0.5, s_max + 0.5, ds)  # (M,)
        self.pts = reference_q(self.s_grid)  # (M, 6)
        seg = np.diff(self.pts, axis=0)  # (M-1, 6)
        self.seg, self.seg_len2 = seg, np.maximum((seg**2).sum(1), 1e-18)
        self.arc = np.concatenate([[0.0], np.cumsum(np.sqrt(self.seg_len2))])  # (M,)
        self.window, self._i = window, None

    def arc_at(self, s: float) -> float:
        return float(np.interp(s, self.s_grid, self.arc))

    def s_at_arc(self, arc: float) -> float:
        return float(np.interp(arc, self.arc, self.s_grid))

    def __call__(self, q: np.ndarray) -> tuple[float, float]:
        lo = 0 if self._i is None else max(0, self._i - self.window)
        hi = len(self.seg) if self._i is None else min(len(self.seg), self._i + self.window)
        d = q - self.pts[lo:hi]  # (W, 6)
        w = np.clip((d * self.seg[lo:hi]).sum(1) / self.seg_len2[lo:hi], 0.0, 1.0)
        dist2 = ((d - w[:, None] * self.seg[lo:hi]) ** 2).sum(1)
        j = int(np.argmin(dist2))
        self._i = lo + j
        return float(self.arc[lo + j] + w[j] * np.sqrt(self.seg_len2[lo + j])), float(
            np.sqrt(dist2[j]))


def rollback_stats(arc_rad: np.ndarray, thresh_rad: float = 1e-4) -> tuple[int, float]:
    """Episodes where the path position falls more than thresh below its running maximum."""
    back = np.maximum.accumulate(arc_rad) - arc_rad
    above = back > thresh_rad
    episodes = int(np.count_nonzero(above[1:] & ~above[:-1]) + above[0])
    return episodes, float(back.max(initial=0.0))


class _Policy:
    """Observes the commanded state robot_lag_s before t_obs (a perfect robot when 0) and
    emits a chunk; "state" continues from where it sees the arm, "time" from q_ref(t_obs)."""

    def __init__(self, cfg: dict, s_max: float) -> None:
        self.cfg, self.rng = cfg, np.random.default_rng(cfg["seed"])
        self.projector = PathProjector(s_max)

    def chunk(self, i: int, t_obs_s: float, q_seen: np.ndarray) -> JointPlan:
        c = self.cfg
        if c["policy"] == "state":
            s_obs = self.projector.s_at_arc(self.projector(q_seen)[0])
        else:
            s_obs = float(path_s(t_obs_s))
        return make_chunk(t_obs_s, s_obs, i, self.rng, c["n_wp"], c["wp_dt_s"], c["noise_rad"])


def _simulate(tracker, cfg: dict, ticks_ns: np.ndarray, s_max: float) -> dict:
    """Closed loop: observe every chunk_period_s, deliver inference_delay_s later, step."""
    policy, dt_ns = _Policy(cfg, s_max), int(ticks_ns[1] - ticks_ns[0])
    obs_every = int(round(cfg["chunk_period_s"] * NS_PER_S / dt_ns))
    delay_ticks = int(round(cfg["inference_delay_s"] * NS_PER_S / dt_ns))
    lag_ticks = int(round(cfg["robot_lag_s"] * NS_PER_S / dt_ns))
    tracker.reset(reference_q(path_s(0.0))[0])
    hist_q, out_q, out_ddq, pending, delivered = [], [], [], [], []
    for i, now in enumerate(ticks_ns):
        hist_q.append(tracker.state[0])  # (6,) the commanded state at `now`
        if i % obs_every == 0 and i + delay_ticks < len(ticks_ns) - cfg["tail_ticks"]:
            q_seen = hist_q[max(0, i - lag_ticks)]
            t_obs_s = (int(now) - T0_NS) / NS_PER_S
            pending.append((i + delay_ticks, policy.chunk(len(delivered) + len(pending),
                                                          t_obs_s, q_seen)))
        while pending and pending[0][0] <= i:
            chunk = pending.pop(0)[1]
            tracker.set_plan(chunk, int(now))
            delivered.append((i, chunk))
        q, _, ddq = tracker.step(int(now))
        out_q.append(q)
        out_ddq.append(ddq)
    return {"q": np.array(out_q), "ddq": np.array(out_ddq), "delivered": delivered}


def _chunk_error(sim: dict, ticks_ns: np.ndarray, dt_ns: int) -> np.ndarray:
    """|q_cmd - latest delivered chunk sampled at the setpoint's time|_inf per tick (N,)."""
    err = np.full(len(ticks_ns), np.nan)
    starts = [i for i, _ in sim["delivered"]] + [len(ticks_ns)]
    for (i0, chunk), i1 in zip(sim["delivered"], starts[1:]):
        for i in range(i0, i1):
            err[i] = np.abs(sim["q"][i] - chunk.sample(int(ticks_ns[i]) + dt_ns)).max()
    return err


def _metrics(sim, ticks_ns, mask, cfg, s_max, use_ddq) -> dict:
    dt_s = cfg["dt_s"]
    t_out_s = (ticks_ns - T0_NS) / NS_PER_S + dt_s
    arrivals_s = t_out_s[[i for i, _ in sim["delivered"]]] - dt_s
    q, ddq = sim["q"], sim["ddq"]
    jerk_fd = np.abs(np.diff(q, n=3, axis=0)).max(1) / dt_s**3  # (N-3,) centred at i+1.5
    t_fd = t_out_s[1:-2] + 0.5 * dt_s
    jerk_dd = np.abs(np.diff(ddq, axis=0)).max(1) / dt_s  # (N-1,) centred at i+0.5
    jerk, t_jerk = (jerk_dd, t_out_s[1:] - 0.5 * dt_s) if use_ddq else (jerk_fd, t_fd)
    t_lo, t_hi = t_out_s[mask][0], t_out_s[mask][-1]
    near = np.abs(t_jerk[:, None] - arrivals_s[None, :]).min(1) <= 0.05
    inwin = (t_jerk >= t_lo) & (t_jerk <= t_hi)
    proj = PathProjector(s_max)
    arc, dev = np.array([proj(qi) for qi in q[mask]]).T
    n_back, max_back = rollback_stats(arc)
    nominal_arc = proj.arc_at(float(path_s(t_hi))) - proj.arc_at(float(path_s(t_lo)))
    err = _chunk_error(sim, ticks_ns, int(round(dt_s * NS_PER_S)))[mask]
    err_ref = np.abs(q - reference_q(path_s(t_out_s))).max(1)[mask]
    return {
        "peak_jerk": float(jerk[inwin].max()),
        "peak_jerk_near_arrival": float(jerk[inwin & near].max()),
        "peak_jerk_between_arrivals": float(jerk[inwin & ~near].max()),
        "peak_jerk_fd3": float(jerk_fd[(t_fd >= t_lo) & (t_fd <= t_hi)].max()),
        "jerk_over_limit": float(jerk[inwin].max() / cfg["j_max"]),
        "peak_vel": float(np.abs(np.diff(q[mask], axis=0)).max() / dt_s),
        "peak_acc": float(np.abs(ddq[mask]).max()),
        "rollback_count": n_back,
        "rollback_max_rad": max_back,
        "progress_ratio": float((arc[-1] - arc[0]) / nominal_arc),
        "path_dev_max_rad": float(dev.max()),
        "chunk_err_rms_rad": float(np.sqrt(np.nanmean(err**2))),
        "chunk_err_max_rad": float(np.nanmax(err)),
        "ref_err_max_rad": float(err_ref.max()),
    }


def chunk_boundary_comparison(inference_delay_s: float = 0.15, chunk_period_s: float = 0.2,
                              duration_s: float = 6.0, noise_rad: float = 0.002,
                              policy: str = "state", robot_lag_s: float = 0.0,
                              rate_hz: float = 500.0, v_max: float = 2.0, a_max: float = 8.0,
                              j_max: float = 80.0, n_wp: int = 20, wp_dt_s: float = 0.1,
                              seed: int = 0, warmup_s: float = 1.0) -> dict:
    """Simulate both trackers in the same closed loop; return their metrics (rad, rad/s³).

    policy "state": each chunk continues the path from where the policy sees the arm at t_obs
    (what a learned policy does); "time": it follows q_ref(t) regardless of the arm."""
    if policy not in ("state", "time"):
        raise ValueError(f"policy must be 'state' or 'time', got {policy!r}")
    dt_s = 1.0 / rate_hz
    cfg = {"inference_delay_s": inference_delay_s, "chunk_period_s": chunk_period_s,
           "duration_s": duration_s, "noise_rad": noise_rad, "policy": policy,
           "robot_lag_s": robot_lag_s, "rate_hz": rate_hz, "dt_s": dt_s, "v_max": v_max,
           "a_max": a_max, "j_max": j_max, "n_wp": n_wp, "wp_dt_s": wp_dt_s, "seed": seed,
           "tail_ticks": int(0.5 * rate_hz)}
    n_ticks = int(round((duration_s + 0.5) * rate_hz))
    ticks_ns = T0_NS + np.arange(n_ticks, dtype=np.int64) * int(round(dt_s * NS_PER_S))
    t_out_s = (ticks_ns - T0_NS) / NS_PER_S + dt_s
    mask = (t_out_s >= max(warmup_s, inference_delay_s)) & (t_out_s <= duration_s)
    s_max = float(path_s(t_out_s[-1]) + 1.0)
    result = {"config": cfg}
    for name, cls in (("ruckig", RuckigTracker), ("baseline", LinearReplaceTracker)):
        tr = cls(6, dt_s, v_max, a_max, j_max, q_min=-3.0, q_max=3.0)
        sim = _simulate(tr, cfg, ticks_ns, s_max)
        result[name] = _metrics(sim, ticks_ns, mask, cfg, s_max, use_ddq=name == "ruckig")
        result[name]["errors"] = tr.error_count
        cfg["chunks"] = len(sim["delivered"])
    return result


def step_cost(dof: int = 7, n_steps: int = 5000) -> dict[str, float]:
    """Wall time per step() (µs) of both trackers while tracking a moving plan."""
    out = {}
    t_s = 0.1 * np.arange(1, n_steps // 50 + 11)
    q = np.stack([0.3 * np.sin(path_s(t_s) * (1 + 0.2 * j)) for j in range(dof)], 1)
    plan = JointPlan(T0_NS + np.round(t_s * NS_PER_S).astype(np.int64), q)
    for name, cls in (("ruckig", RuckigTracker), ("baseline", LinearReplaceTracker)):
        tr = cls(dof, 0.002, 2.0, 8.0, 80.0)
        tr.reset(np.zeros(dof))
        tr.set_plan(plan, T0_NS)
        cost = np.empty(n_steps)
        for i in range(n_steps):
            now = T0_NS + i * 2_000_000
            a = timing.perf_s()
            tr.step(now)
            cost[i] = (timing.perf_s() - a) * 1e9
        out[name] = {"median_us": float(np.median(cost) / 1e3),
                     "p99_us": float(np.percentile(cost, 99) / 1e3)}
    return out


def _measure_clock(rate_hz: float, duration_s: float, realtime: bool, res: dict) -> None:
    sched = try_realtime(50) if realtime else "SCHED_OTHER (not requested)"
    # The streamer's loop (RateLoop, its default spin_s) on the wall clock: this measures the host.
    clock, stats = RateLoop(rate_hz, clock=timing.WallClock()), LatenessStats(int(rate_hz * duration_s) + 10)
    try:
        for _ in range(int(rate_hz * duration_s)):
            before = clock.overruns
            clock.wait()
            stats.add(clock.last_late_ns, clock.overruns - before)
    finally:
        if realtime:
            drop_realtime()
    res.update(stats.summary(), scheduling=sched)


def clock_lateness(rate_hz: float = 500.0, duration_s: float = 3.0) -> dict:
    """RateLoop lateness on an idle machine, in a thread without and with try_realtime."""
    out = {}
    for label, rt in (("default", False), ("try_realtime", True)):
        res: dict = {}
        th = threading.Thread(target=_measure_clock, args=(rate_hz, duration_s, rt, res))
        th.start()
        th.join()
        out[label] = res
    return out


def _print_comparison(res: dict) -> None:
    c = res["config"]
    print(f"chunk boundaries: policy '{c['policy']}', delay {c['inference_delay_s']} s, a chunk "
          f"every {c['chunk_period_s']} s ({c['chunks']} chunks), noise {c['noise_rad']} rad, "
          f"robot lag {c['robot_lag_s']} s, {c['rate_hz']:.0f} Hz, limits v {c['v_max']} "
          f"a {c['a_max']} j {c['j_max']}")
    rows = [("peak jerk (rad/s^3)", "peak_jerk", "{:.1f}"),
            ("  within +-50 ms of arrivals", "peak_jerk_near_arrival", "{:.1f}"),
            ("  between arrivals", "peak_jerk_between_arrivals", "{:.1f}"),
            ("  (3rd difference of q)", "peak_jerk_fd3", "{:.1f}"),
            ("peak jerk / j_max", "jerk_over_limit", "{:.2f}"),
            ("peak |dq| (rad/s)", "peak_vel", "{:.3f}"),
            ("peak |ddq| (rad/s^2)", "peak_acc", "{:.2f}"),
            ("roll-back episodes", "rollback_count", "{:d}"),
            ("max roll-back (rad)", "rollback_max_rad", "{:.4f}"),
            ("progress along path / nominal", "progress_ratio", "{:.2f}"),
            ("max distance from path (rad)", "path_dev_max_rad", "{:.4f}"),
            ("error vs chunk at its time, rms", "chunk_err_rms_rad", "{:.4f}"),
            ("error vs chunk at its time, max", "chunk_err_max_rad", "{:.4f}"),
            ("error vs q_ref(t), max (rad)", "ref_err_max_rad", "{:.4f}"),
            ("ruckig errors", "errors", "{:d}")]
    print(f"| {'metric':31s} | {'RuckigTracker':>14s} | {'LinearReplace':>14s} |")
    print(f"|{'-' * 33}|{'-' * 16}|{'-' * 16}|")
    for label, key, fmt in rows:
        a, b = fmt.format(res["ruckig"][key]), fmt.format(res["baseline"][key])
        print(f"| {label:31s} | {a:>14s} | {b:>14s} |")


def _print_clock(res: dict, rate_hz: float, duration_s: float) -> None:
    print(f"\nRateLoop lateness, {rate_hz:.0f} Hz for {duration_s} s, idle (µs):")
    for label, r in res.items():
        print(f"  {label:13s} p50 {r['p50_us']:7.1f}  p99 {r['p99_us']:7.1f}  p99.9 "
              f"{r['p999_us']:7.1f}  max {r['max_us']:8.1f}  overruns {r['overruns']}"
              f"  [{r['scheduling']}]")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--delay", type=float, default=0.15, help="inference delay (s)")
    ap.add_argument("--chunk-period", type=float, default=0.2, help="s between observations")
    ap.add_argument("--noise", type=float, default=0.002, help="per-chunk noise (rad)")
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds")
    ap.add_argument("--policy", choices=("state", "time"), default="state",
                    help="chunks continue from the observed arm (state) or follow q_ref(t)")
    ap.add_argument("--robot-lag", type=float, default=0.0,
                    help="how far the observed state lags the command (s)")
    ap.add_argument("--no-clock", action="store_true", help="skip the clock measurement")
    ap.add_argument("--clock-rate", type=float, default=500.0)
    ap.add_argument("--clock-duration", type=float, default=3.0)
    args = ap.parse_args(argv)
    _print_comparison(chunk_boundary_comparison(args.delay, args.chunk_period, args.duration,
                                                args.noise, args.policy, args.robot_lag))
    cost = step_cost()
    print(f"\nstep() cost, 7 DoF: RuckigTracker median {cost['ruckig']['median_us']:.1f} µs "
          f"(p99 {cost['ruckig']['p99_us']:.1f}), LinearReplaceTracker median "
          f"{cost['baseline']['median_us']:.1f} µs (p99 {cost['baseline']['p99_us']:.1f})")
    if not args.no_clock:
        _print_clock(clock_lateness(args.clock_rate, args.clock_duration), args.clock_rate,
                     args.clock_duration)


if __name__ == "__main__":
    main()
