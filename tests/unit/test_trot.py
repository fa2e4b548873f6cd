"""TrotController's feedforward plan: continuity, ZMP on the actual support diagonal,
feet fixed in stance, stride lengths, start from and stop into four-leg support; the
whole-robot centre of mass on the sway trajectory; the feed-forward torques against
statics and numerical dynamics built from the kinematics' own FK."""

from __future__ import annotations

import math

import numpy as np
import pytest

from titan_daemon.config import LEGS, Config, load_config
from titan_daemon.control.gravity import G
from titan_daemon.control.mass import MassModel, support_weights
from titan_daemon.control.support import line_distance
from titan_daemon.control.trot import TrotController, posture_blend, quintic

DT = 0.002


def run_plan(overrides=(), walk_s=4.0):
    cfg = load_config(None, list(overrides))
    ctl = TrotController(cfg)
    t0 = 0.5
    start = ctl.start_walk(t0)
    rest = None
    plans, faults = [], []
    t = 0.0
    while True:
        if rest is None and t >= start + walk_s:
            rest = ctl.request_stop(t)
        targets, plan, f = ctl.step(None, t)
        plans.append((plan, targets))
        faults.extend(f)
        if rest is not None and t > rest + 0.5:
            break
        t = round(t + DT, 9)
    return cfg, ctl, start, rest, plans, faults


@pytest.fixture(scope="module")
def trot():
    return run_plan()


def test_stand_targets_are_the_nominal_stance():
    cfg = load_config(None)
    ctl = TrotController(cfg)
    targets, plan, faults = ctl.step(None, 0.0)
    assert not faults and plan.mode == "stand"
    np.testing.assert_allclose(targets.q_rad, ctl.kin.nominal_q(), atol=1e-12)
    np.testing.assert_allclose(targets.qd_radps, 0.0, atol=1e-12)
    # Gravity feed-forward carries the weight: after the legs' own weight, the vertical
    # ground forces sum to m g, shared equally by the symmetric stance.
    jac = ctl.kin.jacobian(targets.q_rad)
    own = MassModel(cfg.robot).gravity_torques(targets.q_rad)
    f = np.array([np.linalg.solve(jac[i].T, targets.tau_ff_nm[i] - own[i]) for i in range(4)])
    assert f[:, 2].sum() == pytest.approx(-cfg.robot.total_mass_kg * 9.8, rel=1e-9)
    np.testing.assert_allclose(f[:, 2], f[0, 2], rtol=1e-9)
    np.testing.assert_allclose(f[:, :2], 0.0, atol=1e-9)
    # Hip yaw joints get their own (stiffer) gains.
    np.testing.assert_allclose(targets.kp[:, 0], cfg.control.hip_yaw_kp)
    np.testing.assert_allclose(targets.kp[:, 1:], cfg.control.kp)
    np.testing.assert_allclose(targets.kd[:, 0], cfg.control.hip_yaw_kd)


def test_modes_run_stand_pre_walk_post_stand(trot):
    _, ctl, _start, _rest, plans, faults = trot
    modes = [p.mode for p, _ in plans]
    seq = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]
    assert seq == ["stand", "pre_sway", "walk", "post_sway", "stand"]
    assert not ctl.walking
    assert not faults, faults[:5]


def test_body_and_feet_are_continuous_with_consistent_velocity(trot):
    _, _, _, _, plans, _ = trot
    body = np.array([p.body_m for p, _ in plans])
    vel = np.array([p.body_mps for p, _ in plans])
    feet = np.array([p.feet_m for p, _ in plans])
    # Position steps bounded by speed * dt (no jumps), velocity = derivative of position.
    assert np.abs(np.diff(body, axis=0)).max() < 0.5 * DT * 2
    assert np.abs(np.diff(feet, axis=0)).max() < 3.0 * DT
    fd = (body[2:] - body[:-2]) / (2 * DT)
    # The 3D sway's vertical velocity reverses at each support switch (documented in
    # sway.py): compare x and y everywhere, z only away from the switches.
    np.testing.assert_allclose(fd[:, :2], vel[1:-1, :2], atol=2e-3)
    # and no velocity jumps in x, y
    assert np.abs(np.diff(vel[:, :2], axis=0)).max() < 0.05


def test_zmp_lies_on_the_actual_support_diagonal_while_walking(trot):
    _, _, _, _, plans, _ = trot
    dist = [
        line_distance(p.zmp_m, p.support_diagonal[0], p.support_diagonal[1])
        for p, _ in plans
        if p.mode == "walk" and p.support_diagonal is not None
    ]
    assert len(dist) > 1000
    assert max(abs(x) for x in dist) < 1e-9


