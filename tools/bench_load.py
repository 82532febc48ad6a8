"""Streamer lateness and setpoint latency with real processes, idle and under runtime load.

Starts the two simulated arm drivers and the streamer (its own process, SCHED_FIFO where
permitted). This process plays the runtime: it subscribes to the setpoints (one-way latency)
and, in the loaded phase, runs the world-cloud builder on a 672x376 RGB-D frame and the
benchmark policy back to back in worker threads, the way the runtime does. The baseline is a
500 Hz asyncio timer inside this loaded process (the "just use asyncio" design).
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import yaml

from agrt import timing
from agrt.bus.messages import Setpoint, StreamerStatus
from agrt.bus.session import Bus
from agrt.timing import now_ns
from agrt.config import load_rig
from agrt.config.load import REPO_ROOT
from agrt.perception.world_cloud import CloudSpec, WorldCloudBuilder
from agrt.runtime.assemble import build_arms


def _pct(a):
    a = np.asarray(a, float)
    return "  ".join(f"{n} {np.percentile(a, p):8.1f} us" for n, p in (("p50", 50), ("p99", 99), ("p99.9", 99.9)))


def _rig_file(tmp: Path) -> Path:
    d = yaml.safe_load((REPO_ROOT / "configs/rigs/ur5_yam.yaml").read_text())
    d["bus"].update(rig_id="benchload", base_port=29500)
    p = tmp / "rig.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _spawn(args):
    return subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            cwd=REPO_ROOT)


def _load_worker(stop: threading.Event, rig, counts: dict) -> None:
    """Perception + benchmark policy, back to back, like the runtime's worker threads."""
    sys.path.insert(0, str(REPO_ROOT / "tools"))
    from build_benchmark_policy import build_benchmark_policy

    from agrt.policy.loader import load_policy

    tmp = Path(tempfile.mkdtemp())
    build_benchmark_policy(tmp / "bench.pt")
    policy = load_policy(tmp / "bench.pt", "cpu")
    kin = build_arms(rig)
    spec = CloudSpec(np.array([-0.2, -0.4, -0.01], np.float32), np.array([0.7, 0.5, 0.6], np.float32), 0.005, 8192, 200)
    b = WorldCloudBuilder(kin["neck"].fk, rig.perception.T_pflange_head.T(), rig.perception.T_head_cam.T(), spec)
    rng = np.random.default_rng(0)
    h, w = rig.camera.height_px, rig.camera.width_px
    depth = (0.45 + 0.1 * rng.random((h, w))).astype(np.float32)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    q = kin["neck"].config.q_home_rad
    while not stop.is_set():
        obs = b.build(now_ns(), rgb, depth, rig.camera.K(), q)
        policy.predict(obs.points)
        counts["iters"] += 1


async def _asyncio_timer(duration_s: float) -> list[float]:
    late = []
    period = 0.002
    t_next = timing.wall_monotonic_s() + period  # the event loop's own clock (time.monotonic)
    t_end = timing.wall_monotonic_s() + duration_s
    while timing.wall_monotonic_s() < t_end:
        await timing.asleep(max(0.0, t_next - timing.wall_monotonic_s()))  # asyncio.sleep (wall clock here)
        late.append((timing.wall_monotonic_s() - t_next) * 1e6)
        t_next += period
    return late


def receiver(rig_path: str, out_path: str, duration_s: float, arm: str = "manip") -> None:
    """A light process that only receives setpoints, like a driver: one-way latency samples.

    The generation time is ``deadline_ns - setpoint_deadline_s`` (the streamer sets the
    deadline from the tick's clock reading; ``t_ns`` is the state time one tick ahead)."""
    rig = load_rig(rig_path)
    d_ns = int(rig.streamer.setpoint_deadline_s * 1e9)
    lat: list[float] = []
    with Bus(rig.bus, "tool") as bus:
        bus.subscribe(bus.keys.setpoint(arm), Setpoint, lambda m: lat.append(now_ns() - (m.deadline_ns - d_ns)))
        timing.wall_sleep_s(duration_s)
    np.save(out_path, np.asarray(lat, float) / 1e3)


