"""One simulated Damiao motor in MIT mode: the firmware's protocol state and a PD-driven joint.

:class:`SimMotor` answers every frame addressed to it with one feedback frame (decoded and
encoded bit-exactly with :mod:`drivers.damiao`), applies MIT commands only while enabled,
disables itself with status 0xD when no command arrives for ``timeout_s`` (the firmware's
default 400 ms), and keeps injected errors until a clear-error frame. The joint is a rigid
inertia with viscous damping and optional hard stops, driven by
``tau = kp*(p_des - p) + kd*(v_des - v) + t_ff`` clipped to the type's torque range;
a disabled motor only feels its own damping. No gravity. Not thread-safe by itself:
:class:`drivers.fakes.damiao_bus.DamiaoBus` serialises calls.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers import damiao as dm

SUBSTEP_S = 0.0005  # physics step; damping is integrated implicitly, so this is stable


@dataclass(frozen=True)
class CommandRecord:
    """What the motor received: monotonic time s, decoded MIT command, whether it was applied."""

    t_s: float
    cmd: dm.MitCommand
    applied: bool


class SimMotor:
    """Protocol state + joint physics of one motor; ``t_s`` arguments are monotonic seconds."""

    def __init__(self, can_id: int, type_name: str, q0_rad: float = 0.0, *, inertia_kg_m2: float | None = None,
                 damping_nm_s_rad: float = 0.05, q_limits_rad: tuple[float, float] | None = None,
                 timeout_s: float = 0.4, t_s: float = 0.0):
        self.can_id, self.mt = can_id, dm.motor_type(type_name)
        # Rough reflected link inertias: a DM4340 shoulder joint carries more of the arm.
        self.inertia = inertia_kg_m2 or (0.03 if self.mt.t_max_nm > 20 else 0.004)
        self.damping, self.q_limits, self.timeout_s = damping_nm_s_rad, q_limits_rad, timeout_s
        self.p, self.v, self.tau = float(q0_rad), 0.0, 0.0
        self.enabled = False
        self.error: int | None = None  # latched status code (0x8..0xE) until clear_error
        self.cmd: dm.MitCommand | None = None
        self.t_mos_c, self.t_rotor_c = 30, 32
        self.silent = False  # a missing/unpowered motor: frames go unanswered
        self.records: list[CommandRecord] = []
        self.specials: list[tuple[float, str]] = []
        self._t_s = self._t_cmd_s = t_s

    # ------------------------------------------------------------------ protocol
    @property
    def status(self) -> int:
        if self.error is not None:
            return self.error
        return dm.STATUS_ENABLED if self.enabled else dm.STATUS_DISABLED

    def on_frame(self, data: bytes, t_s: float) -> bytes | None:
        """Handle one frame sent to this motor's command id; the feedback payload or None."""
        self.advance(t_s)
        if self.silent:
            return None
        name = dm.SPECIAL_FRAMES.get(bytes(data))
        if name is not None:
            self.specials.append((t_s, name))
            getattr(self, f"_on_{name}")(t_s)
        elif len(data) == dm.FRAME_LEN:
            cmd = dm.unpack_mit(bytes(data), self.mt)
            applied = self.enabled and self.error is None
            self.records.append(CommandRecord(t_s, cmd, applied))
            if applied:
                self.cmd, self._t_cmd_s = cmd, t_s
        else:
            return None  # the firmware drops malformed frames
        return self.feedback()

    def feedback(self) -> bytes:
        fb = dm.Feedback(self.can_id & 0xF, self.status, self.p, self.v, self.tau, self.t_mos_c, self.t_rotor_c)
        return dm.pack_feedback(fb, self.mt)

    def _on_enable(self, t_s: float) -> None:
        if self.error is None and not self.enabled:
            # The firmware starts from a zero command: limp until the host's first MIT frame.
            self.enabled, self.cmd, self._t_cmd_s = True, None, t_s

    def _on_disable(self, t_s: float) -> None:
        self.enabled, self.cmd = False, None

    def _on_set_zero(self, t_s: float) -> None:
        self.p = 0.0

    def _on_clear_error(self, t_s: float) -> None:
        self.error = None

    def inject_error(self, code: int) -> None:
        """Latch a firmware error (e.g. 0xA over-current): the motor disables itself."""
        self.error, self.enabled, self.cmd = code, False, None

    # ------------------------------------------------------------------ physics
    def advance(self, t_s: float) -> None:
        """Integrate the joint to ``t_s`` and apply the command timeout."""
        if self.enabled and t_s - self._t_cmd_s > self.timeout_s:
            t_trip = self._t_cmd_s + self.timeout_s
            self._integrate(t_trip)
            self.enabled, self.cmd, self.error = False, None, dm.STATUS_TIMEOUT
        self._integrate(t_s)

    def _integrate(self, t_s: float) -> None:
        while self._t_s < t_s:
            dt = min(SUBSTEP_S, t_s - self._t_s)
            self._step(dt)
            self._t_s += dt

    def _step(self, dt: float) -> None:
        c, J, b = self.cmd, self.inertia, self.damping
        kd, drive = (c.kd, c.kp * (c.p_rad - self.p) + c.kd * c.v_rad_s + c.t_ff_nm) if c else (0.0, 0.0)
        # Implicit in the velocity terms: v1 = (v + dt/J * drive) / (1 + dt/J * (kd + b)).
        v1 = (self.v + dt / J * drive) / (1.0 + dt / J * (kd + b))
        tau = drive - kd * v1
        t_max = self.mt.t_max_nm
        if abs(tau) > t_max:  # saturated: explicit step with the clipped torque
            tau = max(-t_max, min(t_max, tau))
            v1 = (self.v + dt / J * tau) / (1.0 + dt / J * b)
        self.tau = tau if c else 0.0
        self.p += v1 * dt
        self.v = v1
        if self.q_limits is not None:
            lo, hi = self.q_limits
            if not lo <= self.p <= hi:  # hard stop: inelastic
                self.p, self.v = min(max(self.p, lo), hi), 0.0