def test_support_feet_do_not_slip_and_strides_are_V_T(trot):
    cfg, _, _start, _, plans, _ = trot
    L = cfg.gait.speed_mps * cfg.gait.cycle_s
    for i, leg in enumerate(LEGS):
        touchdowns = []
        prev_support, anchor = True, plans[0][0].feet_m[i].copy()
        for p, _ in plans:
            sup = p.support[i]
            if sup and prev_support:
                np.testing.assert_allclose(p.feet_m[i], anchor, atol=1e-12, err_msg=leg)
            elif sup and not prev_support:
                anchor = p.feet_m[i].copy()
                touchdowns.append(anchor[0])
                assert abs(anchor[2]) < 1e-12
            prev_support = sup
        steps = np.diff([plans[0][0].feet_m[i][0], *touchdowns])
        first_pair = leg in ("fl", "rr")
        np.testing.assert_allclose(steps[1:], L, atol=1e-9, err_msg=leg)
        assert steps[0] == pytest.approx(L / 2 if first_pair else L, abs=1e-9), leg


def test_swing_feet_clear_the_ground(trot):
    cfg, _, _, _, plans, _ = trot
    peak = max(p.feet_m[:, 2].max() for p, _ in plans)
    assert peak == pytest.approx(cfg.gait.lift_height_m, rel=1e-6)
    for p, _ in plans:
        for i in range(4):
            if p.swing[i] is not None and 0.3 < p.swing[i] < 0.7:
                assert p.feet_m[i, 2] > 0.5 * cfg.gait.lift_height_m


def test_mean_speed_and_rest_after_stop(trot):
    cfg, _, _start, _rest, plans, _ = trot
    walk = [p for p, _ in plans if p.mode == "walk"]
    v = (walk[-1].body_m[0] - walk[0].body_m[0]) / (walk[-1].t - walk[0].t)
    assert v == pytest.approx(cfg.gait.speed_mps, rel=0.05)
    last = plans[-1][0]
    assert last.mode == "stand"
    np.testing.assert_allclose(last.body_mps, 0.0, atol=1e-12)
    # At rest the body is between its feet.
    centre = last.feet_m[:, :2].mean(axis=0)
    np.testing.assert_allclose(last.body_m[:2], centre, atol=1e-9)


def test_joint_velocity_feedforward_matches_the_position_targets(trot):
    _, _, _, _, plans, _ = trot
    q = np.array([tg.q_rad for _, tg in plans])
    qd = np.array([tg.qd_radps for _, tg in plans])
    fd = (q[2:] - q[:-2]) / (2 * DT)
    err = np.abs(fd - qd[1:-1])
    # Apart from the 3D sway's vertical velocity reversal, they agree closely.
    assert np.median(err) < 1e-3
    assert np.percentile(err, 99) < 0.05


@pytest.mark.parametrize("sway", ["lateral", "lateral_longitudinal", "none"])
def test_other_body_trajectories_walk_too(sway):
    _cfg, _, _, _, plans, faults = run_plan([f"gait.sway={sway}"], walk_s=2.0)
    assert not faults
    dist = [
        line_distance(p.zmp_m, p.support_diagonal[0], p.support_diagonal[1])
        for p, _ in plans
        if p.mode == "walk"
    ]
    if sway == "none":
        assert max(abs(x) for x in dist) > 0.01  # the straight line leaves the diagonal
    else:
        assert max(abs(x) for x in dist) < 1e-9


def test_generalized_trot_duty_065_half_cycle_sway_keeps_the_zmp_on_the_carrying_diagonal():
    """gait.sway_window = half: the sway over the whole half cycle (the default two_leg
    window is tests/unit/test_trot_generalized.py)."""
    _cfg, _, _, _, plans, faults = run_plan(
        [
            "gait.duty_factor=0.65",
            "gait.cycle_s=3.0",
            "gait.speed_mps=0.05",
            "gait.sway_window=half",
        ],
        walk_s=6.0,
    )
    assert not faults
    walk = [p for p, _ in plans if p.mode == "walk"]
    assert any(sum(p.support) == 3 for p in walk) and any(sum(p.support) == 2 for p in walk)
    for p in walk:
        th, d, legs = p.support_diagonal
        for leg in legs:
            assert p.support[LEGS.index(leg)], "the carrying diagonal is on the ground"
        assert abs(line_distance(p.zmp_m, th, d)) < 1e-9


