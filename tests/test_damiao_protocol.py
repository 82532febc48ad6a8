"""Damiao MIT-mode protocol (drivers.damiao): bit layout, boundaries, known frames from facts §3.3."""

from __future__ import annotations

import math
import random

import pytest

from agrt.errors import DriverError
from drivers import damiao as dm

DM4340, DM4310 = dm.MOTOR_TYPES["DM4340"], dm.MOTOR_TYPES["DM4310"]


def test_special_frames_are_the_documented_bytes():
    assert dm.ENABLE.hex() == "fffffffffffffffc"
    assert dm.DISABLE.hex() == "fffffffffffffffd"
    assert dm.SET_ZERO.hex() == "fffffffffffffffe"
    assert dm.CLEAR_ERROR.hex() == "fffffffffffffffb"


def test_zero_command_packs_to_midscale_codes():
    frame = dm.pack_mit(dm.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0), DM4340)
    # p 0x7FFF | v 0x7FF | kp 0x000 | kd 0x000 | t 0x7FF
    assert frame.hex() == "7fff7ff0000007ff"
    back = dm.unpack_mit(frame, DM4340)
    assert back.p_rad == pytest.approx(-0.00019, abs=1e-6)  # facts: 0.0 decodes to -0.00019 rad


def test_each_field_lands_in_its_bits():
    mt = DM4310
    full = dm.pack_mit(dm.MitCommand(12.5, 30.0, 500.0, 5.0, 10.0), mt)
    assert full.hex() == "ffffffffffffffff"
    low = dm.pack_mit(dm.MitCommand(-12.5, -30.0, 0.0, 0.0, -10.0), mt)
    assert low.hex() == "0000000000000000"
    only_kp = dm.pack_mit(dm.MitCommand(-12.5, -30.0, 500.0, 0.0, -10.0), mt)
    assert only_kp.hex() == "0000000fff000000"  # kp = d3 low nibble + d4
    only_kd = dm.pack_mit(dm.MitCommand(-12.5, -30.0, 0.0, 5.0, -10.0), mt)
    assert only_kd.hex() == "0000000000fff000"  # kd = d5 + d6 high nibble
    only_v = dm.pack_mit(dm.MitCommand(-12.5, 30.0, 0.0, 0.0, -10.0), mt)
    assert only_v.hex() == "0000fff000000000"  # v = d2 + d3 high nibble
    only_t = dm.pack_mit(dm.MitCommand(-12.5, -30.0, 0.0, 0.0, 10.0), mt)
    assert only_t.hex() == "0000000000000fff"  # t = d6 low nibble + d7


def test_out_of_range_values_clamp_and_nonfinite_is_refused():
    big = dm.pack_mit(dm.MitCommand(99.0, 99.0, 9999.0, 99.0, 99.0), DM4340)
    assert big == bytes([0xFF] * 8)
    with pytest.raises(DriverError, match="non-finite"):
        dm.pack_mit(dm.MitCommand(math.nan, 0, 0, 0, 0), DM4340)


def test_encoding_truncates_as_the_firmware_does():
    q = dm.position_quantum_rad(DM4340)
    assert dm.float_to_uint(-12.5 + 0.999 * q, -12.5, 12.5, 16) == 0
    assert dm.float_to_uint(-12.5 + 1.001 * q, -12.5, 12.5, 16) == 1


def test_resolution_on_dm4340_matches_facts():
    span = lambda lo, hi, bits: (hi - lo) / ((1 << bits) - 1)  # noqa: E731
    assert span(-12.5, 12.5, 16) == pytest.approx(0.38e-3, abs=0.005e-3)
    assert span(-10, 10, 12) == pytest.approx(4.9e-3, abs=0.05e-3)
    assert span(-28, 28, 12) == pytest.approx(13.7e-3, abs=0.05e-3)
    assert span(*dm.KP_RANGE, 12) == pytest.approx(0.122, abs=0.001)
    assert span(*dm.KD_RANGE, 12) == pytest.approx(0.0012, abs=0.0001)


def _codes(frame: bytes) -> tuple[int, ...]:
    """Reference reading of the layout: one big-endian 64-bit word, fields 16/12/12/12/12 bits."""
    w = int.from_bytes(frame, "big")
    return w >> 48, (w >> 36) & 0xFFF, (w >> 24) & 0xFFF, (w >> 12) & 0xFFF, w & 0xFFF


def _centred(c: dm.MitCommand, mt: dm.MotorType) -> dm.MitCommand:
    """Decoded values moved to their bin centre: re-encoding by truncation must give the same codes."""
    h = lambda span, bits: 0.5 * span / ((1 << bits) - 1)  # noqa: E731
    return dm.MitCommand(c.p_rad + h(2 * mt.p_max_rad, 16), c.v_rad_s + h(2 * mt.v_max_rad_s, 12), c.kp + h(500, 12),
                         c.kd + h(5, 12), c.t_ff_nm + h(2 * mt.t_max_nm, 12))


