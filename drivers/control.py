"""Control requests and e-stop of the arm contract (DESIGN §5, docs/protocol.md).

``ControlMixin`` is part of :class:`drivers.base.DriverBase`: the ``control`` queryable's
queries are queued by the zenoh callback and answered by the control worker thread (hardware
calls such as ``hw_enable`` may block), ``handle_control`` maps a ControlRequest to a
ControlReply (also usable without zenoh), and the e-stop subscriber latches or releases.
State is touched only under ``self._lock``.
"""

from __future__ import annotations

import logging

import numpy as np

from agrt import timing
from agrt.bus.messages import ControlReply, ControlRequest, EStop
from agrt.errors import DecodeError
from drivers.servo import Command

log = logging.getLogger("drivers.base")  # one logger for the driver contract, whatever the module


class ControlMixin:
    """enable / disable / stop / clear_fault / shutdown, and the e-stop; see DriverBase."""

    # ------------------------------------------------------------------ callbacks
    def _on_estop(self, msg: EStop) -> None:
        with self._lock:
            if msg.engaged:
                self._estop_engaged[msg.source] = msg.reason
                if self._latched is None or self._latched[0] != "estop":
                    self._latch("estop", f"estop: {msg.reason} from {msg.source}")
            elif self._estop_engaged.pop(msg.source, None) is not None:
                self._event("estop_release", f"e-stop released by {msg.source}; clear_fault to resume")

    def _on_control_query(self, query) -> None:
        self._ctl_q.put(query)  # replied by the control worker: hardware calls may block

    # ------------------------------------------------------------------ control requests
    def _ctl_worker(self) -> None:
        while True:
            query = self._ctl_q.get()
            if query is None:
                return
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                with timing.current().exclusive():  # between simulation steps on simulated time
                    reply = self.handle_control(payload)
                query.reply(query.key_expr, reply)
            except Exception:  # a closed session or a handler bug: the caller times out
                log.exception("driver %s: control reply failed", self.arm)
            finally:
                del query  # dropping the query sends the final reply

    def handle_control(self, payload: bytes) -> bytes:
        """ControlRequest bytes -> ControlReply bytes (also usable without zenoh)."""
        try:
            req = ControlRequest.decode(payload)
        except DecodeError as e:
            return ControlReply(False, f"bad control request: {e}", self.mode).encode()
        handler = {"enable": self._ctl_enable, "disable": self._ctl_disable, "stop": self._ctl_stop,
                   "clear_fault": self._ctl_clear_fault, "shutdown": self._ctl_shutdown}[req.command]
        try:
            ok, text = handler()
        except Exception as e:
            ok, text = False, f"{req.command} failed: {type(e).__name__}: {e}"
        log.info("driver %s: control %s (%s) -> %s: %s", self.arm, req.command, req.reason, ok, text)
        with self._lock:
            self.on_event(f"control {req.command} ({req.reason}) -> {'ok' if ok else 'refused'}: {text}")
            return ControlReply(ok, text, self.mode).encode()

    def _new_session(self) -> None:
        """Enable/clear_fault start a new command session: the seq baseline resets."""
        self._last_rx_seq, self._pending, self._active, self._accepting = -1, None, None, True

    def _ctl_enable(self) -> tuple[bool, str]:
        with self._lock:
            if self._latched is not None:
                return False, f"cannot enable: {self._refusal()}"
            if self._enabled:
                self._new_session()
                return True, "already enabled; setpoint session reset"
            bad = self._limit_violation(self._meas[0], "measured position")
            if bad:
                return False, f"cannot enable: {bad}"
        self.hw_enable()
        with self._lock:
            q, _, _, grip = self._meas
            z = np.zeros(self.dof)
            self._gripper_cmd = grip
            self.cmd = Command(np.clip(q, self.q_min_rad, self.q_max_rad), z, z, grip, tick=self.loop.tick)
            self._ramp.cancel()
            self._new_session()
            self._enabled, self._motion = True, "idle"
        return True, "enabled; holding the current position"

    def _ctl_disable(self) -> tuple[bool, str]:
        with self._lock:
            if not self._enabled:
                return True, "already disabled"
            if self._moving():
                return False, f"arm is moving (mode {self.mode}); send stop and wait for holding"
            self._enabled = False
        self.hw_disable()
        return True, "disabled"

    def _ctl_stop(self) -> tuple[bool, str]:
        with self._lock:
            self._accepting = False
            self._wd_armed = False
            moving = self._moving()
            self._begin_stop("stop requested")
        return True, "stopping, then holding" if moving else "not moving; holding"

    def _ctl_clear_fault(self) -> tuple[bool, str]:
        with self._lock:
            if self._estop_engaged:
                srcs = ", ".join(f"{s} ({r})" for s, r in self._estop_engaged.items())
                return False, f"e-stop still engaged by {srcs}; release it first"
            if self._latched is None:
                return True, "no fault latched"
        self.hw_clear_fault()
        with self._lock:
            old, self._latched = self._latched, None
            self._new_session()
            if self._enabled:
                self._motion = "stopping" if self._ramp.active else "holding"
        return True, f"cleared {old[0]} ({old[1]})" if old else "no fault latched"

    def _ctl_shutdown(self) -> tuple[bool, str]:
        with self._lock:
            self._accepting = False
            self._begin_stop("shutdown requested")
        self._shutdown.set()
        return True, "shutting down once the arm is at rest"
