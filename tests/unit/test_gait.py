"""Gait schedule, duty-factor law, support-diagonal geometry and the swing-leg path.

The schedule is checked by sampling it on a fine time grid (support fractions, who swings
with whom) and against its own events; the swing path against numeric differentiation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from titan_daemon.config import LEGS, Config, GaitConfig, load_config
from titan_daemon.control.gait import (
    LIFT_OFF,
    PAIRS,
    PATTERNS,
    TOUCH_DOWN,
    GaitSchedule,
    duty_factor_for_speed,
    liftoff_phases,
)
from titan_daemon.control.support import diagonal_line, line_distance, support_line
from titan_daemon.control.swing import SwingProfile, smoothstep5, smoothstep5_d

betas = st.floats(0.5, 0.75)
patterns = st.sampled_from(PATTERNS)
cycles = st.floats(0.2, 20.0)
N_GRID = 1500


def sample(g: GaitSchedule, n: int = N_GRID, cycles: int = 1):
    """States on a midpoint grid over `cycles` cycles from the start (never on an event)."""
    ts = g.start_s + (np.arange(n * cycles) + 0.5) * g.cycle_s / n
    return ts, [g.state(float(t)) for t in ts]


def idx(leg: str) -> int:
    return LEGS.index(leg)


# ---------------------------------------------------------------------------- phases


@settings(max_examples=40, deadline=None)
@given(patterns, betas, cycles)
def test_each_leg_supports_for_the_duty_factor(pattern, beta, T):
    g = GaitSchedule(pattern, beta, T, start_s=1.0)
    _, states = sample(g)
    support = np.array([s.support for s in states])
    assert np.allclose(support.mean(axis=0), beta, atol=2.0 / N_GRID)
    # ...in one swing per cycle of (1 - beta) T
    ev = g.events(g.start_s - 1e-9, g.start_s + 3.1 * T)
    for leg in LEGS:
        lo = [e.time_s for e in ev if e.leg == leg and e.kind == LIFT_OFF]
        lo = [t for t in lo if t < g.start_s + 3 * T - 1e-9 * T]
        td = [e.time_s for e in ev if e.leg == leg and e.kind == TOUCH_DOWN]
        assert np.allclose(np.diff(lo), T) and len(lo) == 3 and len(td) == 3
        assert np.allclose(np.array(td) - np.array(lo), (1 - beta) * T)
    assert g.swing_duration_s == pytest.approx((1 - beta) * T)
    assert g.support_duration_s == pytest.approx(beta * T)


@settings(max_examples=40, deadline=None)
@given(patterns, betas)
def test_never_more_than_a_diagonal_pair_in_the_air(pattern, beta):
    g = GaitSchedule(pattern, beta, 2.0)
    _, states = sample(g)
    for s in states:
        swing = set(s.swing_legs)
        assert len(swing) <= 2
        # the support always contains a whole diagonal pair, the one not stepping
        assert s.support_diagonal is None or all(s.support[idx(leg)] for leg in s.support_diagonal)
        stepping = set(PAIRS[s.half])
        assert s.stepping_pair == PAIRS[s.half]
        assert swing <= stepping
        if swing:
            assert s.support_diagonal == PAIRS[1 - s.half]
        else:
            assert s.support_diagonal is None


def test_generalized_trot_from_trot_to_crawl():
    trot = GaitSchedule("generalized", 0.5, 1.0)
    assert [p.n_support for p in trot.phases] == [2, 2]
    assert trot.liftoff_phases == liftoff_phases("intermittent", 0.5)
    crawl = GaitSchedule("generalized", 0.75, 1.0)
    assert [p.n_support for p in crawl.phases] == [3, 3, 3, 3]
    # crawl sequence fl -> rr -> fr -> rl, a quarter cycle apart
    order = [e.leg for e in crawl.events(-0.1, 0.99) if e.kind == LIFT_OFF]
    assert order == ["fl", "rr", "fr", "rl"]
    assert [e.time_s for e in crawl.events(-0.1, 0.99) if e.kind == LIFT_OFF] == [
        0.0,
        0.25,
        0.5,
        0.75,
    ]
    # each rear leg touches down when the front leg on its side lifts off (wave gait)
    for beta in (0.55, 0.65, 0.7):
        g = GaitSchedule("generalized", beta, 1.0)
        assert g.touchdown_time("rl", 0) == pytest.approx(g.liftoff_time("fl", 1))
        assert g.touchdown_time("rr", 0) == pytest.approx(g.liftoff_time("fr", 0))


@settings(max_examples=40, deadline=None)
@given(betas, cycles)
def test_generalized_trot_support_counts(beta, T):
    """Per cycle: two-leg support 2 (1.5 - 2 beta) T, three-leg 4 (beta - 0.5) T, never four."""
    g = GaitSchedule("generalized", beta, T)
    _, states = sample(g)
    n = np.array([s.n_support for s in states])
    assert np.mean(n == 2) == pytest.approx(2 * (1.5 - 2 * beta), abs=3.0 / N_GRID)
    assert np.mean(n == 3) == pytest.approx(4 * (beta - 0.5), abs=3.0 / N_GRID)
    assert not np.any(n == 4)
    assert all(s.body_moving for s in states)
    # the rear leg of a pair lifts (beta - 0.5) T after the front leg
    assert g.liftoff_time("rr", 0) - g.liftoff_time("fl", 0) == pytest.approx((beta - 0.5) * T)
    assert g.liftoff_time("rl", 0) - g.liftoff_time("fr", 0) == pytest.approx((beta - 0.5) * T)


@settings(max_examples=40, deadline=None)
@given(betas, cycles)
def test_intermittent_trot_pairs_swing_together(beta, T):
    g = GaitSchedule("intermittent", beta, T)
    _, states = sample(g)
    for s in states:
        swing = s.swing_legs
        assert swing in ((), PAIRS[0], PAIRS[1])
        if swing:
            a, b = (s.swing[idx(leg)] for leg in swing)
            assert a == b
        # the body moves only while all four feet support
        assert s.body_moving == s.four_leg_support
    n = np.array([s.n_support for s in states])
    assert np.mean(n == 4) == pytest.approx(2 * (beta - 0.5), abs=3.0 / N_GRID)
    assert not np.any(n == 3)


def test_phases_tile_the_cycle():
    for pattern in PATTERNS:
        for beta in (0.5, 0.6, 0.65, 0.75):
            g = GaitSchedule(pattern, beta, 3.0)
            ph = g.phases
            assert ph[0].begin_s == 0.0 and ph[-1].end_s == pytest.approx(3.0)
            for a, b in itertools.pairwise(ph):
                assert a.end_s == b.begin_s and a.support != b.support
            assert all(p.duration_s > 0 for p in ph)
            assert [p.index for p in ph] == list(range(len(ph)))
            assert {p.half for p in ph[: len(ph) // 2]} == {0}
            expected = {("generalized", 0.5): 2, ("generalized", 0.75): 4}
            if pattern == "generalized":
                assert len(ph) == expected.get((pattern, beta), 6)
            else:
                assert len(ph) == (2 if beta == 0.5 else 4)


@settings(max_examples=30, deadline=None)
@given(patterns, betas, cycles, st.floats(-5, 5))
def test_state_fields_agree_with_the_phase_table(pattern, beta, T, start):
    g = GaitSchedule(pattern, beta, T, start_s=start)
    ts, states = sample(g, n=200, cycles=2)
    for t, s in zip(ts, states, strict=True):
        assert s.walking
        ph = g.phases[s.phase_index]
        cyc_t = (t - start) - s.cycle * T
        assert s.phase == pytest.approx(cyc_t / T)
        assert ph.begin_s <= cyc_t < ph.end_s + 1e-9
        assert s.phase_time_s == pytest.approx(cyc_t - ph.begin_s, abs=1e-9)
        assert s.phase_duration_s == pytest.approx(ph.duration_s)
        assert 0 <= s.half_time_s < T / 2 + 1e-9
        assert s.half == (0 if cyc_t < T / 2 else 1)
        assert s.support == ph.support
        for i in range(4):
            assert (s.swing[i] is None) == s.support[i]


@settings(max_examples=30, deadline=None)
@given(patterns, betas, cycles)
def test_swing_progress_runs_linearly_from_lift_off(pattern, beta, T):
    g = GaitSchedule(pattern, beta, T, start_s=0.3)
    for leg in LEGS:
        lo, td = g.next_swing(leg, 0.0)
        assert (lo, td) == (g.liftoff_time(leg, 0), g.touchdown_time(leg, 0))
        for frac in (0.001, 0.25, 0.5, 0.999):
            s = g.state(lo + frac * (td - lo)).swing[idx(leg)]
            assert s == pytest.approx(frac, abs=1e-9)
        assert g.state(td + 1e-9 * T).swing[idx(leg)] is None
        assert g.next_swing(leg, lo + 0.5 * (td - lo)) == (lo, td)  # the one in progress
        assert g.next_swing(leg, td) == (g.liftoff_time(leg, 1), g.touchdown_time(leg, 1))


def test_half_cycle_diagonals_follow_the_sway_convention():
    # sway.py: phase k is supported by the diagonal of angle (-1)^k theta, theta > 0 for fr-rl
    g = GaitSchedule("generalized", 0.5, 1.0)
    assert g.state(0.1).support_diagonal == ("fr", "rl") and g.state(0.1).half == 0
    assert g.state(0.6).support_diagonal == ("fl", "rr") and g.state(0.6).half == 1
    feet = np.array([[0.2, 0.35], [0.2, -0.35], [-0.2, 0.35], [-0.2, -0.35]])
    assert diagonal_line(feet, ("fr", "rl"))[0] > 0 > diagonal_line(feet, ("fl", "rr"))[0]


# ---------------------------------------------------------------------------- events


@settings(max_examples=40, deadline=None)
@given(patterns, betas, cycles, st.floats(0, 1), st.floats(0, 1), st.floats(0, 1))
def test_events_match_state_changes(pattern, beta, T, a, b, c):
    g = GaitSchedule(pattern, beta, T, start_s=0.0)
    t0, t1, t2 = sorted(x * 3 * T - 0.5 * T for x in (a, b, c))
    # (t0, t1] and (t1, t2] partition (t0, t2]
    assert g.events(t0, t1) + g.events(t1, t2) == g.events(t0, t2)
    eps = 1e-7 * T
    for e in g.events(t0, t2):
        i = idx(e.leg)
        before, after = g.state(e.time_s - eps), g.state(e.time_s + eps)
        if e.kind == LIFT_OFF:
            assert before.support[i] and not after.support[i]
            assert after.swing[i] == pytest.approx(0.0, abs=1e-6)
        else:
            assert not before.support[i] and after.support[i]
            assert before.swing[i] == pytest.approx(1.0, abs=1e-6)
    times = [e.time_s for e in g.events(t0, t2)]
    assert times == sorted(times)


def test_events_of_a_whole_cycle_and_ordering():
    g = GaitSchedule("generalized", 0.5, 1.0)
    ev = g.events(0.0, 1.0)  # (0, 1]: fl and rr lift-offs at 0 are excluded
    assert [(e.time_s, e.leg, e.kind) for e in ev] == [
        (0.5, "fl", TOUCH_DOWN),
        (0.5, "rr", TOUCH_DOWN),
        (0.5, "fr", LIFT_OFF),
        (0.5, "rl", LIFT_OFF),
        (1.0, "fr", TOUCH_DOWN),
        (1.0, "rl", TOUCH_DOWN),
        (1.0, "fl", LIFT_OFF),
        (1.0, "rr", LIFT_OFF),
    ]
    assert ev[-1].cycle == 1 and ev[0].cycle == 0
    assert g.events(1.0, 1.0) == () and g.events(2.0, 1.0) == ()
    with pytest.raises(ValueError):
        g.events(0.0, math.inf)


# ---------------------------------------------------------------------------- start / stop


@settings(max_examples=40, deadline=None)
@given(patterns, betas, cycles, st.floats(-3, 3), st.floats(0, 4))
def test_starting_and_stopping_in_four_leg_support(pattern, beta, T, start, request_cycles):
    g = GaitSchedule(pattern, beta, T, start_s=start)
    before = g.state(start - 1e-6)
    assert not before.walking and before.four_leg_support and not before.body_moving
    assert before.stepping_pair is None and before.support_diagonal is None
    assert g.events(start - 1.0, start - 1e-9) == ()
    first = g.events(start - 1e-9, start + 1e-9)
    assert "fl" in {e.leg for e in first} and {e.leg for e in first} <= set(PAIRS[0])
    assert all(e.kind == LIFT_OFF for e in first)
    if pattern == "intermittent":
        assert {e.leg for e in first} == {"fl", "rr"}
    request = start + request_cycles * T
    stop = g.stop_time(request)
    k = (stop - start) / (T / 2)
    assert abs(k - round(k)) < 1e-9 and request - 1e-9 * T <= stop < request + T / 2
    s = g.with_stop(request)
    assert s.stop_s == stop
    assert s.with_stop(request + 5 * T).stop_s == stop  # an earlier stop stands
    # every swing begun before the stop ends by it; none begins at or after it
    ev = s.events(start - 1.0, stop + 3 * T)
    lifts = [e for e in ev if e.kind == LIFT_OFF]
    downs = [e for e in ev if e.kind == TOUCH_DOWN]
    assert len(lifts) == len(downs)
    assert all(e.time_s < stop for e in lifts)
    assert all(e.time_s <= stop + 1e-9 * T for e in downs)
    after = s.state(stop)
    assert not after.walking and after.four_leg_support and after.swing == (None,) * 4
    # all four feet are down at the stop moment in the unstopped schedule too
    assert all(x is None or x > 1 - 1e-5 for x in g.state(stop - 1e-6 * T).swing)
    for leg in LEGS:
        nxt = s.next_swing(leg, stop)
        assert nxt is None


def test_stop_validation_and_cycle_boundaries():
    g = GaitSchedule("generalized", 0.6, 2.0, start_s=1.0)
    assert g.stop_time(0.0) == 1.0  # before the start: never walks
    assert g.stop_time(1.0) == 1.0
    assert g.stop_time(1.1) == 2.0
    assert g.stop_time(2.0) == 2.0
    assert g.stop_time(2.5) == 3.0
    with pytest.raises(ValueError, match="four-leg-support moment"):
        GaitSchedule("generalized", 0.6, 2.0, start_s=1.0, stop_s=2.5)
    assert g.next_cycle_start(0.0) == 1.0
    assert g.next_cycle_start(1.5) == 3.0
    assert g.next_cycle_start(3.0) == 3.0
    # a new schedule from a cycle boundary continues seamlessly: all feet down there
    t = g.next_cycle_start(2.2)
    assert g.state(t - 1e-9).swing_legs in ((), ("rl",))
    h = GaitSchedule("generalized", 0.7, 1.5, start_s=t)
    assert h.state(t + 1e-9).swing_legs == ("fl",) == g.state(t + 1e-9).swing_legs


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"pattern": "pace"}, "pattern"),
        ({"duty_factor": 0.49}, "duty_factor"),
        ({"duty_factor": 0.8}, "duty_factor"),
        ({"cycle_s": 0.0}, "cycle_s"),
        ({"cycle_s": math.nan}, "cycle_s"),
        ({"start_s": math.inf}, "start_s"),
    ],
)
def test_bad_schedules_are_rejected(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        GaitSchedule(**kwargs)


def test_unknown_leg_is_rejected():
    with pytest.raises(ValueError, match="unknown leg"):
        GaitSchedule().liftoff_time("fm", 0)


def test_schedule_from_config():
    cfg = load_config(None, ["gait.pattern=intermittent", "gait.duty_factor=0.6", "gait.cycle_s=2"])
    g = GaitSchedule.from_config(cfg.gait, start_s=0.5)
    assert (g.pattern, g.duty_factor, g.cycle_s, g.start_s) == ("intermittent", 0.6, 2.0, 0.5)
    assert GaitSchedule.from_config(cfg.gait, duty_factor=0.7).duty_factor == 0.7


# ---------------------------------------------------------------------------- speed law


def test_duty_factor_for_speed():
    gait = GaitConfig()
    lo, hi = gait.crawl_speed_mps, gait.trot_speed_mps
    assert duty_factor_for_speed(0.0) == 0.75
    assert duty_factor_for_speed(lo) == 0.75
    assert duty_factor_for_speed(hi) == 0.5
    assert duty_factor_for_speed(10.0) == 0.5
    assert duty_factor_for_speed((lo + hi) / 2) == pytest.approx(0.625)
    assert duty_factor_for_speed(-hi) == 0.5  # walking backwards: the same law in |V|
    v = np.linspace(0, 0.5, 501)
    beta = np.array([duty_factor_for_speed(x) for x in v])
    assert np.all(np.diff(beta) <= 1e-15)  # non-increasing
    assert np.max(np.abs(np.diff(beta))) <= 0.25 / (hi - lo) * 0.001 + 1e-12  # continuous
    assert duty_factor_for_speed(0.3, crawl_speed_mps=0.1, trot_speed_mps=0.5) == pytest.approx(
        0.625
    )
    with pytest.raises(ValueError):
        duty_factor_for_speed(0.1, crawl_speed_mps=0.3, trot_speed_mps=0.2)
    with pytest.raises(ValueError):
        duty_factor_for_speed(math.nan)


# ---------------------------------------------------------------------------- support line


def test_support_line_of_the_nominal_diagonals():
    robot = Config().robot
    fx, fy = robot.foot_x_m, robot.foot_y_m
    theta, d = support_line((fx, -fy), (-fx, fy))  # fr, rl
    assert math.degrees(theta) == pytest.approx(robot.support_diagonal_deg)
    assert d == pytest.approx(0.0, abs=1e-15)
    theta2, _ = support_line((fx, fy, -0.25), (-fx, -fy, -0.25))  # fl, rr (z ignored)
    assert theta2 == pytest.approx(-theta)
    # the point ahead of the line (in +x) has a positive distance
    assert line_distance((0.1, 0.0), theta, d) == pytest.approx(0.1 * math.cos(theta))
    assert line_distance(np.zeros((3, 2)), theta, d).shape == (3,)


pt = st.floats(-2, 2)


@settings(max_examples=200, deadline=None)
@given(pt, pt, pt, pt, pt, pt)
def test_support_line_geometry(ax, ay, bx, by, px, py):
    a, b, p = np.array([ax, ay]), np.array([bx, by]), np.array([px, py])
    assume(np.linalg.norm(b - a) > 1e-6)
    theta, d = support_line(a, b)
    assert -math.pi / 2 < theta <= math.pi / 2
    assert line_distance(a, theta, d) == pytest.approx(0.0, abs=1e-9)
    assert line_distance(b, theta, d) == pytest.approx(0.0, abs=1e-9)
    # |distance| = |cross(b - a, p - a)| / |b - a|, independently
    ab, ap = b - a, p - a
    perp = abs(ab[0] * ap[1] - ab[1] * ap[0]) / np.linalg.norm(ab)
    assert abs(line_distance(p, theta, d)) == pytest.approx(perp, abs=1e-9)
    # the line is the same whichever foot comes first
    assert support_line(b, a) == pytest.approx((theta, d), abs=1e-12)


def test_support_line_rejects_bad_input():
    with pytest.raises(ValueError, match="coincide"):
        support_line((0.1, 0.2), (0.1, 0.2))
    with pytest.raises(ValueError, match="diagonal legs"):
        diagonal_line(np.zeros((4, 2)), ("fl", "xx"))
    with pytest.raises(ValueError, match="shape"):
        diagonal_line(np.zeros((3, 2)), ("fl", "rr"))


# ---------------------------------------------------------------------------- swing path

P0 = np.array([0.1, 0.35, -0.25])
P1 = np.array([0.3, 0.33, -0.25])
profiles = st.builds(
    SwingProfile,
    lift_height_m=st.one_of(st.just(0.0), st.floats(0.001, 0.2)),
    liftoff_fraction=st.floats(0.0, 0.4),
    touchdown_fraction=st.floats(0.0, 0.4),
    stretch_m=st.floats(0.0, 0.1),
)
ends = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.4, 0.0)).map(np.array)


def test_smoothstep():
    x = np.linspace(-0.5, 1.5, 2001)
    y = np.array([smoothstep5(v) for v in x])
    dy = np.array([smoothstep5_d(v) for v in x])
    assert y[0] == 0 and y[-1] == 1 and np.all(np.diff(y) >= 0)
    assert np.allclose(np.gradient(y, x), dy, atol=1e-4)


@settings(max_examples=100, deadline=None)
@given(profiles, ends, ends, st.sampled_from([1.0, -1.0]))
def test_swing_path_ends_at_rest_on_its_points(prof, p0, p1, side):
    assert np.allclose(prof.position(0.0, p0, p1, side), p0, atol=1e-15)
    assert np.allclose(prof.position(1.0, p0, p1, side), p1, atol=1e-15)
    assert np.allclose(prof.velocity(0.0, p0, p1, side), 0.0)
    assert np.allclose(prof.velocity(1.0, p0, p1, side), 0.0)
    # outside [0, 1] the path holds its end points
    assert np.allclose(prof.position(-0.2, p0, p1, side), p0)
    assert np.allclose(prof.position(1.3, p0, p1, side), p1)


@settings(max_examples=60, deadline=None)
@given(profiles, ends, ends, st.sampled_from([1.0, -1.0]))
def test_swing_velocity_is_the_derivative_and_continuous(prof, p0, p1, side):
    """C1: the analytic velocity equals central differences everywhere, including the joins
    of the pieces, and has no jumps there."""
    h = 1e-6
    a, e = prof.transfer
    m = (e - a) / 4
    joins = [a, e, a + m, e - m]
    grid = list(np.linspace(h, 1 - h, 97)) + [j + d for j in joins for d in (-2 * h, 2 * h)]
    for s in grid:
        if not h <= s <= 1 - h:
            continue
        num = (prof.position(s + h, p0, p1, side) - prof.position(s - h, p0, p1, side)) / (2 * h)
        ana = prof.velocity(s, p0, p1, side)
        assert np.allclose(num, ana, atol=1e-5 * (1 + np.abs(ana).max()))
    for j in joins:
        if 1e-6 < j < 1 - 1e-6:
            left = prof.velocity(j - 1e-10, p0, p1, side)
            right = prof.velocity(j + 1e-10, p0, p1, side)
            assert np.allclose(left, right, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(profiles, st.sampled_from([1.0, -1.0]))
def test_swing_lifts_vertically_then_transfers(prof, side):
    a, e = prof.transfer
    for s in np.linspace(0, 1, 201):
        pos = prof.position(s, P0, P1, side)
        if s <= a or s >= e:  # only vertical motion near the ground
            ref = P0 if s <= a else P1
            assert np.allclose(pos[:2], ref[:2], atol=1e-15)
    # height profile: rises monotonically, holds the lift height, falls monotonically
    s = np.linspace(0, 1, 1001)
    z = np.array([prof.height(x) for x in s])
    top = int(np.argmax(z))
    assert z.max() == pytest.approx(prof.lift_height_m)
    assert np.all(np.diff(z[: top + 1]) >= -1e-15) and np.all(np.diff(z[top:]) <= 1e-15)
    assert z[0] == 0 and z[-1] == 0
    if prof.lift_height_m > 0:
        assert np.all(z[1:-1] > 0)
        # the foot already clears the ground when it starts to move horizontally, and
        # reaches the full lift a quarter into the transfer (rises fast)
        assert prof.height(a + (e - a) / 4) == pytest.approx(prof.lift_height_m)
        assert prof.height(e - (e - a) / 4) == pytest.approx(prof.lift_height_m)
        if a > 1e-6:
            assert prof.height(a) > 0.0
    # on flat ground the planned height is the path's z above the ground
    for x in s[::50]:
        assert prof.position(x, P0, P1, side)[2] - P0[2] == pytest.approx(prof.height(x))


def test_laterally_stretched_path():
    plain = SwingProfile(lift_height_m=0.06)
    stretched = SwingProfile(lift_height_m=0.06, stretch_m=0.05)
    a, e = stretched.transfer
    mid = 0.5 * (a + e)
    for side in (1.0, -1.0):
        dy = [
            stretched.position(s, P0, P1, side)[1] - plain.position(s, P0, P1, side)[1]
            for s in np.linspace(0, 1, 401)
        ]
        dy = np.array(dy) * side  # outward component
        assert dy.min() >= -1e-15
        assert dy.max() == pytest.approx(0.05)
        assert np.linspace(0, 1, 401)[int(np.argmax(dy))] == pytest.approx(mid, abs=0.003)
        # x and z are those of the plain path
        for s in (0.1, 0.4, mid, 0.7):
            p, q = stretched.position(s, P0, P1, side), plain.position(s, P0, P1, side)
            assert p[0] == q[0] and p[2] == q[2]
        assert stretched.lateral(a)[0] == 0.0 and stretched.lateral(e)[0] == 0.0


def test_swing_over_a_step_clears_both_heights():
    prof = SwingProfile(lift_height_m=0.05)
    lo, hi = np.array([0.0, 0.35, -0.25]), np.array([0.2, 0.35, -0.20])
    a, e = prof.transfer
    for p0, p1 in ((lo, hi), (hi, lo)):
        z = np.array([prof.position(s, p0, p1, 1.0)[2] for s in np.linspace(0, 1, 501)])
        assert z.max() == pytest.approx(-0.20 + 0.05)
        assert z.min() >= -0.25 - 1e-15
        # during the horizontal transfer's middle half the foot is above both ground levels
        for s in np.linspace(a + (e - a) / 4, e - (e - a) / 4, 50):
            assert prof.position(s, p0, p1, 1.0)[2] >= -0.20 + 0.05 - 1e-12


def test_swing_profile_from_config_and_validation():
    cfg = load_config(
        None,
        [
            "gait.lift_height_m=0.08",
            "gait.stretch_m=0.03",
            "gait.liftoff_fraction=0.1",
            "gait.touchdown_fraction=0.3",
        ],
    )
    prof = SwingProfile.from_config(cfg.gait)
    assert prof == SwingProfile(0.08, 0.1, 0.3, 0.03)
    assert prof.transfer == (0.1, 0.7)
    with pytest.raises(ValueError, match="lift_height_m"):
        SwingProfile(lift_height_m=-0.01)
    with pytest.raises(ValueError, match=r"0\.45"):
        SwingProfile(liftoff_fraction=0.5)
    with pytest.raises(ValueError, match="stretch_m"):
        SwingProfile(stretch_m=math.nan)
