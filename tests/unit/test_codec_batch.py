"""The vectorised batches (CommandBatch, JointBatch) against the per-joint JointCodec,
bit for bit, over random joints (own ranges, directions, offsets, limits) and random
values: in range, out of range, on the range ends and limits, on rounding ties,
NaN and infinity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codec import (
    FrameError,
    JointBatch,
    JointCodec,
    NonFiniteTargetError,
    Ranges,
)
from drivers.joint_bus import JointTarget

BITS = (16, 12, 12, 12, 12)


@st.composite
def ranges(draw) -> Ranges:
    def pair(lo_min: float, span_max: float) -> tuple[float, float]:
        lo = draw(st.floats(lo_min, 0.0, allow_nan=False))
        return lo, lo + draw(st.floats(0.5, span_max, allow_nan=False))

    p, v, t = pair(-50, 100), pair(-100, 200), pair(-100, 200)
    kp = (0.0, draw(st.floats(1.0, 1000.0)))
    kd = (0.0, draw(st.floats(0.1, 50.0)))
    return Ranges(*p, *v, *kp, *kd, *t)


def bounds(r: Ranges) -> list[tuple[float, float]]:
    return [
        (r.p_min_rad, r.p_max_rad),
        (r.v_min_radps, r.v_max_radps),
        (r.kp_min, r.kp_max),
        (r.kd_min, r.kd_max),
        (r.t_min_nm, r.t_max_nm),
    ]


@st.composite
def joint(draw) -> dict:
    """One joint: codec, model -> motor map, limits (or none)."""
    r = draw(ranges())
    direction = draw(
        st.one_of(
            st.sampled_from([1.0, -1.0]),
            st.floats(0.25, 4.0).map(lambda d: d * draw(st.sampled_from([1, -1]))),
        )
    )
    offset = draw(st.one_of(st.just(0.0), st.floats(-3.0, 3.0)))
    if draw(st.booleans()):
        lower = draw(st.floats(-20.0, 5.0))
        upper = lower + draw(st.floats(0.0, 20.0))
    else:
        lower, upper = -math.inf, math.inf
    return {
        "codec": JointCodec(draw(st.integers(1, 255)), r),
        "direction": direction,
        "offset": offset,
        "lower": lower,
        "upper": upper,
    }


@st.composite
def value(draw, lo: float, hi: float, bits: int, special: list[float]) -> float:
    """Mostly in range; also rounding ties, range ends, limits, far out, non-finite."""
    kind = draw(st.integers(0, 9))
    if kind <= 3:
        return draw(st.floats(lo, hi, allow_nan=False))
    if kind == 4:  # a rounding tie of the quantisation, and its neighbours
        k = draw(st.integers(0, (1 << bits) - 2))
        x = lo + (k + 0.5) * (hi - lo) / ((1 << bits) - 1)
        return draw(st.sampled_from([x, math.nextafter(x, -math.inf), math.nextafter(x, math.inf)]))
    if kind == 5:
        x = draw(st.sampled_from([lo, hi, *special]))
        return draw(st.sampled_from([x, math.nextafter(x, -math.inf), math.nextafter(x, math.inf)]))
    if kind == 6:
        return draw(st.floats(-1e6, 1e6, allow_nan=False))
    if kind == 7:
        return draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308]))
    return draw(st.floats(lo - (hi - lo), hi + (hi - lo), allow_nan=False))


@st.composite
def batch_case(draw) -> tuple[list[dict], list[list[float]]]:
    joints = draw(st.lists(joint(), min_size=1, max_size=12))
    commands = []
    for j in joints:
        d, o = j["direction"], j["offset"]
        row = []
        for f, ((lo, hi), bits) in enumerate(zip(bounds(j["codec"].ranges), BITS, strict=True)):
            if f in (0, 1, 4):  # model space: invert the map of the motor range
                lo, hi = sorted(
                    ((lo - (o if f == 0 else 0.0)) / d, (hi - (o if f == 0 else 0.0)) / d)
                )
            special = [j["lower"], j["upper"]] if f == 0 else []
            special = [x for x in special if math.isfinite(x)]
            row.append(draw(value(lo, hi, bits, special)))
        commands.append(row)
    return joints, commands


def reference(joints: list[dict], commands: list[list[float]]):
    """The per-joint path: limits, then JointCodec.encode_command on motor values."""
    frames, clamped, rejected = [], [], []
    for i, (j, (p, v, kp, kd, t)) in enumerate(zip(joints, commands, strict=True)):
        if not all(math.isfinite(x) for x in (p, v, kp, kd, t)):
            frames.append(None)
            rejected.append(i)
            continue
        at_limit = p < j["lower"] or p > j["upper"]
        p = min(max(p, j["lower"]), j["upper"])
        d, o = j["direction"], j["offset"]
        try:
            data, mask = j["codec"].encode_command(d * p + o, d * v, kp, kd, d * t)
        except NonFiniteTargetError:
            frames.append(None)
            rejected.append(i)
            continue
        frames.append(data)
        if mask or at_limit:
            clamped.append((i, mask, at_limit))
    return frames, clamped, rejected


def make_batch(joints: list[dict]):
    from drivers.codec import CommandBatch

    return CommandBatch(
        [j["codec"] for j in joints],
        [j["direction"] for j in joints],
        [j["offset"] for j in joints],
        [j["lower"] for j in joints],
        [j["upper"] for j in joints],
    )


@settings(max_examples=400, deadline=None)
@given(batch_case())
def test_command_batch_equals_the_per_joint_codec_bit_for_bit(case):
    joints, commands = case
    batch = make_batch(joints)
    want = reference(joints, commands)
    for form in (np.array(commands, dtype=float), commands):
        frames = batch.encode(form)
        assert frames == want[0]
        assert batch.clamped == want[1]
        assert batch.rejected == want[2]


def tie_or_inside(data, lo: float, hi: float, bits: int) -> float:
    """Strictly inside [lo, hi]: uniform, or on a rounding tie of the quantisation."""
    n = (1 << bits) - 1
    if data.draw(st.booleans()):
        k = data.draw(st.integers(1, n - 2))
        return lo + (k + 0.5) * (hi - lo) / n
    return lo + data.draw(st.floats(0.01, 0.99)) * (hi - lo)


@settings(max_examples=150, deadline=None)
@given(st.lists(joint(), min_size=12, max_size=12), st.data())
def test_command_batch_in_range_takes_the_vectorised_path_and_agrees(joints, data):
    """Twelve joints, every value strictly inside: the whole batch is vectorised."""
    batch = make_batch(joints)
    commands = []
    for j in joints:
        d, o = j["direction"], j["offset"]
        r = j["codec"].ranges
        lo = max((r.p_min_rad - o) / d if d > 0 else (r.p_max_rad - o) / d, j["lower"])
        hi = min((r.p_max_rad - o) / d if d > 0 else (r.p_min_rad - o) / d, j["upper"])
        p = lo + data.draw(st.floats(0.01, 0.99)) * (hi - lo) if hi > lo else lo
        commands.append(
            [
                p,
                tie_or_inside(data, r.v_min_radps, r.v_max_radps, 12) / d,
                tie_or_inside(data, r.kp_min, r.kp_max, 12),
                tie_or_inside(data, r.kd_min, r.kd_max, 12),
                tie_or_inside(data, r.t_min_nm, r.t_max_nm, 12) / d,
            ]
        )
    want = reference(joints, commands)
    assert batch.encode(np.array(commands)) == want[0]
    assert (batch.clamped, batch.rejected) == (want[1], want[2])


def test_command_batch_accepts_joint_targets_and_arrays_alike():
    codecs = [JointCodec(i + 1) for i in range(12)]
    batch = make_batch(
        [{"codec": c, "direction": 1.0, "offset": 0.0, "lower": -1.0, "upper": 1.0} for c in codecs]
    )
    targets = [JointTarget(0.1 * i - 0.6, 0.2, 20.0, 0.5, -0.3) for i in range(12)]
    a = batch.encode(targets)
    b = batch.encode(np.array(targets))
    c = batch.encode(np.array(targets, dtype=np.float32).astype(np.float64))
    assert a == b
    assert len(c) == 12
    assert a == [cd.encode_command(*t)[0] for cd, t in zip(codecs, targets, strict=True)]


def test_command_batch_refuses_wrong_shapes_and_parameters():
    from drivers.codec import CommandBatch

    batch = CommandBatch([JointCodec(1), JointCodec(2)])
    with pytest.raises(ValueError, match="2 joints"):
        batch.encode([(0, 0, 0, 0, 0)])
    with pytest.raises(ValueError, match=r"commands\[1\] must have 5 values"):
        batch.encode([(0, 0, 0, 0, 0), (0, 0, 0, 0)])
    with pytest.raises(ValueError, match="shape"):
        batch.encode(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="direction"):
        CommandBatch([JointCodec(1)], direction=[0.0])
    with pytest.raises(ValueError, match="limits"):
        CommandBatch([JointCodec(1)], lower=[1.0], upper=[0.0])
    with pytest.raises(ValueError, match="equal lengths"):
        CommandBatch([JointCodec(1)], offset=[0.0, 1.0])
    # rows that are iterables without len() are accepted too
    assert batch.encode([iter((0.0, 0.0, 0.0, 0.0, 0.0)) for _ in range(2)]) == [
        JointCodec(1).encode_command(0, 0, 0, 0, 0)[0],
        JointCodec(2).encode_command(0, 0, 0, 0, 0)[0],
    ]


def test_non_finite_and_clamped_joints_do_not_disturb_the_others():
    codecs = [JointCodec(i + 1) for i in range(12)]
    batch = make_batch(
        [{"codec": c, "direction": 1.0, "offset": 0.0, "lower": -1.0, "upper": 1.0} for c in codecs]
    )
    rows = [[0.05 * i, 0.1, 10.0, 0.2, 0.3] for i in range(12)]
    rows[2][3] = math.nan
    rows[7][0] = 3.0  # beyond the joint limit
    rows[9][2] = 1e9  # beyond the kp range
    frames = batch.encode(rows)
    assert frames[2] is None and batch.rejected == [2]
    assert [c[0] for c in batch.clamped] == [7, 9]
    assert batch.clamped[0][2] and batch.clamped[1] == (9, 4, False)
    ok = [i for i in range(12) if i not in (2, 7, 9)]
    for i in ok:
        assert frames[i] == codecs[i].encode_command(*rows[i])[0]
    # the next call starts with empty reports
    batch.encode([[0.0, 0.0, 0.0, 0.0, 0.0]] * 12)
    assert batch.clamped == [] and batch.rejected == []


# ----------------------------------------------------------------- JointBatch


codec_lists = st.lists(
    st.builds(JointCodec, st.integers(0, 255), ranges()), min_size=1, max_size=12
)


@settings(max_examples=300, deadline=None)
@given(codec_lists, st.data())
def test_decode_replies_equals_decode_reply(codecs, data):
    frames = [data.draw(st.binary(min_size=6, max_size=6)) for _ in codecs]
    frames = [bytearray(f) if i % 2 else f for i, f in enumerate(frames)]
    got = JointBatch(codecs).decode_replies(frames)
    want = np.array([list(c.decode_reply(f)) for c, f in zip(codecs, frames, strict=True)])
    assert got.shape == (len(codecs), 4)
    np.testing.assert_array_equal(got, want)


@settings(max_examples=300, deadline=None)
@given(codec_lists, st.data())
def test_decode_commands_equals_decode_command(codecs, data):
    frames = [data.draw(st.binary(min_size=8, max_size=8)) for _ in codecs]
    jb = JointBatch(codecs)
    want = np.array([list(c.decode_command(f)) for c, f in zip(codecs, frames, strict=True)])
    np.testing.assert_array_equal(jb.decode_commands(frames), want)
    # into a given array, either layout
    for out in (np.empty((len(codecs), 5)), np.empty((5, len(codecs))).T):
        assert jb.decode_commands(frames, out=out) is out
        np.testing.assert_array_equal(out, want)


@settings(max_examples=200, deadline=None)
@given(codec_lists, st.data())
def test_encode_replies_equals_encode_reply(codecs, data):
    rows = []
    for c in codecs:
        b = bounds(c.ranges)
        rows.append(
            [
                data.draw(value(*b[f], bits, []).filter(math.isfinite))
                for f, bits in ((0, 16), (1, 12), (4, 12))
            ]
        )
    jb = JointBatch(codecs)
    want = [c.encode_reply(*r) for c, r in zip(codecs, rows, strict=True)]
    assert jb.encode_replies(np.array(rows)) == want
    assert jb.encode_replies(np.array(rows).T.copy().T) == want  # column-major layout
    assert jb.encode_replies(np.array(rows)[:, [0, 1, 2]][:, ::1]) == want


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_encode_replies_rejects_non_finite_values(bad):
    codecs = [JointCodec(i + 1) for i in range(3)]
    rows = np.zeros((3, 3))
    rows[1, 2] = bad
    with pytest.raises(NonFiniteTargetError, match="reply 1: torque"):
        JointBatch(codecs).encode_replies(rows)
    with pytest.raises(NonFiniteTargetError, match="reply 1: torque"):
        JointBatch(codecs).encode_replies(rows.T.copy().T)
    with pytest.raises(NonFiniteTargetError):
        codecs[1].encode_reply(*rows[1].tolist())


def test_joint_batch_refuses_wrong_lengths_counts_and_shapes():
    jb = JointBatch([JointCodec(1), JointCodec(2)])
    with pytest.raises(FrameError, match="reply frame 1 must be 6 bytes, got 7"):
        jb.decode_replies([bytes(6), bytes(7)])
    with pytest.raises(FrameError, match="reply frame 0"):
        jb.decode_replies([bytes(5), bytes(7)])  # the lengths add up, still refused
    with pytest.raises(ValueError, match="expected 2 reply frames"):
        jb.decode_replies([bytes(6)] * 3)
    with pytest.raises(FrameError, match="command frame 0 must be 8 bytes"):
        jb.decode_commands([bytes(6), bytes(8)])
    with pytest.raises(ValueError, match="shape"):
        jb.encode_replies(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="at least one"):
        JointBatch([])
    assert len(jb) == 2 and jb.motor_ids == (1, 2)
    # lists work as values too
    assert jb.encode_replies([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]) == [
        JointCodec(1).encode_reply(0.0, 0.0, 0.0),
        JointCodec(2).encode_reply(1.0, 2.0, 3.0),
    ]


# ----------------------------------------------------------------- the simulator's joints


def _sim_run(vectorised: bool, periods: int = 150):
    """A lockstep stand with mixed directions and offsets; the frames the controller
    sees and the joint trajectory, with the simulator's vectorised path on or off."""
    from drivers.codec import SpecialCommand
    from sim_bus.robot import SimRobot
    from tests.support.sim_host import Host
    from titan_daemon.config import load_config

    cfg = load_config(
        None,
        [
            "joints[1].direction=-1",
            "joints[1].offset_rad=0.3",
            "joints[5].offset_rad=-0.2",
            "joints[10].direction=-1",
            "sim.attitude_noise_deg=0.2",
        ],
    )
    sim = SimRobot(cfg)
    if not vectorised:
        sim._receive_batch = lambda t, drained: False  # frame by frame only
    host = Host(sim)
    try:
        r = cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        host.special(SpecialCommand.ENTER_MOTOR_MODE)
        frames, traj = [], []
        for k in range(periods):
            for i, (j, q) in enumerate(zip(cfg.joints, q0, strict=True)):
                wobble = 0.05 * math.sin(0.1 * k + i)
                host.command(i, j.direction * (q + wobble) + j.offset_rad, 0.1, 120.0, 1.5, 0.2)
            if k == 60:
                sim.set_fault("fr_knee", delay_s=0.004)  # a fault: frame by frame meanwhile
            if k == 90:
                sim.clear_fault()
            sim.advance(0.002)
            t = sim.truth()
            traj.append(np.concatenate([t.q_rad, t.qd_radps, t.tau_nm]))
            frames += [(ch, m.arbitration_id, bytes(m.data), m.timestamp) for ch, m in host.recv()]
        nodes = [
            (n.command, n.bias, n.frames_rx, n.frames_tx, n.last_reply, n.last_command_s)
            for n in sim.joints
        ]
        return frames, np.array(traj), nodes, dict(sim.counters), sim.batched
    finally:
        host.close()
        sim.close()


@pytest.mark.timeout(60)
def test_simulator_vectorised_joints_equal_the_frame_by_frame_path():
    a_frames, a_traj, a_nodes, a_counters, a_batched = _sim_run(True)
    b_frames, b_traj, b_nodes, b_counters, b_batched = _sim_run(False)
    assert b_batched == 0 and a_batched >= 110  # not while the fault was on
    assert a_frames == b_frames
    np.testing.assert_array_equal(a_traj, b_traj)
    assert a_nodes == b_nodes
    assert a_counters == b_counters