@pytest.mark.parametrize("name", sorted(dm.MOTOR_TYPES))
def test_every_command_frame_decodes_per_layout_and_round_trips(name):
    mt, rng = dm.MOTOR_TYPES[name], random.Random(name)
    for _ in range(300):  # every 8-byte payload is a valid MIT frame
        frame = bytes(rng.randrange(256) for _ in range(8))
        p, v, kp, kd, t = _codes(frame)
        c = dm.unpack_mit(frame, mt)
        assert c.p_rad == dm.uint_to_float(p, -mt.p_max_rad, mt.p_max_rad, 16)
        assert (c.v_rad_s, c.kp) == (dm.uint_to_float(v, -mt.v_max_rad_s, mt.v_max_rad_s, 12),
                                     dm.uint_to_float(kp, 0, 500, 12))
        assert (c.kd, c.t_ff_nm) == (dm.uint_to_float(kd, 0, 5, 12), dm.uint_to_float(t, -mt.t_max_nm, mt.t_max_nm, 12))
        assert dm.pack_mit(_centred(c, mt), mt) == frame


@pytest.mark.parametrize("name", sorted(dm.MOTOR_TYPES))
def test_values_round_trip_within_one_quantum(name):
    mt, rng = dm.MOTOR_TYPES[name], random.Random(1)
    for _ in range(300):
        c = dm.MitCommand(rng.uniform(-mt.p_max_rad, mt.p_max_rad), rng.uniform(-mt.v_max_rad_s, mt.v_max_rad_s),
                          rng.uniform(0, 500), rng.uniform(0, 5), rng.uniform(-mt.t_max_nm, mt.t_max_nm))
        b = dm.unpack_mit(dm.pack_mit(c, mt), mt)
        assert 0 <= c.p_rad - b.p_rad <= 2 * mt.p_max_rad / 0xFFFF + 1e-12  # truncation: never above
        assert 0 <= c.v_rad_s - b.v_rad_s <= 2 * mt.v_max_rad_s / 0xFFF + 1e-12
        assert 0 <= c.kp - b.kp <= 500 / 0xFFF + 1e-12 and 0 <= c.kd - b.kd <= 5 / 0xFFF + 1e-12
        assert 0 <= c.t_ff_nm - b.t_ff_nm <= 2 * mt.t_max_nm / 0xFFF + 1e-12


def test_feedback_layout_from_facts():
    # d0 = status 1 | id 3; p = 0x8000 (d1:d2); v = 0x800 (d3 + d4 high nibble); t = 0xFFF; 41 / 47 degC
    frame = bytes([0x13, 0x80, 0x00, 0x80, 0x0F, 0xFF, 41, 47])
    fb = dm.unpack_feedback(frame, DM4340)
    assert (fb.motor_id, fb.status, fb.t_mos_c, fb.t_rotor_c) == (3, 1, 41, 47)
    assert fb.p_rad == pytest.approx(12.5 / 0xFFFF)  # one half-quantum above 0
    assert fb.v_rad_s == pytest.approx(10.0 / 0xFFF)
    assert fb.t_nm == pytest.approx(28.0)
    assert fb.status_text == "enabled (0x1)"
    assert dm.pack_feedback(fb, DM4340) == frame


def test_every_feedback_frame_round_trips_bit_exactly():
    rng = random.Random(7)
    for _ in range(500):
        frame = bytes(rng.randrange(256) for _ in range(8))
        fb = dm.unpack_feedback(frame, DM4310)
        assert (fb.status, fb.motor_id, fb.t_mos_c, fb.t_rotor_c) == (frame[0] >> 4, frame[0] & 0xF, frame[6], frame[7])
        centred = dm.feedback_bin_centre(fb, DM4310)
        assert dm.pack_feedback(centred, DM4310) == frame


def test_status_codes_have_readable_names():
    assert dm.status_name(0xA) == "over-current (0xA)"
    assert dm.status_name(0xD).startswith("communication lost")
    assert dm.status_name(0xB) == "MOSFET over-temperature (0xB)"
    assert dm.status_name(0x3) == "unknown status (0x3)"


def test_bad_inputs_say_what_is_allowed():
    with pytest.raises(DriverError, match="8 bytes, got 7"):
        dm.unpack_feedback(bytes(7), DM4340)
    with pytest.raises(DriverError, match="known: .*DM4340"):
        dm.motor_type("DM9999")


def test_nearest_code_command_removes_the_zero_velocity_bias():
    for mt, kd in ((DM4310, 1.5), (DM4340, 5.0)):
        plain = dm.unpack_mit(dm.pack_mit(dm.MitCommand(0.3, 0.0, 10.0, kd, 0.0), mt), mt)
        near = dm.unpack_mit(dm.pack_mit(dm.nearest_code_command(0.3, 0.0, 10.0, kd, 0.0, mt), mt), mt)
        t_lsb = 2 * mt.t_max_nm / 0xFFF
        bias_plain = plain.kd * plain.v_rad_s + plain.t_ff_nm
        bias_near = near.kd * near.v_rad_s + near.t_ff_nm
        assert abs(bias_plain) > t_lsb  # what plain truncation makes the motor push while holding
        assert abs(bias_near) <= 0.5 * t_lsb + 1e-9
        assert abs(near.p_rad - 0.3) <= 0.5 * dm.position_quantum_rad(mt) + 1e-12


def test_feedback_bin_centre_reads_rest_as_zero_velocity():
    frame = dm.pack_feedback(dm.Feedback(1, 1, 0.7, 0.0, 0.0, 30, 30), DM4340)
    raw = dm.unpack_feedback(frame, DM4340)
    centred = dm.feedback_bin_centre(raw, DM4340)
    assert raw.v_rad_s < 0 and centred.v_rad_s == 0.0
    assert abs(centred.p_rad - 0.7) <= 0.5 * dm.position_quantum_rad(DM4340) + 1e-12