def test_quintic_meets_its_boundary_conditions():
    p, v, a = quintic([1.0], [0.5], [0.2], [2.0], [-1.0], [0.3], 0.7, 0.0)
    assert (p[0], v[0], a[0]) == pytest.approx((1.0, 0.5, 0.2))
    p, v, a = quintic([1.0], [0.5], [0.2], [2.0], [-1.0], [0.3], 0.7, 0.7)
    assert (p[0], v[0], a[0]) == pytest.approx((2.0, -1.0, 0.3))
    q, qd = posture_blend(np.zeros(3), np.ones(3), 2.0, 1.0)
    np.testing.assert_allclose(q, 0.5)
    assert math.isclose(qd[0], 15 / 16 * 2 / 2.0 * 1.0, rel_tol=1e-9)


# ----------------------------------------------------------------------------- masses

CFG = Config()
MASS = MassModel(CFG.robot)


def link_midpoints(kin, q):
    """Link mass points from the kinematics' own joint positions (independent of
    MassModel): the middle of j1-j2, j2-j3 and j3-sole."""
    j = kin.joint_positions(q)  # (..., 4, 4, 3)
    return 0.5 * (j[..., :-1, :] + j[..., 1:, :])


def random_q(rng, n=None):
    kin = TrotController(CFG).kin
    feet = kin.nominal_feet() + rng.uniform(-0.05, 0.05, size=(() if n is None else (n,)) + (4, 3))
    return kin, kin.ik(feet).q_rad


