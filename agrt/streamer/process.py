"""The setpoint streamer process (DESIGN §2, §6): jerk-limited tracking of the runtime's
joint plans, per-setpoint limit and collision checks, fail-closed stops, a precise clock.

It never shares an interpreter with perception. It stops every arm (decelerating within
limits, then holding) when: the runtime asks, the runtime disappears or goes silent, a driver
disappears, an e-stop is engaged, or a setpoint would violate a limit or collide.
"""

from __future__ import annotations

import logging
import threading
from collections import deque

import numpy as np

from agrt.bus.messages import ArmState, EStop, JointPlanMsg, Setpoint, StreamerCommand, StreamerStatus
from agrt import timing
from agrt.errors import AgrtError
from agrt.streamer.clock import LatenessStats, try_realtime
from agrt.timing import now_ns
from agrt.timing.rate import RateLoop
from agrt.streamer.plan import JointPlan
from agrt.streamer.tracker import RuckigTracker

log = logging.getLogger("agrt.streamer")
STATUS_EVERY_TICKS = 20
STOP_REASON_MAX = 1024  # chars of the stop reason in the status (the schema allows 4096)


BRAKE_MARGIN = 1.1  # on the braking travel
# Below this braking travel (rad, every joint) the per-setpoint check (padding 1 cm) covers the
# stop, and the extra fcl query (~0.14 ms) is skipped: it is most of a loaded 2 ms tick.
BRAKE_CHECK_MIN_RAD = 0.005
# The braking path, not only its end, must be free: with the end alone a Rizon 4 gripper
# braking across the 1 cm pour screen stopped inside it (end beyond the screen). Samples
# every BRAKE_PATH_STEP_RAD of the largest joint travel, at most BRAKE_PATH_SAMPLES; the end
# is checked every tick and one interior sample per tick in turn (the path moves ~dq dt a tick).
BRAKE_PATH_STEP_RAD = 0.02
BRAKE_PATH_SAMPLES = 8


def stopping_point(q_rad, dq_rad_s, a_max_rad_s2, j_max_rad_s3, q_min_rad, q_max_rad,
                   ddq_rad_s2=None) -> np.ndarray:
    """Where an arm at (q, dq, ddq) comes to rest when it brakes now (rad), conservatively: all
    joints decelerate together along the current joint-space direction, the slowest one at a_max
    (travel dq t_stop / 2), after the acceleration ramp-in a_max / j_max during which the current
    acceleration still adds ddq t_ramp / 2 of speed; the travel is scaled by BRAKE_MARGIN."""
    dq = np.asarray(dq_rad_s, float)
    t_ramp_s = float(np.max(np.asarray(a_max_rad_s2) / np.asarray(j_max_rad_s3)))
    if ddq_rad_s2 is not None:
        ddq = np.asarray(ddq_rad_s2, float)
        speeding_up = np.sign(ddq) == np.sign(dq)  # braking joints only help: not counted
        dq = dq + np.where(speeding_up, ddq, 0.0) * 0.5 * t_ramp_s
    t_stop_s = float(np.max(np.abs(dq) / a_max_rad_s2))
    travel = dq * (0.5 * t_stop_s + t_ramp_s) * BRAKE_MARGIN
    return np.clip(np.asarray(q_rad, float) + travel, q_min_rad, q_max_rad)


