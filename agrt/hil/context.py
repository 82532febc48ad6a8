"""What every scenario needs: the client, the driver process, the driver's limits, the motion
settings and thresholds, and the steps scenarios share (prepare, stream, stop timing, return).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agrt.bus.messages import ArmState, DriverInfo
from agrt.timing import now_ns
from agrt.config.rig import BusConfig
from agrt.hil import motion
from agrt.hil.client import ArmClient, Sent
from agrt.hil.driverproc import DriverProcess
from agrt.hil.result import ScenarioResult

REST_MODES = ("idle", "holding")


@dataclass
class HilContext:
    client: ArmClient
    proc: DriverProcess | None  # None when attached to a running driver
    info: DriverInfo
    j_max_rad_s3: np.ndarray | None  # from the robot config (info carries no jerk limit)
    bus_cfg: BusConfig
    out_dir: Path
    amplitude_rad: float = 0.1
    speed_scale: float = 0.1
    rate_hz: float = 500.0  # setpoint rate (the rig's streamer rate)
    deadline_s: float = 0.05  # setpoint deadline after its t_ns (the rig's streamer deadline)
    timing_tol_s: float = 0.005  # scheduling slack on top of timing thresholds (non-RT hosts)
    rest_tol_rad_s: float = 0.01  # |dq| below this on every joint: at rest
    overrides: dict[str, float] = field(default_factory=dict)

    # ------------------------------------------------------------------ derived values
    @property
    def period_s(self) -> float:
        return 1.0 / self.info.native_rate_hz

    @property
    def expiry_s(self) -> float:
        """Longest a driver may keep using the last setpoint: its deadline or the watchdog."""
        return min(self.deadline_s, self.info.setpoint_timeout_s)

    def limit(self, name: str, default: float) -> float:
        return self.overrides.get(name, default)

    @property
    def stall_limit_s(self) -> float:
        """A gap between two setpoints the harness sent longer than this spoils a scenario."""
        return 0.5 * self.expiry_s

    def max_send_gap_s(self, t0_ns: int) -> float:
        """Longest gap inside any stream sent (or recorded) since ``t0_ns``; 0 if none."""
        gaps = [np.diff(x.t_ns).max() / 1e9 for x in list(self.client.sent_log) if len(x.t_ns) > 1 and x.t0_ns >= t0_ns]
        return float(max(gaps, default=0.0))

    def state_period_s(self) -> float:
        st = self.client.since(now_ns() - int(0.5e9))
        t = np.array([s.t_ns for _, s in st], dtype=np.int64)
        return float(np.median(np.diff(t))) / 1e9 if len(t) > 2 else self.period_s

    def states_in(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (M,), q_rad (M, n)) of the states measured in [t0, t1]."""
        rows = [(s.t_ns, s.q_rad) for _, s in self.client.since(t0_ns) if t0_ns <= s.t_ns <= t1_ns]
        if not rows:
            return np.zeros(0, dtype=np.int64), np.zeros((0, len(self.info.joint_names)))
        t, q = zip(*rows)
        return np.array(t, dtype=np.int64), np.array(q)

    # ------------------------------------------------------------------ shared steps
    def at_rest(self, st: ArmState, modes=REST_MODES) -> bool:
        return st.mode in modes and float(np.max(np.abs(st.dq_rad_s))) < self.rest_tol_rad_s

    def prepare(self, reason: str, timeout_s: float = 5.0) -> tuple[np.ndarray, ArmState]:
        """Enable (a new setpoint session) and wait for the arm at rest; (q_rad, that state)."""
        if self.proc is not None:
            self.proc.check_alive()
        self.client.enable(reason)
        _, st = self.client.wait_state(self.at_rest, timeout_s, "enabled arm at rest")
        return st.q_rad.copy(), st

    def move(self, q0: np.ndarray, delta: np.ndarray, *, back: bool) -> tuple[Sent, object]:
        """Stream a cosine move (out and back if ``back``) at ``speed_scale``; (sent, plan)."""
        T = motion.duration_s(delta, self.info.v_max_rad_s, self.info.a_max_rad_s2, self.speed_scale)
        plan = motion.out_and_back(q0, delta, T) if back else motion.cosine(q0, delta, T)
        total = (2 * T + 0.1 if back else T) + 0.1  # plus a short hold at the end
        return self.client.stream(plan, total, self.rate_hz, self.deadline_s), plan

    def stream_async(self, plan, duration_s: float, stop: threading.Event) -> tuple[threading.Thread, list]:
        """``client.stream`` in a thread; the returned list receives the Sent when it ends."""
        box: list[Sent] = []
        th = threading.Thread(target=lambda: box.append(
            self.client.stream(plan, duration_s, self.rate_hz, self.deadline_s, stop)), daemon=True)
        th.start()
        return th, box

    def stop_bound_s(self, dq_rad_s: np.ndarray) -> float:
        return motion.stop_bound_s(dq_rad_s, self.info.a_max_rad_s2, self.j_max_rad_s3)

    def time_stop(self, r: ScenarioResult, t_ref_ns: int, dq_at_ref: np.ndarray, detect: tuple[str, str, float],
                  rest_key: str, stop_modes=("stopping", "holding"),
                  rest_modes=("holding",)) -> tuple[ArmState, ArmState]:
        """Measure and check ``t_ref`` -> stop detected (first state in ``stop_modes``) and ->
        at rest (in ``rest_modes``, |dq| < rest_tol), both on the driver's state clock.
        ``detect`` = (metric name, threshold name, default threshold). Returns both states."""
        _, st_d = self.client.wait_state(lambda s: s.mode in stop_modes, 2.0, f"mode in {stop_modes}", t_ref_ns)
        bound = self.stop_bound_s(dq_at_ref)
        _, st_r = self.client.wait_state(lambda s: self.at_rest(s, rest_modes), 2.0 + 2 * bound,
                                         "arm at rest after the stop", t_ref_ns)
        detect_s, rest_s = (st_d.t_ns - t_ref_ns) / 1e9, (st_r.t_ns - t_ref_ns) / 1e9
        r.measure(stop_mode=st_d.mode, stop_bound_s=bound, faults_at_stop=st_d.faults[:3])
        metric, key, default = detect
        d_lim = self.limit(key, default)
        r.check(metric, detect_s, "<=", d_lim)
        rest_default = default + bound + self.period_s + self.timing_tol_s  # from the default: overrides stay separate
        r.check("rest_s", rest_s, "<=", self.limit(rest_key, rest_default))
        return st_d, st_r

    def return_to(self, q_target: np.ndarray, reason: str) -> None:
        """Back to ``q_target`` slowly (scenarios that stop mid-motion end off their start)."""
        q, _ = self.prepare(reason)
        delta = q_target - q
        if np.max(np.abs(delta)) > 1e-3:
            self.move(q, delta, back=False)
        self.client.control("stop", f"{reason}: done")
        self.client.wait_state(self.at_rest, 5.0, "arm at rest after the return")