def test_mass_model_points_jacobians_and_com_follow_the_kinematics():
    rng = np.random.default_rng(1)
    kin, q = random_q(rng, 20)
    pts = MASS.link_points(q)
    np.testing.assert_allclose(pts, link_midpoints(kin, q), atol=1e-12)
    # Jacobians against central differences of the link points
    jac = MASS.link_jacobians(q)
    h = 1e-6
    for k in range(3):
        dq = np.zeros_like(q)
        dq[..., k] = h
        fd = (MASS.link_points(q + dq) - MASS.link_points(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[..., k], fd, atol=1e-8)
    r = CFG.robot
    masses = np.array([r.hip_yaw_mass_kg, r.thigh_mass_kg, r.shank_mass_kg])
    com = (link_midpoints(kin, q) * masses[:, None]).sum(axis=(-3, -2)) / r.total_mass_kg
    np.testing.assert_allclose(MASS.com_offset(q), com, atol=1e-12)


def test_gravity_torques_are_the_gradient_of_the_legs_potential_energy():
    rng = np.random.default_rng(2)
    kin, q = random_q(rng)
    r = CFG.robot
    masses = np.array([r.hip_yaw_mass_kg, r.thigh_mass_kg, r.shank_mass_kg])

    def potential(qq):  # per leg, J
        return G * (link_midpoints(kin, qq)[..., 2] * masses).sum(axis=-1)

    h = 1e-6
    grad = np.zeros((4, 3))
    for k in range(3):
        dq = np.zeros((4, 3))
        dq[:, k] = h
        grad[:, k] = (potential(q + dq) - potential(q - dq)) / (2 * h)
    np.testing.assert_allclose(MASS.gravity_torques(q), grad, atol=1e-7)
    # the batch path gives the same numbers as the scalar one
    np.testing.assert_allclose(MASS.gravity_torques(q[None])[0], MASS.gravity_torques(q))


def test_support_weights_put_the_centre_of_pressure_on_the_zmp():
    a, b = (0.2, -0.35), (-0.2, 0.35)
    w = support_weights([a, b], (0.1, -0.175))  # a quarter of the way from a to b
    assert w == pytest.approx([0.75, 0.25])
    assert support_weights([a, b], (1.0, -2.0)) == pytest.approx([1.0, 0.0])  # clamped
    tri = [(0.2, 0.35), (0.2, -0.35), (-0.2, 0.35)]
    z = (0.05, 0.1)
    w3 = support_weights(tri, z)
    ref = np.linalg.solve(np.vstack([np.ones(3), np.array(tri).T]), [1.0, *z])
    np.testing.assert_allclose(w3, ref, atol=1e-12)
    quad = [(0.2, 0.35), (0.2, -0.35), (-0.2, 0.35), (-0.2, -0.35)]
    w4 = np.array(support_weights(quad, (0.03, -0.05)))
    assert w4.sum() == pytest.approx(1.0) and (w4 >= 0).all()
    np.testing.assert_allclose(w4 @ np.array(quad), (0.03, -0.05), atol=1e-12)
    w_out = np.array(support_weights(quad, (0.5, 0.0)))  # ahead of the polygon
    assert w_out.sum() == pytest.approx(1.0) and (w_out >= 0).all()
    assert support_weights([(0.0, 0.0)], (1.0, 1.0)) == [1.0]


# ----------------------------------------------------------------------------- plan


def test_the_whole_robot_centre_of_mass_follows_the_sway(trot):
    """sway_point = com: the CoM of body and legs, computed from the planned feet with
    the kinematics' FK (not the controller's mass model), is the planned CoM, and the
    ZMP of that CoM (numerical second derivative) is on the support diagonal."""
    cfg, ctl, _, _, plans, _ = trot
    r = cfg.robot
    masses = np.array([r.hip_yaw_mass_kg, r.thigh_mass_kg, r.shank_mass_kg])
    walk = [p for p, _ in plans if p.mode == "walk"]
    feet_b = np.array([p.feet_m - p.body_m for p in walk])
    q = ctl.kin.ik(feet_b).q_rad
    legs = (link_midpoints(ctl.kin, q) * masses[:, None]).sum(axis=(-3, -2))
    body = np.array([p.body_m for p in walk])
    com = body + legs / r.total_mass_kg
    planned = np.array([p.com_m for p in walk])
    # (microns: the table interpolates C1, and the vertical sway reverses at the switches)
    np.testing.assert_allclose(com, planned, atol=5e-6)
    # The body really moves against the legs: the offset varies by centimetres.
    assert np.ptp(body[:, 0] - planned[:, 0]) > 0.01
    m = 3  # a 6 ms stencil: the table's C1 interpolation leaves sub-micron kinks per tick
    acc = (com[2 * m :] - 2 * com[m:-m] + com[: -2 * m]) / (m * DT) ** 2
    dist = []
    for k, p in enumerate(walk[m:-m], start=m):
        half = p.gait.half_time_s
        if not (0.01 < half < 0.49) or sum(p.support) != 2:  # away from the switches
            continue
        c, a = com[k], acc[k - m]
        zmp = c[:2] - c[2] / (G + a[2]) * a[:2]
        dist.append(line_distance(zmp, *p.support_diagonal[:2]))
    assert len(dist) > 500
    assert max(abs(x) for x in dist) < 1e-3


def test_sway_point_body_puts_the_body_centre_on_the_sway():
    _cfg, _ctl, _, _, plans, _ = run_plan(["gait.sway_point=body"], walk_s=2.0)
    for p, _ in plans:
        np.testing.assert_allclose(p.com_m, p.body_m, atol=1e-12)
    # and the body then moves as the point mass of the paper: its ZMP on the diagonal
    for p, _ in plans:
        if p.mode == "walk":
            th, d, _legs = p.support_diagonal
            assert abs(line_distance(p.zmp_m, th, d)) < 1e-9


def test_the_walk_is_periodic_after_its_first_half_cycle(trot):
    cfg, _ctl, start, _, _, _ = trot
    T = cfg.gait.cycle_s
    fresh = TrotController(cfg)  # the fixture's controller has stopped: plan a new walk
    assert fresh.start_walk(0.5) == start
    stride = cfg.gait.speed_mps * T
    for t in np.linspace(start + 0.5 * T, start + 1.5 * T, 37):
        a, b = fresh.plan(float(t)), fresh.plan(float(t + T))
        np.testing.assert_allclose(b.body_m - a.body_m, (stride, 0.0, 0.0), atol=1e-9)
        np.testing.assert_allclose(b.body_mps, a.body_mps, atol=1e-9)


# ----------------------------------------------------------------------------- torques


def walking_tick(overrides=(), half_time=0.25):
    cfg = load_config(None, list(overrides))
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.0)
    t = start + 2 * cfg.gait.cycle_s + half_time  # pair fl, rr swings, fr, rl support
    return cfg, ctl, t


