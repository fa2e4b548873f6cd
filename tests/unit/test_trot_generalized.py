"""The generalized trot's body motion (TrotController, gait.pattern = generalized, duty
factor above 0.5, ``gait.sway_window = two_leg``).

Each half cycle: three-leg support while the first leg of the stepping pair swings, two-leg
support on the other diagonal, three-leg support again. The centre of mass follows the sway
trajectory built for the two-leg window only (the ZMP on the support diagonal), and a
quintic shifts it between the diagonals through the three-leg phases, where the ZMP moves
into the support triangle. Checked against references that do not come from the plan's
bookkeeping: the support line through the planned soles, the triangle of the three planned
support soles, finite differences of the planned positions.
"""

from __future__ import annotations

import numpy as np
import pytest

from titan_daemon.config import load_config
from titan_daemon.control.support import line_distance, polygon_margin, support_line
from titan_daemon.control.trot import TrotController

DT = 0.002
SETTINGS = [(0.65, 3.0), (0.55, 1.0), (0.7, 1.5)]  # (duty factor, cycle s)


def _walk(beta: float, T: float, window: str = "two_leg", cycles: int = 3):
    cfg = load_config(
        None,
        [
            f"gait.duty_factor={beta}",
            f"gait.cycle_s={T}",
            "gait.speed_mps=0.07",
            f"gait.sway_window={window}",
        ],
    )
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.5)
    out = []
    t = start
    while t < start + cycles * T:
        targets, plan, _ = ctl.step(None, t)
        out.append((targets, plan))
        t = round(t + DT, 9)
    return cfg, out


def _three_leg_margins(plans, beta, T):
    """(time into the three-leg phase, ZMP margin) of every three-leg sample."""
    rows, prev, since = [], None, 0.0
    for _, p in plans:
        if sum(p.support) == 3:
            if p.support != prev:
                since = p.t
            tri = p.feet_m[[k for k in range(4) if p.support[k]], :2]
            rows.append((p.t - since, polygon_margin(p.zmp_m, tri)))
        prev = p.support
    return rows


@pytest.fixture(scope="module", params=SETTINGS, ids=lambda s: f"beta{s[0]}-T{s[1]}")
def walk(request):
    beta, T = request.param
    return beta, T, *_walk(beta, T)


def test_zmp_is_on_the_support_line_in_two_leg_support(walk):
    _, _, _, plans = walk
    n = 0
    for _, p in plans:
        if sum(p.support) != 2:
            continue
        a, b = (p.feet_m[k, :2] for k in range(4) if p.support[k])
        theta, d = support_line(a, b)
        assert abs(line_distance(p.zmp_m, theta, d)) < 1e-9
        n += 1
    assert n > 100


def test_zmp_moves_into_the_support_triangle_in_three_leg_support(walk):
    """Never outside the triangle; at the middle of each three-leg phase more than 1.5 cm
    inside it (with the sway over the whole half cycle it stays on the diagonal, an edge
    of the triangle: see the next test)."""
    beta, T, _, plans = walk
    rows = _three_leg_margins(plans, beta, T)
    delta = (beta - 0.5) * T
    assert min(m for _, m in rows) > -1e-6
    mid = [m for s, m in rows if abs(s - delta / 2) < DT]
    assert len(mid) >= 4 and min(mid) > 0.015


def test_the_whole_half_cycle_sway_keeps_the_zmp_on_the_triangle_edge():
    _, plans = _walk(0.65, 3.0, window="half", cycles=2)
    rows = _three_leg_margins(plans, 0.65, 3.0)
    assert max(m for _, m in rows) < 1e-6


def test_planned_motion_is_continuous(walk):
    """Velocity is the derivative of position everywhere, and position, velocity and
    acceleration do not jump at any support change (the shift's quintics join the sway
    in all three)."""
    beta, T, cfg, plans = walk
    com = np.array([p.com_m for _, p in plans])
    vel = np.array([p.com_mps for _, p in plans])
    fd_v = (com[2:] - com[:-2]) / (2 * DT)
    assert np.max(np.abs(fd_v - vel[1:-1])) < 2e-3
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.5)
    delta = (beta - 0.5) * T  # lift-off of the rear leg of a pair after the front one
    changes = [start + k * T / 2 + u for k in range(1, 5) for u in (0.0, delta, (1 - beta) * T)]
    assert len(changes) >= 8
    eps = 1e-7
    for t in changes:
        before, after = ctl.plan(t - eps), ctl.plan(t + eps)
        for key, tol in (("com_m", 1e-5), ("com_mps", 1e-4), ("com_acc", 1e-2)):
            jump = np.abs(getattr(after, key) - getattr(before, key))
            assert np.max(jump) < tol, (t - start, key, jump)


def test_feedforward_torque_of_the_two_leg_window_is_far_below_the_half_cycle_sway():
    """Duty 0.65, T 3 s: the sway over the whole half cycle swings the CoM by several
    centimetres towards a support leg and asks its knee for about 20.7 N m; over the two-leg
    window the peak feedforward torque is under 14 N m."""
    two = max(float(np.max(np.abs(tg.tau_ff_nm))) for tg, _ in _walk(0.65, 3.0, cycles=2)[1])
    half = max(
        float(np.max(np.abs(tg.tau_ff_nm))) for tg, _ in _walk(0.65, 3.0, "half", cycles=2)[1]
    )
    assert two < 14.0 < 19.0 < half


def test_the_pre_sway_of_a_long_cycle_stays_near_the_stance():
    """Duty 0.5, T 10 s (the paper's step experiment): the pre-sway lasts
    gait.transition_max_s, and the body stays within the sway's own lateral range (a
    quintic over the whole cycle reached 0.36 m sideways)."""
    cfg = load_config(None, ["gait.cycle_s=10", "gait.speed_mps=0.01"])
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.0)
    assert start == pytest.approx(cfg.gait.transition_max_s)
    ys = [ctl.plan(t).body_m[1] for t in np.linspace(0.0, start + 10.0, 800)]
    pre = [ctl.plan(t).body_m[1] for t in np.linspace(0.0, start, 200)]
    assert max(abs(y) for y in pre) <= max(abs(y) for y in ys) + 1e-9 < 0.06
