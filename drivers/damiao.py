"""Damiao motor CAN protocol in MIT mode, as the I2RT YAM uses it (facts/drivers.md §3.3).

Pure functions and small value classes, no I/O: frame builders for the special frames
(enable, disable, set zero, clear error), MIT command packing, feedback decoding, the
per-type value ranges and the status codes. Shared by :mod:`drivers.yam_arm` (the host
side) and :mod:`drivers.fakes.damiao_bus` (the simulated motors).

Wire facts: classic CAN, 11-bit ids, 8-byte payloads. A command to motor ``i`` goes to
``i + MIT_OFFSET``; the motor answers every frame with one feedback frame on
``i + FEEDBACK_OFFSET`` (i2rt's ``p16`` receive mode). Floats travel as unsigned fixed-point
integers over a per-type range: ``u = int((clamp(x) - lo) * (2**bits - 1) / (hi - lo))``
(truncation, so 0.0 rad encodes to 0x7FFF and decodes to -0.19 mrad), decoded as
``u * (hi - lo) / (2**bits - 1) + lo``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agrt.errors import DriverError

MIT_OFFSET = 0x000  # command id = motor id + this (POS_VEL +0x100, VEL +0x200; unused here)
FEEDBACK_OFFSET = 0x10  # feedback id = motor id + this
FRAME_LEN = 8

_SPECIAL = bytes([0xFF] * 7)
ENABLE = _SPECIAL + b"\xFC"
DISABLE = _SPECIAL + b"\xFD"
SET_ZERO = _SPECIAL + b"\xFE"  # saves the current position as zero
CLEAR_ERROR = _SPECIAL + b"\xFB"
SPECIAL_FRAMES = {ENABLE: "enable", DISABLE: "disable", SET_ZERO: "set_zero", CLEAR_ERROR: "clear_error"}

KP_RANGE = (0.0, 500.0)  # N*m/rad, every motor type
KD_RANGE = (0.0, 5.0)  # N*m*s/rad, every motor type


@dataclass(frozen=True)
class MotorType:
    """Encoding ranges of one motor type: position rad, velocity rad/s, torque N*m (symmetric)."""

    name: str
    p_max_rad: float
    v_max_rad_s: float
    t_max_nm: float


MOTOR_TYPES: dict[str, MotorType] = {m.name: m for m in (
    MotorType("DM4310", 12.5, 30.0, 10.0),
    MotorType("DM4340", 12.5, 10.0, 28.0),
    MotorType("DM6248", 12.5, 20.0, 120.0),
    MotorType("DM8009", 12.5, 45.0, 54.0),
    MotorType("DM3507", 12.5, 50.0, 5.0),
    MotorType("DM4310V", math.pi, 30.0, 10.0),
    MotorType("DMH6215", math.pi, 30.0, 10.0),
)}

# Status nibble of a feedback frame (d0 high nibble).
STATUS_DISABLED = 0x0
STATUS_ENABLED = 0x1
STATUS_TIMEOUT = 0xD
STATUS_NAMES: dict[int, str] = {
    0x0: "disabled", 0x1: "enabled", 0x8: "over-voltage", 0x9: "under-voltage", 0xA: "over-current",
    0xB: "MOSFET over-temperature", 0xC: "rotor over-temperature", 0xD: "communication lost (command timeout)",
    0xE: "overload",
}


def status_name(code: int) -> str:
    """Readable name of a status nibble, e.g. ``0xA`` -> ``'over-current (0xA)'``."""
    return f"{STATUS_NAMES.get(code, 'unknown status')} (0x{code:X})"


def motor_type(name: str) -> MotorType:
    """The table entry for ``name``; DriverError listing the known types otherwise."""
    mt = MOTOR_TYPES.get(name)
    if mt is None:
        raise DriverError(f"unknown Damiao motor type {name!r}; known: {sorted(MOTOR_TYPES)}")
    return mt


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Clamp ``x`` to [lo, hi] and quantize to ``bits`` unsigned bits by truncation (firmware rule)."""
    if not math.isfinite(x):
        raise DriverError(f"cannot encode non-finite value {x!r} for the Damiao bus (range [{lo}, {hi}])")
    x = min(max(x, lo), hi)
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """Inverse of :func:`float_to_uint` up to one quantum ``(hi - lo) / (2**bits - 1)``."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


@dataclass(frozen=True)
class MitCommand:
    """One MIT-mode command: tau = kp*(p - p_meas) + kd*(v - v_meas) + t_ff (motor frame)."""

    p_rad: float
    v_rad_s: float
    kp: float
    kd: float
    t_ff_nm: float


def pack_mit(cmd: MitCommand, mt: MotorType) -> bytes:
    """8-byte MIT command: p 16 bits, v 12, kp 12, kd 12, t_ff 12, big-endian bit order."""
    p = float_to_uint(cmd.p_rad, -mt.p_max_rad, mt.p_max_rad, 16)
    v = float_to_uint(cmd.v_rad_s, -mt.v_max_rad_s, mt.v_max_rad_s, 12)
    kp = float_to_uint(cmd.kp, *KP_RANGE, 12)
    kd = float_to_uint(cmd.kd, *KD_RANGE, 12)
    t = float_to_uint(cmd.t_ff_nm, -mt.t_max_nm, mt.t_max_nm, 12)
    return bytes([p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
                  kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF])


def unpack_mit(data: bytes, mt: MotorType) -> MitCommand:
    """Decode an MIT command frame (what the motor firmware does)."""
    _check_len(data, "MIT command")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(uint_to_float(p, -mt.p_max_rad, mt.p_max_rad, 16),
                      uint_to_float(v, -mt.v_max_rad_s, mt.v_max_rad_s, 12),
                      uint_to_float(kp, *KP_RANGE, 12), uint_to_float(kd, *KD_RANGE, 12),
                      uint_to_float(t, -mt.t_max_nm, mt.t_max_nm, 12))


@dataclass(frozen=True)
class Feedback:
    """One decoded feedback frame; position/velocity/torque at the output shaft."""

    motor_id: int  # low nibble of d0 (i2rt takes the id from the arbitration id instead)
    status: int  # high nibble of d0, see STATUS_NAMES
    p_rad: float
    v_rad_s: float
    t_nm: float
    t_mos_c: int  # MOSFET temperature, deg C
    t_rotor_c: int  # rotor temperature, deg C

    @property
    def status_text(self) -> str:
        return status_name(self.status)


def pack_feedback(fb: Feedback, mt: MotorType) -> bytes:
    """8-byte feedback frame (what the motor firmware sends)."""
    p = float_to_uint(fb.p_rad, -mt.p_max_rad, mt.p_max_rad, 16)
    v = float_to_uint(fb.v_rad_s, -mt.v_max_rad_s, mt.v_max_rad_s, 12)
    t = float_to_uint(fb.t_nm, -mt.t_max_nm, mt.t_max_nm, 12)
    return bytes([((fb.status & 0xF) << 4) | (fb.motor_id & 0xF), p >> 8, p & 0xFF, v >> 4,
                  ((v & 0xF) << 4) | (t >> 8), t & 0xFF, _byte(fb.t_mos_c), _byte(fb.t_rotor_c)])


def unpack_feedback(data: bytes, mt: MotorType) -> Feedback:
    """Decode a feedback frame: d0 status|id, p d1:d2, v d3:d4hi, t d4lo:d5, d6 MOS degC, d7 rotor degC."""
    _check_len(data, "feedback")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return Feedback(data[0] & 0xF, data[0] >> 4, uint_to_float(p, -mt.p_max_rad, mt.p_max_rad, 16),
                    uint_to_float(v, -mt.v_max_rad_s, mt.v_max_rad_s, 12),
                    uint_to_float(t, -mt.t_max_nm, mt.t_max_nm, 12), data[6], data[7])


def nearest_code_command(p_rad: float, v_rad_s: float, kp: float, kd: float, t_ff_nm: float,
                         mt: MotorType) -> MitCommand:
    """The command to pack so the motor decodes what the host meant as closely as 12/16 bits allow.

    Truncation biases every field by half a quantum on average, and zero velocity has no code
    (it decodes to -half a quantum): held with kd = 1.5 on a DM4310 that is a steady 11 mNm,
    about 1 mrad of sag at kp = 10. Here position and torque are nudged by half a quantum, so
    truncation rounds to the nearest code, and ``t_ff`` absorbs ``kd * (v_decoded - v)``.
    """
    def q(lo: float, hi: float, bits: int) -> float:
        return (hi - lo) / ((1 << bits) - 1)

    v_dec = uint_to_float(float_to_uint(v_rad_s, -mt.v_max_rad_s, mt.v_max_rad_s, 12),
                          -mt.v_max_rad_s, mt.v_max_rad_s, 12)
    kd_dec = uint_to_float(float_to_uint(kd, *KD_RANGE, 12), *KD_RANGE, 12)
    t_ff = t_ff_nm + kd * v_rad_s - kd_dec * v_dec  # what the motor adds = what the host meant
    return MitCommand(p_rad + 0.5 * q(-mt.p_max_rad, mt.p_max_rad, 16), v_rad_s, kp, kd,
                      t_ff + 0.5 * q(-mt.t_max_nm, mt.t_max_nm, 12))


def feedback_bin_centre(fb: Feedback, mt: MotorType) -> Feedback:
    """Shift p, v, t by half a quantum: the firmware truncates, so the true value lies in
    [decoded, decoded + quantum) and the centre is the unbiased reading. Zero velocity (code
    0x7FF) then reads exactly 0 instead of -half a quantum (-2.4 mrad/s on a DM4340)."""
    def centre(x: float, span: float, bits: int) -> float:
        c = x + 0.5 * span / ((1 << bits) - 1)
        return 0.0 if abs(c) < 1e-9 else c

    return Feedback(fb.motor_id, fb.status, centre(fb.p_rad, 2 * mt.p_max_rad, 16),
                    centre(fb.v_rad_s, 2 * mt.v_max_rad_s, 12), centre(fb.t_nm, 2 * mt.t_max_nm, 12),
                    fb.t_mos_c, fb.t_rotor_c)


def position_quantum_rad(mt: MotorType) -> float:
    """One position LSB (DM4340/DM4310: 0.38 mrad)."""
    return 2.0 * mt.p_max_rad / 0xFFFF


def _byte(x: int) -> int:
    return min(max(int(x), 0), 255)


def _check_len(data: bytes, what: str) -> None:
    if len(data) != FRAME_LEN:
        raise DriverError(f"Damiao {what} frame must be {FRAME_LEN} bytes, got {len(data)}: {bytes(data).hex()}")


@dataclass(frozen=True)
class ChainMotor:
    """One motor of a chain: CAN id, type name, default MIT gains (kp N*m/rad, kd N*m*s/rad)."""

    name: str
    can_id: int
    type_name: str
    kp: float
    kd: float


# The YAM chain (i2rt yam.yml, facts/drivers.md §3.1): six joints and the gripper motor on one bus.
YAM_CHAIN: tuple[ChainMotor, ...] = (
    ChainMotor("joint1", 0x01, "DM4340", 80.0, 5.0),
    ChainMotor("joint2", 0x02, "DM4340", 80.0, 5.0),
    ChainMotor("joint3", 0x03, "DM4340", 80.0, 5.0),
    ChainMotor("joint4", 0x04, "DM4310", 10.0, 1.5),
    ChainMotor("joint5", 0x05, "DM4310", 10.0, 1.5),
    ChainMotor("joint6", 0x06, "DM4310", 10.0, 1.5),
    ChainMotor("gripper", 0x07, "DM4310", 20.0, 0.5),
)
