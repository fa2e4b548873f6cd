"""MIT joint codec against an independent byte-wise reference (the firmware's packing,
exact rational quantisation), round trips, clamping, NaN/inf rejection, special frames."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from drivers.codec import (
    CLAMP_KD,
    CLAMP_KP,
    CLAMP_P,
    CLAMP_T,
    CLAMP_V,
    FrameError,
    JointCodec,
    NonFiniteTargetError,
    Ranges,
    SpecialCommand,
    decode_special,
    reply_motor_id,
    special_frame,
)
from titan_daemon.config import ActuatorConfig

# ----------------------------------------------------------------- reference


def ref_quantise(x: float, lo: float, hi: float, bits: int) -> tuple[int, Fraction]:
    """Exact: clamp, scale with rationals, round half up. Returns (raw, exact scaled)."""
    xf = min(max(Fraction(x), Fraction(lo)), Fraction(hi))
    exact = (xf - Fraction(lo)) * ((1 << bits) - 1) / (Fraction(hi) - Fraction(lo))
    return math.floor(exact + Fraction(1, 2)), exact


def ref_pack_cmd(p: int, v: int, kp: int, kd: int, t: int) -> bytes:
    """The firmware's pack_cmd, byte by byte."""
    return bytes(
        [
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp >> 8),
            kp & 0xFF,
            kd >> 4,
            ((kd & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        ]
    )


def ref_unpack_cmd(d: bytes) -> tuple[int, int, int, int, int]:
    return (
        (d[0] << 8) | d[1],
        (d[2] << 4) | (d[3] >> 4),
        ((d[3] & 0xF) << 8) | d[4],
        (d[5] << 4) | (d[6] >> 4),
        ((d[6] & 0xF) << 8) | d[7],
    )


def ref_pack_reply(mid: int, p: int, v: int, t: int) -> bytes:
    return bytes([mid, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF])


def ref_unpack_reply(d: bytes) -> tuple[int, int, int, int]:
    return d[0], (d[1] << 8) | d[2], (d[3] << 4) | (d[4] >> 4), ((d[4] & 0xF) << 8) | d[5]


def ref_value(raw: int, lo: float, hi: float, bits: int) -> float:
    return float(Fraction(raw) * (Fraction(hi) - Fraction(lo)) / ((1 << bits) - 1) + Fraction(lo))


FIELDS = (("p", 16), ("v", 12), ("kp", 12), ("kd", 12), ("t", 12))


def bounds(r: Ranges) -> dict[str, tuple[float, float]]:
    return {
        "p": (r.p_min_rad, r.p_max_rad),
        "v": (r.v_min_radps, r.v_max_radps),
        "kp": (r.kp_min, r.kp_max),
        "kd": (r.kd_min, r.kd_max),
        "t": (r.t_min_nm, r.t_max_nm),
    }


def assert_raw_matches(ours: int, x: float, lo: float, hi: float, bits: int) -> None:
    ref, exact = ref_quantise(x, lo, hi, bits)
    frac = exact - math.floor(exact)
    if ours != ref:
        # Float and exact arithmetic may only disagree right at a rounding boundary.
        assert abs(ours - ref) == 1 and abs(frac - Fraction(1, 2)) < Fraction(1, 10**6), (
            ours,
            ref,
            float(exact),
        )


@st.composite
def ranges(draw) -> Ranges:
    def pair(lo_min: float, span_max: float) -> tuple[float, float]:
        lo = draw(st.floats(lo_min, 0.0, allow_nan=False))
        span = draw(st.floats(0.5, span_max, allow_nan=False))
        return lo, lo + span

    p, v, kp, kd, t = pair(-50, 100), pair(-100, 200), pair(0, 1000), pair(0, 50), pair(-100, 200)
    kp = (0.0, kp[1] - kp[0])
    kd = (0.0, kd[1] - kd[0])
    return Ranges(*p, *v, *kp, *kd, *t)


finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)

# ----------------------------------------------------------------- tests


