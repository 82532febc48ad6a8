"""The runtime's view of the other processes: drivers, streamer, camera (DESIGN §4-5).

Liveliness tokens catch dead processes in milliseconds; freshness of state messages catches
stuck ones. Either problem sets ``fatal`` with a reason, and the loop stops motion.
"""

from __future__ import annotations

import threading

import numpy as np

from agrt.bus.messages import ArmState, ControlReply, ControlRequest, DriverInfo, StreamerStatus
from agrt.bus.session import Bus
from agrt import timing
from agrt.timing import now_ns
from agrt.errors import BusError, DecodeError, DriverError
from agrt.perception.state_history import JointStateHistory

REST_RAD_S = 1e-4  # commanded joint speed below which an arm counts as at rest


class PeerWatch:
    """Tracks drivers (roles ``manip``/``neck``) and the streamer. Thread-safe."""

    def __init__(self, bus: Bus, roles: list[str], state_timeout_s: float, max_watchdog_trips: int = 0):
        self.bus = bus
        self.roles = roles
        self.state_timeout_ns = int(state_timeout_s * 1e9)
        self.states: dict[str, ArmState] = {}
        self.history = {r: JointStateHistory() for r in roles}
        self.streamer: StreamerStatus | None = None
        self.alive: dict[str, bool] = {}
        self._seen_alive: set[str] = set()
        self._lock = threading.Lock()
        self.fatal: str | None = None
        self.last_motion_ns = 0  # last streamer status with any commanded joint moving
        self._trips0: dict[str, int] | None = None  # driver watchdog trips when armed
        self.max_watchdog_trips = max_watchdog_trips
        for r in roles:
            bus.subscribe(bus.keys.state(r), ArmState, self._on_state)
            bus.watch_alive(bus.keys.alive(r), self._on_alive)
        bus.subscribe(bus.keys.streamer_status, StreamerStatus, self._on_streamer)
        bus.watch_alive(bus.keys.streamer_alive, self._on_alive)

    def _on_state(self, st: ArmState) -> None:
        if st.arm not in self.history:
            return
        with self._lock:
            self.states[st.arm] = st
        self.history[st.arm].append(st.t_ns, st.q_rad)

    def _on_streamer(self, st: StreamerStatus) -> None:
        if np.any(np.abs(np.nan_to_num(st.dq_cmd_rad_s)) > REST_RAD_S) or st.mode == "stopping":
            self.last_motion_ns = st.t_ns
        self.streamer = st

    def at_rest_since(self, t_ns: int) -> bool:
        """True when the streamer has commanded no motion of any arm since ``t_ns``."""
        return self.streamer is not None and self.last_motion_ns < t_ns

    def _on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 2)[-2]
        with self._lock:
            self.alive[name] = alive
            if alive:
                self._seen_alive.add(name)
            elif name in self._seen_alive and self.fatal is None:
                self.fatal = f"{name} process disappeared (liveliness token lost)"

    def _missing(self) -> list[str]:
        return [r for r in self.roles if r not in self.states] + ([] if self.streamer is not None else ["streamer"])

    def wait_ready(self, timeout_s: float) -> None:
        """Block until every driver and the streamer are alive and publishing."""
        deadline = timing.monotonic_s() + timeout_s
        while (missing := self._missing()) and timing.monotonic_s() < deadline:
            timing.sleep_s(0.02)
        if missing:
            self._not_ready(missing, timeout_s)

    async def wait_ready_async(self, timeout_s: float) -> None:
        """``wait_ready`` in the event loop (on its clock)."""
        deadline = timing.monotonic_s() + timeout_s
        while (missing := self._missing()) and timing.monotonic_s() < deadline:
            await timing.asleep(0.02)
        if missing:
            self._not_ready(missing, timeout_s)

    def _not_ready(self, missing: list[str], timeout_s: float) -> None:
        raise DriverError(f"no state from {missing} within {timeout_s:.1f} s; are the drivers/streamer running "
                          f"on bus rig '{self.bus.cfg.rig_id}' port {self.bus.cfg.base_port}?")

    def mark_armed(self) -> None:
        """From now on a driver watchdog trip (a setpoint stream that went silent or invalid
        while tracking) is a reason to stop: the arm holds, the episode must not wait."""
        self._trips0 = {r: self.states[r].watchdog_trips for r in self.roles}

    def check(self) -> str | None:
        """Reason to stop, or None: lost process, stale state, driver fault, e-stop, or a
        driver watchdog trip after arming."""
        if self.fatal:
            return self.fatal
        t = now_ns()
        for r in self.roles:
            st = self.states.get(r)
            if st is None:
                return f"{r}: no state received"
            if t - st.t_ns > self.state_timeout_ns:
                return f"{r}: state is {(t - st.t_ns) / 1e6:.0f} ms old (limit {self.state_timeout_ns / 1e6:.0f} ms)"
            if st.mode in ("fault", "estop"):
                return f"{r}: driver in {st.mode}: {'; '.join(st.faults) or 'no detail'}"
            if self._trips0 is not None and st.watchdog_trips - self._trips0[r] > self.max_watchdog_trips:
                return f"{r}: driver watchdog tripped {st.watchdog_trips - self._trips0[r]} times " \
                       f"(setpoints stopped or were refused; allowed {self.max_watchdog_trips}): " \
                       f"{'; '.join(st.faults) or 'no detail'}"
        if self.streamer is not None and self.streamer.mode == "fault":
            return f"streamer fault: {'; '.join(self.streamer.faults)}"
        return None

    def q_meas(self, role: str) -> np.ndarray:
        return self.states[role].q_rad.copy()

    def commanded(self, role: str) -> tuple[int, np.ndarray]:
        """(t_ns, q_cmd) of the streamer's commanded state, the start of any new plan."""
        st = self.streamer
        if st is None:
            raise DriverError("no streamer status yet")
        i = st.arms.index(role)
        n = len(self.states[role].q_rad)
        return st.t_ns, st.q_cmd_rad[i, :n].copy()


def driver_info(bus: Bus, role: str, timeout_s: float = 2.0) -> DriverInfo:
    try:
        return DriverInfo.decode(bus.query(bus.keys.info(role), timeout_s=timeout_s))
    except (BusError, DecodeError) as e:
        raise DriverError(f"driver '{role}': info query failed: {e}") from None


def driver_control(bus: Bus, role: str, command: str, reason: str = "", timeout_s: float = 2.0) -> ControlReply:
    try:
        rep = ControlReply.decode(bus.query(bus.keys.control(role), ControlRequest(command, reason).encode(),
                                            timeout_s=timeout_s))
    except (BusError, DecodeError) as e:
        raise DriverError(f"driver '{role}': control '{command}' failed: {e}") from None
    if not rep.ok:
        raise DriverError(f"driver '{role}' refused '{command}': {rep.message} (mode {rep.mode})")
    return rep