def _receive(rig_path: Path, out: Path, duration_s: float, arm: str = "manip"):
    code = (f"import sys; sys.path.insert(0, {str(REPO_ROOT / 'tools')!r}); import bench_load; "
            f"bench_load.receiver({str(rig_path)!r}, {str(out)!r}, {duration_s}, {arm!r})")
    return subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT)


def bench_streamer_under_load(load_s: float = 20.0) -> None:
    tmp = Path(tempfile.mkdtemp())
    rig_path = _rig_file(tmp)
    rig = load_rig(rig_path)
    procs = [_spawn(["drivers.sim_arm", "--rig", str(rig_path), "--arm", a]) for a in ("manip", "neck")]
    procs.append(_spawn(["agrt.streamer", "--rig", str(rig_path)]))
    status: list[StreamerStatus] = []
    try:
        with Bus(rig.bus, "runtime") as bus:
            bus.subscribe(bus.keys.streamer_status, StreamerStatus, status.append)
            deadline = timing.wall_monotonic_s() + 30
            while not status and timing.wall_monotonic_s() < deadline:
                timing.wall_sleep_s(0.1)
            if not status:
                print("  streamer did not start; skipping")
                return
            # Baseline: this process puts the same message at 500 Hz to a receiver process.
            rx = _receive(rig_path, tmp / "raw.npy", 6.0, arm="bench")
            timing.wall_sleep_s(1.0)
            pub = bus.publisher(bus.keys.setpoint("bench"), realtime=True)
            z = np.zeros(6)
            for i in range(2000):
                t = now_ns()
                pub.put(Setpoint("bench", i + 1, t, t + int(rig.streamer.setpoint_deadline_s * 1e9), z, z, z, None,
                                 0).encode())
                timing.wall_sleep_s(0.002)
            rx.wait(30)
            raw_lat = np.load(tmp / "raw.npy")
            rx = _receive(rig_path, tmp / "idle.npy", 8.0)
            timing.wall_sleep_s(20.5)  # a full 10 000-tick window of idle ticks
            idle = status[-1]
            rx.wait(30)
            idle_lat = np.load(tmp / "idle.npy")
            stop, counts = threading.Event(), {"iters": 0}
            th = threading.Thread(target=_load_worker, args=(stop, rig, counts), daemon=True)
            th.start()
            timing.wall_sleep_s(6.0)  # policy build + load
            rx = _receive(rig_path, tmp / "loaded.npy", min(load_s, 10.0))
            base = asyncio.run(_asyncio_timer(load_s))
            loaded = status[-1]
            rx.wait(30)
            lat_us = list(np.load(tmp / "loaded.npy"))
            stop.set()
            th.join(30)
        s_i, s_l = idle.lateness_us, loaded.lateness_us
        print(f"  streamer clock: {idle.clock}")
        print(f"  streamer lateness idle      p50 {s_i['p50_us']:8.1f} us  p99 {s_i['p99_us']:8.1f} us  p99.9 "
              f"{s_i['p999_us']:8.1f} us  max {s_i['max_us']:8.1f} us")
        print(f"  streamer lateness loaded    p50 {s_l['p50_us']:8.1f} us  p99 {s_l['p99_us']:8.1f} us  p99.9 "
              f"{s_l['p999_us']:8.1f} us  max {s_l['max_us']:8.1f} us  ({counts['iters']} perception+policy "
              f"iterations in the load window)")
        print(f"  asyncio 500 Hz timer in the loaded process (baseline): {_pct(base)}")
        print(f"  -> loaded streamer p99 / asyncio p99 = {s_l['p99_us'] / max(np.percentile(base, 99), 1e-9):.4f}")
        print(f"  raw zenoh put -> receiver process (baseline), idle:         {_pct(raw_lat)}")
        print(f"  setpoint one-way latency streamer -> receiver process, idle: {_pct(idle_lat)}"
              f"  (p99 ratio to baseline {np.percentile(idle_lat, 99) / np.percentile(raw_lat, 99):.2f})")
        print(f"  setpoint one-way latency, runtime load running:            {_pct(lat_us)}")
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