@settings(max_examples=400, deadline=None)
@given(ranges(), finite, finite, finite, finite, finite, st.integers(1, 255))
def test_command_bytes_match_the_firmware_packing(r, p, v, kp, kd, t, mid):
    codec = JointCodec(mid, r)
    data, mask = codec.encode_command(p, v, kp, kd, t)
    raws = ref_unpack_cmd(data)
    b = bounds(r)
    for (name, bits), x, raw in zip(FIELDS, (p, v, kp, kd, t), raws, strict=True):
        assert_raw_matches(raw, x, *b[name], bits)
    assert ref_pack_cmd(*raws) == data
    # The clamp mask names exactly the fields that were outside their range.
    expect = 0
    for bit, (name, _), x in zip(
        (CLAMP_P, CLAMP_V, CLAMP_KP, CLAMP_KD, CLAMP_T), FIELDS, (p, v, kp, kd, t), strict=True
    ):
        lo, hi = b[name]
        if x < lo or x > hi:
            expect |= bit
    assert mask == expect


@settings(max_examples=400, deadline=None)
@given(ranges(), st.data(), st.integers(1, 255))
def test_command_round_trip_within_half_a_step(r, data, mid):
    b = bounds(r)
    vals = [data.draw(st.floats(*b[name], allow_nan=False)) for name, _ in FIELDS]
    codec = JointCodec(mid, r)
    raw, mask = codec.encode_command(*vals)
    assert mask == 0
    back = codec.decode_command(raw)
    for (name, bits), x, y in zip(FIELDS, vals, back, strict=True):
        lo, hi = b[name]
        step = (hi - lo) / ((1 << bits) - 1)
        assert abs(x - y) <= 0.5 * step * (1 + 1e-9) + 1e-12
    # decode_command agrees with the reference dequantisation of the unpacked bytes.
    for (name, bits), r_raw, y in zip(FIELDS, ref_unpack_cmd(raw), back, strict=True):
        assert y == pytest.approx(ref_value(r_raw, *b[name], bits), rel=1e-12, abs=1e-12)


@settings(max_examples=400, deadline=None)
@given(ranges(), finite, finite, finite, st.integers(0, 255))
def test_reply_bytes_match_the_firmware_packing(r, p, v, t, mid):
    codec = JointCodec(mid, r)
    data = codec.encode_reply(p, v, t)
    m, rp, rv, rt = ref_unpack_reply(data)
    assert m == mid == reply_motor_id(data)
    b = bounds(r)
    assert_raw_matches(rp, p, *b["p"], 16)
    assert_raw_matches(rv, v, *b["v"], 12)
    assert_raw_matches(rt, t, *b["t"], 12)
    assert ref_pack_reply(m, rp, rv, rt) == data
    rep = codec.decode_reply(data)
    assert rep.motor_id == mid
    assert rep.position_rad == pytest.approx(ref_value(rp, *b["p"], 16), rel=1e-12, abs=1e-12)
    assert rep.velocity_radps == pytest.approx(ref_value(rv, *b["v"], 12), rel=1e-12, abs=1e-12)
    assert rep.torque_nm == pytest.approx(ref_value(rt, *b["t"], 12), rel=1e-12, abs=1e-12)
    assert codec.decode_reply_values(data) == rep[1:]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(5))
def test_non_finite_command_values_are_rejected(bad, field):
    vals = [0.0, 0.0, 1.0, 0.1, 0.0]
    vals[field] = bad
    with pytest.raises(NonFiniteTargetError):
        JointCodec(1).encode_command(*vals)
    with pytest.raises(NonFiniteTargetError):
        JointCodec(1).encode_reply(bad, 0.0, 0.0)


def test_huge_finite_values_are_clamped_not_rejected():
    # The fast NaN test (sum - sum) overflows for these; the slow path must accept them.
    data, mask = JointCodec(1).encode_command(1e308, 1e308, 1e308, 1e308, -1e308)
    assert mask == CLAMP_P | CLAMP_V | CLAMP_KP | CLAMP_KD | CLAMP_T
    assert ref_unpack_cmd(data) == (0xFFFF, 0xFFF, 0xFFF, 0xFFF, 0)