class Streamer:
    def __init__(self, rig, bus, kin: dict, scene, linger_s: float = 2.0, guard_scene=None):
        """``scene`` checks every setpoint; ``guard_scene`` (default: ``scene``) the braking paths,
        with ``streamer.brake_padding_m`` in a deployment."""
        self.rig, self.bus, self.kin, self.scene = rig, bus, kin, scene
        self.guard_scene = scene if guard_scene is None else guard_scene
        self.cfg = rig.streamer
        self.roles = list(kin)
        self.dt_s = 1.0 / self.cfg.rate_hz
        self.trackers = {r: RuckigTracker(k.config.dof, self.dt_s, k.config.v_max_rad_s, k.config.a_max_rad_s2,
                                          k.config.j_max_rad_s3, k.config.q_min_rad, k.config.q_max_rad)
                         for r, k in kin.items()}
        self.linger_ns = int(linger_s * 1e9)
        self.inbox: deque = deque(maxlen=64)
        self.q_meas: dict[str, np.ndarray] = {}
        self.drv_state: dict[str, ArmState] = {}
        self._drv_tracking = {r: False for r in self.roles}  # driver seen tracking this stream
        self.resync: dict[str, int] = {}  # role -> t_ns its driver was seen stopping by itself
        self.seq = {r: 0 for r in self.roles}
        self.stopped: str | None = None  # reason motion is stopped; plans ignored until resume
        self.faults: list[str] = []
        self.estop_engaged = False
        self.runtime_seen = False
        self.runtime_lost_ns: int | None = None
        self.shutdown = threading.Event()
        self.stats = LatenessStats()
        self.clock_desc = ""
        self.ticks = 0
        self.ignored_plans = 0
        self._pubs = {r: bus.publisher(bus.keys.setpoint(r), realtime=True) for r in self.roles}
        self._status_pub = bus.publisher(bus.keys.streamer_status)
        self._wire()

    # -- bus callbacks (zenoh threads): only enqueue ----------------------------------------
    def _wire(self) -> None:
        b, k = self.bus, self.bus.keys
        b.subscribe(k.streamer_plan, JointPlanMsg, lambda m: self.inbox.append(("plan", m)))
        b.subscribe(k.streamer_command, StreamerCommand, lambda m: self.inbox.append(("cmd", m)))
        b.subscribe(k.estop, EStop, lambda m: self.inbox.append(("estop", m)))
        # Driver states (500 + 250 Hz) are polled by the tick thread: decoded in zenoh callbacks,
        # they held the GIL ~750 times a second on threads that a loaded machine deschedules,
        # and the SCHED_FIFO tick waited for it (measured beside four CPU hogs: a 73 ms tick).
        self._state_polls = [b.subscribe_polled(k.state(r), ArmState) for r in self.roles]
        for r in self.roles:
            b.watch_alive(k.alive(r), lambda key, alive: None if alive else self.inbox.append(("lost", key)))
        b.watch_alive(k.runtime_alive, self._on_runtime_alive)
        b.alive_token(k.streamer_alive)

    def _poll_states(self) -> None:
        for poll in self._state_polls:
            for st in poll():
                self._on_state(st)

    def _on_state(self, st: ArmState) -> None:
        if st.arm not in self.trackers:
            return
        self.q_meas[st.arm], self.drv_state[st.arm] = st.q_rad, st
        if st.mode == "tracking":
            self._drv_tracking[st.arm] = True
        elif st.mode in ("stopping", "holding") and self._drv_tracking[st.arm]:
            self._drv_tracking[st.arm] = False  # it stopped on its own (stream expired, rejected)
            self.inbox.append(("driver_stopped", st))

    def _on_runtime_alive(self, key: str, alive: bool) -> None:
        if alive:
            self.runtime_seen = True
        elif self.runtime_seen:
            self.inbox.append(("runtime_lost", key))

    # -- tick thread ------------------------------------------------------------------------
    def _stop_all(self, reason: str, fault: bool = False) -> None:
        if fault and reason not in self.faults:
            self.faults.append(reason)
            log.error("streamer fault: %s", reason)
        if self.stopped is None:
            log.warning("stopping all arms: %s", reason)
            self.stopped = reason
        for t in self.trackers.values():
            t.stop(reason)

    def _handle(self, kind: str, m, t_ns: int) -> None:
        if kind == "plan":
            if self.stopped is not None or self.faults or self.resync:
                self.ignored_plans += 1
                return
            for r in self.roles:
                if r in m.arms:
                    try:
                        self.trackers[r].set_plan(JointPlan(m.t_ns, m.arm_q(r), m.arm_gripper(r), m.plan_id), t_ns)
                    except AgrtError as e:
                        self._stop_all(f"plan {m.plan_id} refused for {r}: {e}")
        elif kind == "cmd":
            if m.command == "stop":
                self._stop_all(m.reason or "stop requested")
            elif m.command == "resume" and not self.faults and not self.estop_engaged:
                self.stopped = None
            elif m.command == "shutdown":
                self._stop_all("shutdown requested")
                self.shutdown.set()
        elif kind == "estop":
            self.estop_engaged = m.engaged
            if m.engaged:
                self._stop_all(f"e-stop from {m.source}: {m.reason}", fault=True)
        elif kind == "lost":
            self._stop_all(f"driver {m.rsplit('/', 2)[-2]} disappeared", fault=True)
        elif kind == "driver_stopped":
            # Its command no longer follows ours: stop the others too, send it nothing until it
            # holds, then restart its stream where it is (_resync_arms).
            self.resync[m.arm] = t_ns
            self._stop_all(f"driver {m.arm} stopped tracking the stream ({m.faults[0] if m.faults else m.mode})")
        elif kind == "runtime_lost":
            self._stop_all("runtime disappeared (liveliness lost)")
            self.runtime_lost_ns = self.runtime_lost_ns or t_ns

    def _setpoints(self, t_ns: int) -> None:
        self._resync_arms()
        q = {}
        for r, tr in self.trackers.items():
            q[r] = tr.step(t_ns)
        if self.scene is not None:
            contacts = self.scene.check({r: v[0] for r, v in q.items()})
            if contacts:
                self._stop_all(f"collision predicted at the setpoint: {contacts[0].a} vs {contacts[0].b}", True)
            elif self.stopped is None:  # every tick: a fast arm's stopping point moves ~2 cm in 10 ms
                self._check_stopping_points(q)
        deadline = t_ns + int(self.cfg.setpoint_deadline_s * 1e9)
        for r, (qr, dq, ddq) in q.items():
            if r in self.resync:
                continue
            tr = self.trackers[r]
            self.seq[r] += 1
            # Stamped with the time the commanded state belongs to (one tick ahead, on the
            # tracker's exact grid), so q, dq, ddq and t_ns are mutually consistent.
            sp = Setpoint(r, self.seq[r], tr.t_cmd_ns, deadline, qr, dq, ddq, tr.gripper,
                          -1 if tr.plan_id is None else tr.plan_id)
            self._pubs[r].put(sp.encode())

    def _resync_arms(self) -> None:
        """Restart the stream of an arm whose driver stopped by itself, at the driver's commanded
        position, once that driver holds (a state newer than the stop) and our tracker is at rest."""
        for r, t_flag_ns in list(self.resync.items()):
            st, tr = self.drv_state.get(r), self.trackers[r]
            if st is None or st.t_ns <= t_flag_ns or st.mode != "holding" or tr.is_moving:
                continue
            tr.reset(st.q_cmd_rad if st.q_cmd_rad is not None else st.q_rad)
            del self.resync[r]
            log.warning("driver %s holds: stream restarted at its commanded position", r)

    def _check_stopping_points(self, q: dict) -> None:
        """Stop now if the arms could no longer stop short of a contact: the next setpoint alone
        sees the padding only 2 ms ahead, and a fast arm brakes over several cm (a Rizon 4
        swinging its shoulder at 1.3 rad/s went 5 cm past that check into the cup). The path
        checked is the stop the trackers would make (ruckig, joints not in a straight line:
        the end of a straight-line estimate missed a 1 cm screen the real stop ended in)."""
        path = self._braking_paths(q)
        if path is None:
            return
        at, travel = path
        if travel < BRAKE_CHECK_MIN_RAD:
            return
        n = min(BRAKE_PATH_SAMPLES, int(np.ceil(travel / BRAKE_PATH_STEP_RAD)))
        fractions = (1.0,) if n == 1 else (1.0, (1 + self.ticks % (n - 1)) / n)
        for f in fractions:
            contacts = self.guard_scene.check(at(f))
            if contacts:
                return self._stop_all(f"collision predicted before the arms could stop (braking now from the "
                                      f"setpoint, {f:.0%} of the way): {contacts[0].a} vs {contacts[0].b}", True)

    def _braking_paths(self, q: dict):
        """(f -> {role: q at fraction f of the longest stop}, largest joint travel in rad), or
        None when every arm is at rest. An arm whose stop ruckig cannot compute falls back to
        the straight line to its conservative stopping_point."""
        T, q_end = {}, {}
        for r, (qr, dq, ddq) in q.items():
            T[r] = self.trackers[r].braking_duration_s()
            if T[r] is None and np.any(np.abs(dq) > 1e-9):
                c = self.kin[r].config
                q_end[r] = stopping_point(qr, dq, c.a_max_rad_s2, c.j_max_rad_s3, c.q_min_rad, c.q_max_rad, ddq)
        T_max = max((t for t in T.values() if t is not None), default=0.0)
        if T_max == 0.0 and not q_end:
            return None

        def at(f: float) -> dict:
            out = {}
            for r, (qr, _, _) in q.items():
                if T[r] is not None:
                    out[r] = self.trackers[r].braking_at(f * T_max)
                else:
                    out[r] = qr + f * (q_end[r] - qr) if r in q_end else qr
            return out

        end = at(1.0)
        return at, max(float(np.max(np.abs(end[r] - q[r][0]))) for r in q)

    def _mode(self) -> str:
        modes = {t.mode for t in self.trackers.values()}
        if self.faults:
            return "fault"
        for m in ("stopping", "tracking"):
            if m in modes:
                return m
        return "holding"

    def _status(self, t_ns: int) -> None:
        n = max(t.dof for t in self.trackers.values())
        q = np.full((len(self.roles), n), np.nan)
        dq = np.full_like(q, np.nan)
        for i, r in enumerate(self.roles):
            s = self.trackers[r].state
            q[i, : len(s[0])], dq[i, : len(s[1])] = s[0], s[1]
        pid = self.trackers[self.roles[0]].plan_id
        msg = StreamerStatus(t_ns, self._mode(), self.roles, q, dq, -1 if pid is None else pid, 0,
                             self.faults[-5:], self.clock_desc, self.stats.summary(), self.ticks,
                             self.clock.overruns, self._stop_text()[:STOP_REASON_MAX])
        self._status_pub.put(msg.encode())

    def _stop_text(self) -> str:
        """Why plans do not run now: the stop since the last resume, or a driver resync."""
        if self.stopped is not None:
            return self.stopped
        if self.resync:
            return f"waiting for driver(s) {sorted(self.resync)} to hold before restarting their stream"
        return ""

    def wait_for_states(self, timeout_s: float) -> None:
        deadline_s = timing.monotonic_s() + timeout_s
        while timing.monotonic_s() < deadline_s and set(self.q_meas) != set(self.roles):
            timing.sleep_s(0.01)
            self._poll_states()
        missing = set(self.roles) - set(self.q_meas)
        if missing:
            raise AgrtError(f"streamer: no state from {sorted(missing)} within {timeout_s} s")
        for r in self.roles:  # the only time the measured state seeds the commanded state
            self.trackers[r].reset(self.q_meas[r])

    def run(self) -> None:
        if timing.current().simulated:  # no realtime scheduling: the clock waits for every participant
            self.clock_desc = timing.current().describe()
        elif self.cfg.realtime_priority:
            self.clock_desc = try_realtime(self.cfg.realtime_priority)
        else:
            self.clock_desc = "SCHED_OTHER"
        log.info("streamer clock: %s at %.0f Hz", self.clock_desc, self.cfg.rate_hz)
        self.clock = RateLoop(self.cfg.rate_hz, self.cfg.spin_s)
        self.clock.start(timing.monotonic_ns() + self.clock.period_ns)
        overruns = 0
        while True:
            self.clock.wait()
            self.stats.add(self.clock.last_late_ns, self.clock.overruns - overruns)
            overruns = self.clock.overruns
            t_ns = now_ns()
            self._poll_states()
            while self.inbox:
                kind, m = self.inbox.popleft()
                self._handle(kind, m, t_ns)
            if self.shutdown.is_set() and self.stopped is None:
                self._stop_all("shutdown (signal)")
            self._setpoints(t_ns)
            self.ticks += 1
            if self.ticks % STATUS_EVERY_TICKS == 0:
                self._status(t_ns)
            if self._should_exit(t_ns):
                self._status(t_ns)
                return

    def _should_exit(self, t_ns: int) -> bool:
        at_rest = not any(t.is_moving for t in self.trackers.values())
        if self.shutdown.is_set() and at_rest:
            return True
        return self.runtime_lost_ns is not None and at_rest and t_ns - self.runtime_lost_ns > self.linger_ns
