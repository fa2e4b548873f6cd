"""The intermittent trot's body motion (TrotController, gait.pattern = intermittent).

Each half cycle: two-leg support, in which the centre of mass follows the sway
trajectory built for that phase's length (the ZMP on the support diagonal), then
four-leg support, in which a quintic shifts it onto the next diagonal's sway. Checked
against references that do not come from the plan's own bookkeeping: the support line
through the planned soles, the convex hull of the four soles, finite differences of
the planned positions, and V T per cycle.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from titan_daemon.config import LEGS, load_config
from titan_daemon.control.support import line_distance, polygon_margin, support_line
from titan_daemon.control.trot import TrotController

DT = 0.002
BETA = 0.65


def plan_walk(overrides=(), walk_s=4.0):
    cfg = load_config(None, ["gait.pattern=intermittent", f"gait.duty_factor={BETA}", *overrides])
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.5)
    rest = None
    out, faults = [], []
    t = 0.0
    while True:
        if rest is None and t >= start + walk_s:
            rest = ctl.request_stop(t)
        _targets, plan, f = ctl.step(None, t)
        out.append(plan)
        faults.extend(f)
        if rest is not None and t > rest + 0.3:
            break
        t = round(t + DT, 9)
    return cfg, ctl, start, out, faults


@pytest.fixture(scope="module")
def walk():
    return plan_walk()


@pytest.fixture(scope="module")
def planner():
    """A walk that does not stop: (cfg, controller, start of the first support phase)."""
    cfg = load_config(None, ["gait.pattern=intermittent", f"gait.duty_factor={BETA}"])
    ctl = TrotController(cfg)
    return cfg, ctl, ctl.start_walk(0.5)


def _boundaries(cfg, start, n_cycles):
    """Every support change of the intermittent schedule: lift-off at k T/2, touch-down
    (1 - beta) T later."""
    T, beta = cfg.gait.cycle_s, cfg.gait.duty_factor
    out = []
    for k in range(2 * n_cycles):
        out += [start + k * T / 2, start + k * T / 2 + (1 - beta) * T]
    return out


def test_the_walk_has_two_and_four_leg_phases_and_ends_at_rest(walk):
    _, ctl, _, plans, faults = walk
    assert not faults, faults[:3]
    modes = [p.mode for p in plans]
    seq = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]
    assert seq == ["stand", "pre_sway", "walk", "post_sway", "stand"]
    walking = [p for p in plans if p.mode == "walk"]
    n = np.array([sum(p.support) for p in walking])
    assert set(n.tolist()) == {2, 4}  # never three legs: the pair swings together
    assert np.mean(n == 4) == pytest.approx(2 * (BETA - 0.5), abs=0.02)
    assert all((p.support_diagonal is None) == (sum(p.support) == 4) for p in walking)
    assert not ctl.walking
    np.testing.assert_allclose(plans[-1].body_mps, 0.0, atol=1e-12)


def test_body_and_com_are_continuous_at_every_phase_boundary(planner):
    cfg, ctl, start = planner
    eps = 1e-7
    for tb in _boundaries(cfg, start, 3):
        a, b = ctl.plan(tb - eps), ctl.plan(tb + eps)
        assert sum(a.support) != sum(b.support), "a support change"
        # C1 in the body centre everywhere, from the pre-sway on
        np.testing.assert_allclose(a.body_m, b.body_m, atol=1e-6)
        np.testing.assert_allclose(a.body_mps, b.body_mps, atol=1e-3)
        if tb == start:  # the four-leg pre-sway reports the body's rates for the CoM's
            continue
        # C2 in the centre of mass (the planned point) between the walk's phases
        np.testing.assert_allclose(a.com_m, b.com_m, atol=1e-6)
        np.testing.assert_allclose(a.com_mps, b.com_mps, atol=1e-5)
        np.testing.assert_allclose(a.com_acc, b.com_acc, atol=1e-3)


def test_planned_velocity_is_the_derivative_of_the_planned_position(walk):
    _, _, _, plans, _ = walk
    walking = [p for p in plans if p.mode == "walk"]
    com = np.array([p.com_m for p in walking])
    vel = np.array([p.com_mps for p in walking])
    acc = np.array([p.com_acc for p in walking])
    fd_v = (com[2:] - com[:-2]) / (2 * DT)
    fd_a = (vel[2:] - vel[:-2]) / (2 * DT)
    np.testing.assert_allclose(fd_v, vel[1:-1], atol=2e-4)
    # C2, not C3: the jerk jumps at the phase boundaries (by up to ~100 m/s^3), which a
    # central difference over 2 DT sees as DT/2 of it.
    np.testing.assert_allclose(fd_a, acc[1:-1], atol=0.15)
    body = np.array([p.body_m for p in plans])
    assert np.abs(np.diff(body, axis=0)).max() < 0.5 * DT * 2  # no jumps anywhere


def test_zmp_is_on_the_line_between_the_two_support_soles(walk):
    _, _, _, plans, _ = walk
    n = 0
    for p in plans:
        if p.mode != "walk" or sum(p.support) != 2:
            continue
        i, j = (k for k in range(4) if p.support[k])
        a, b = p.feet_m[i, :2], p.feet_m[j, :2]
        theta, d = support_line(a, b)
        assert abs(line_distance(p.zmp_m, theta, d)) < 1e-9
        # between the two soles, and the centre of mass near the line: the sway takes it
        # up to ~3 cm off (to the other side of the ZMP) at the ends of the phase
        s = float(np.dot(p.zmp_m - a, b - a) / np.dot(b - a, b - a))
        assert 0.2 < s < 0.8
        assert abs(line_distance(p.com_m[:2], theta, d)) < 0.03
        n += 1
    assert n > 500


def test_com_and_zmp_stay_inside_the_four_soles_in_four_leg_support(walk):
    _, _, _, plans, _ = walk
    four = [p for p in plans if p.mode == "walk" and sum(p.support) == 4]
    assert len(four) > 100
    for p in four:
        feet = p.feet_m[:, :2]
        assert polygon_margin(p.com_m[:2], feet) > 0.05
        assert polygon_margin(p.zmp_m, feet) > 0.03


def test_distance_per_cycle_is_speed_times_cycle(planner):
    cfg, ctl, start = planner
    T, V, beta = cfg.gait.cycle_s, cfg.gait.speed_mps, cfg.gait.duty_factor
    x = [ctl.plan(start + k * T).com_m[0] for k in range(4)]
    np.testing.assert_allclose(np.diff(x), V * T, atol=1e-9)
    # the four-leg shift advances at the mean speed too: V (beta - 1/2) T per phase
    t2 = start + T + (1 - beta) * T
    dx = ctl.plan(start + 1.5 * T).com_m[0] - ctl.plan(t2).com_m[0]
    assert dx == pytest.approx(V * (beta - 0.5) * T, abs=1e-9)


def test_pairs_land_together_with_strides_of_V_T(walk):
    cfg, _, _, plans, _ = walk
    L = cfg.gait.speed_mps * cfg.gait.cycle_s
    landings = {leg: [] for leg in LEGS}
    for prev, p in itertools.pairwise(plans):
        for i, leg in enumerate(LEGS):
            if p.support[i] and not prev.support[i]:
                landings[leg].append((round(p.t, 6), p.feet_m[i, 0]))
    for a, b in (("fl", "rr"), ("fr", "rl")):
        assert [t for t, _ in landings[a]] == [t for t, _ in landings[b]]
    for leg in LEGS:
        xs = [x for _, x in landings[leg]]
        np.testing.assert_allclose(np.diff(xs), L, atol=1e-9, err_msg=leg)


def test_duty_factor_one_half_is_the_trot():
    """No four-leg phase at beta = 0.5: the intermittent plan is the generalized one."""
    plans = {}
    for pattern in ("generalized", "intermittent"):
        ctl = TrotController(load_config(None, [f"gait.pattern={pattern}"]))
        start = ctl.start_walk(0.0)
        plans[pattern] = [ctl.step(None, start + k * 0.013)[0].q_rad for k in range(200)]
    np.testing.assert_array_equal(plans["generalized"], plans["intermittent"])


@pytest.mark.parametrize("sway", ["lateral", "lateral_longitudinal", "none"])
def test_other_sways_walk_the_intermittent_trot(sway):
    cfg, _, start, plans, faults = plan_walk([f"gait.sway={sway}"], walk_s=2.0)
    assert not faults
    T, V = cfg.gait.cycle_s, cfg.gait.speed_mps
    com_x = {round(p.t, 6): p.com_m[0] for p in plans}
    x = [com_x[round(start + k * T, 6)] for k in range(3)]
    np.testing.assert_allclose(np.diff(x), V * T, atol=1e-9)
    body = np.array([p.body_m for p in plans])
    assert np.abs(np.diff(body, axis=0)).max() < 0.5 * DT * 2


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_closed_loop_intermittent_flat_trot_walks():
    from titan_daemon.lockstep.scenario import run_scenario

    cfg = load_config(None, ["gait.pattern=intermittent", f"gait.duty_factor={BETA}"])
    r = run_scenario(cfg, "flat-trot", duration_s=6.0)
    assert not r["fell"]
    assert r["distance_ratio"] >= 0.9
    assert r["swing_contacts"] == 0
    assert r["ik_faults"] == 0