def test_static_feedforward_is_j_transpose_of_the_lever_rule_forces():
    cfg, ctl, t = walking_tick(["control.dynamic_feedforward=false"])
    targets, plan, faults = ctl.step(None, t)
    assert not faults and sum(plan.support) == 2
    q = targets.q_rad
    sup = [i for i in range(4) if plan.support[i]]
    shares = support_weights(plan.feet_m[sup, :2], plan.zmp_m)
    f = np.zeros((4, 3))
    for i, s in zip(sup, shares, strict=True):
        f[i, 2] = -s * cfg.robot.total_mass_kg * G
    ref = ctl.kin.joint_torques(q, f) + MassModel(cfg.robot).gravity_torques(q)
    np.testing.assert_allclose(targets.tau_ff_nm, ref, atol=1e-9)
    # joint rates: the kinematics' damped least squares of the relative foot velocities
    ref_qd = ctl.kin.joint_velocities(q, plan.feet_mps - plan.body_mps)
    np.testing.assert_allclose(targets.qd_radps, ref_qd, atol=1e-12)
    # and the load of the two support legs puts the centre of pressure on the diagonal
    cop = shares[0] * plan.feet_m[sup[0], :2] + shares[1] * plan.feet_m[sup[1], :2]
    assert abs(line_distance(cop, *plan.support_diagonal[:2])) < 1e-9
    off = load_config(None, ["control.gravity_feedforward=false"])
    np.testing.assert_allclose(TrotController(off).step(None, 0.0)[0].tau_ff_nm, 0.0)


def test_dynamic_feedforward_matches_numerical_inverse_dynamics():
    """The dynamic part of the torque: support legs carry M times the planned CoM
    acceleration, and every leg's links are accelerated along the plan. Reference: the
    plan differentiated numerically in time, link points from the kinematics' FK."""
    cfg, ctl, t = walking_tick(half_time=0.1)  # early in the swing: large accelerations
    static = TrotController(load_config(None, ["control.dynamic_feedforward=false"]))
    static.start_walk(0.0)
    targets, plan, _ = ctl.step(None, t)
    dtau = targets.tau_ff_nm - static.step(None, t)[0].tau_ff_nm
    r = cfg.robot
    masses = np.array([r.hip_yaw_mass_kg, r.thigh_mass_kg, r.shank_mass_kg])
    h = 1e-3

    def world_links(tt):
        p = ctl.plan(tt)
        q = ctl.kin.ik(p.feet_m - p.body_m).q_rad
        return p.body_m + link_midpoints(ctl.kin, q), q

    (lm, _), (l0, q0), (lp, _) = world_links(t - h), world_links(t), world_links(t + h)
    acc = (lp - 2 * l0 + lm) / h**2  # (4, 3 links, 3)
    jac = MASS.link_jacobians(q0)
    inertia = np.einsum("ilxj,l,ilx->ij", jac, masses, acc)
    f = np.zeros((4, 3))
    sup = [i for i in range(4) if plan.support[i]]
    for i, s in zip(sup, support_weights(plan.feet_m[sup, :2], plan.zmp_m), strict=True):
        f[i] = -s * r.total_mass_kg * np.asarray(plan.com_acc)
    ref = inertia + ctl.kin.joint_torques(q0, f)
    swing = [i for i in range(4) if not plan.support[i]]
    assert np.abs(dtau[swing]).max() > 0.4  # the swing legs' inertia is felt, N m
    # The controller differentiates on its T/200 table grid (5 ms here), the reference
    # with 1 ms steps: they agree to 0.1 N m (torques up to 1.4 N m here).
    np.testing.assert_allclose(dtau, ref, atol=0.1)


@pytest.mark.parametrize("t0", [0.0, 2.85, 2.303194829291645, 4.3360000000001, 1.0003])
def test_walks_started_at_any_time_keep_feet_and_body_continuous(t0):
    """Regression: a separate swings-done count disagreed with the gait state by rounding
    at a touch-down for some start times (t0 = 2.85 among them), making a foot target jump
    by a stride and the body's planned acceleration reach ~1000 m/s^2."""
    ctl = TrotController(load_config(None))
    start = ctl.start_walk(t0)
    rest = None
    t, prev = t0, None
    max_acc = max_step = 0.0
    while rest is None or t <= rest + 0.2:
        if rest is None and t >= start + 2.37:
            rest = ctl.request_stop(t)
        _, plan, faults = ctl.step(None, t)
        assert not faults
        max_acc = max(max_acc, float(np.abs(plan.body_acc).max()))
        if prev is not None:
            max_step = max(max_step, float(np.abs(plan.feet_m - prev).max()))
        prev = plan.feet_m.copy()
        t += DT
    assert max_acc < 10.0
    assert max_step < 3.0 * DT