def test_range_ends_map_to_raw_ends():
    r = Ranges()
    c = JointCodec(7, r)
    lo, _ = c.encode_command(r.p_min_rad, r.v_min_radps, r.kp_min, r.kd_min, r.t_min_nm)
    hi, _ = c.encode_command(r.p_max_rad, r.v_max_radps, r.kp_max, r.kd_max, r.t_max_nm)
    assert lo == bytes(8)
    assert ref_unpack_cmd(hi) == (0xFFFF, 0xFFF, 0xFFF, 0xFFF, 0xFFF)
    back = c.decode_command(hi)
    assert back == (r.p_max_rad, r.v_max_radps, r.kp_max, r.kd_max, r.t_max_nm)


def test_damping_command_has_zero_kp_and_the_requested_kd():
    c = JointCodec(3)
    cmd = c.decode_command(c.damping_command(2.0))
    assert cmd.kp == 0.0
    assert cmd.kd == pytest.approx(2.0, abs=Ranges().step("kd") / 2)
    assert abs(cmd.velocity_radps) <= Ranges().step("v") / 2
    assert abs(cmd.torque_nm) <= Ranges().step("t") / 2


def test_quantise_and_dequantise_agree_with_the_frame_codec():
    c = JointCodec(2, Ranges(p_min_rad=-4.0, p_max_rad=6.0))
    data, _ = c.encode_command(1.2345, 0, 0, 0, 0)
    raw = c.quantise("p", 1.2345)
    assert ref_unpack_cmd(data)[0] == raw
    assert c.decode_command(data).position_rad == c.dequantise("p", raw)
    assert Ranges().step("p") == pytest.approx(25.0 / 65535)


@pytest.mark.parametrize("cmd", list(SpecialCommand))
def test_special_frames(cmd):
    data = special_frame(cmd)
    assert data == b"\xff" * 7 + bytes([int(cmd)])
    assert decode_special(data) is cmd


@pytest.mark.parametrize(
    "data",
    [
        b"\xff" * 8,  # FF in the last byte is a (clamped) command, not special
        b"\xff" * 7 + b"\xfb",
        b"\xff" * 6 + b"\xfe\xfc",
        b"\xff" * 7,  # too short
        JointCodec(1).encode_command(0.0, 0.0, 0.0, 0.0, 0.0)[0],
    ],
)
def test_ordinary_frames_are_not_special(data):
    assert decode_special(data) is None


def test_wrong_lengths_raise_frame_error():
    c = JointCodec(1)
    with pytest.raises(FrameError):
        c.decode_reply(bytes(5))
    with pytest.raises(FrameError):
        c.decode_command(bytes(7))


def test_bad_ranges_and_ids_are_refused():
    with pytest.raises(ValueError, match="p_min_rad"):
        Ranges(p_min_rad=1.0, p_max_rad=1.0)
    with pytest.raises(ValueError, match="finite"):
        Ranges(t_max_nm=math.inf)
    with pytest.raises(ValueError, match=r"0\.\.255"):
        JointCodec(256)


def test_ranges_from_config_copies_every_field():
    a = ActuatorConfig(
        p_min_rad=-1.0,
        p_max_rad=2.0,
        v_min_radps=-3.0,
        v_max_radps=4.0,
        kp_min=0.5,
        kp_max=6.0,
        kd_min=0.1,
        kd_max=7.0,
        t_min_nm=-8.0,
        t_max_nm=9.0,
    )
    r = Ranges.from_config(a)
    assert [getattr(r, f) for f in r.__slots__] == [getattr(a, f) for f in r.__slots__]


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False))
def test_clamped_values_decode_to_the_range_ends(p, t):
    r = Ranges()
    assume(not (r.p_min_rad <= p <= r.p_max_rad))
    c = JointCodec(1, r)
    data, mask = c.encode_command(p, 0.0, 0.0, 0.0, t)
    assert mask & CLAMP_P
    back = c.decode_command(data)
    assert back.position_rad == (r.p_max_rad if p > 0 else r.p_min_rad)
    assert r.t_min_nm <= back.torque_nm <= r.t_max_nm
