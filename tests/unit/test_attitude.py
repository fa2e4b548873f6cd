"""Attitude control of Sec. 3 / Appendix A (titan_daemon/control/attitude.py).

Independent references: MuJoCo models of the same planar links (accelerations, mass
matrix, potential energy), the paper's own Eq. 33/34, a hand-derived linearisation of
model (b), energy conservation, scipy's Riccati solver, python-control's simulation,
scipy's rotations, and a planar plant closed around the runtime feedback.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are
from scipy.spatial.transform import Rotation

from titan_daemon.config import LEGS, Config, load_config
from titan_daemon.control import attitude as at
from titan_daemon.control import attitude_model as am
from titan_daemon.control.gravity import G
from titan_daemon.control.plan import NoFeedback, Plan, RobotState
from titan_daemon.control.support import tilt_about_diagonal
from titan_daemon.control.trot import TrotController

# The runtime tests below check the regulators on the free-pivot planar models, which
# have no soles: the feedback's band (attitude.feedback_band_deg) is off for them and
# tested on its own (test_feedback_band_*); (b) is its tilt LQR and the soles follow the
# plan (the measured-support options are tests/unit/test_attitude_com.py's).
CFG = dataclasses.replace(
    Config(),
    attitude=dataclasses.replace(
        Config().attitude, feedback_band_deg=0.0, translation_input="tilt", touchdown="plan"
    ),
)
THETA = math.atan2(CFG.robot.foot_x_m, CFG.robot.foot_y_m)  # the fr-rl diagonal


@pytest.fixture(scope="module")
def regs() -> dict[str, am.Regulator]:
    return at.cached_designs(CFG)


@pytest.fixture(scope="module")
def models(regs) -> dict[str, am.ThreeLinkModel]:
    return {m: r.model for m, r in regs.items()}


# ----------------------------------------------------------------------------- MuJoCo


def _inertial(body: am.PlanarBody, pos) -> str:
    # Only the y moment matters for motion in the x-z plane; equal moments keep MuJoCo's
    # triangle inequality satisfied.
    i = max(body.inertia_kgm2, 1e-9)
    return (
        f'<inertial pos="{pos[0]!r} 0 {pos[1]!r}" mass="{body.mass_kg!r}" '
        f'diaginertia="{i!r} {i!r} {i!r}"/>'
    )


def _mujoco(model: am.ThreeLinkModel):
    """The planar model as MJCF: x = n, z = z, hinges about +y (positive = towards +x)."""
    groups = ""
    for k, grp in enumerate(model.groups):
        if model.joint == "revolute":
            joint = f'<joint name="q2_{k}" type="hinge" axis="0 1 0"/>'
        else:
            joint = f'<joint name="q2_{k}" type="slide" axis="1 0 0"/>'
        p = grp.pivot_m
        groups += (
            f'<body name="g{k}" pos="{p[0]!r} 0 {p[1]!r}">{joint}'
            f"{_inertial(grp.body, grp.body.com_m)}</body>"
        )
    xml = f"""
    <mujoco>
      <option gravity="0 0 {-model.g!r}" timestep="0.001">
        <flag contact="disable" energy="enable"/>
      </option>
      <worldbody>
        <body name="link1">
          <joint name="phi1" type="hinge" axis="0 1 0"/>
          {_inertial(model.link1, model.link1.com_m)}
          {groups}
        </body>
      </worldbody>
    </mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    return m, mujoco.MjData(m)


def _reduced(m, d, model, q, qd, u):
    """MuJoCo's mass matrix, right-hand side and potential reduced to (phi1, q2): all
    distal joints share q2 (q = T q_r)."""
    n = 1 + model.n_actuators
    T = np.zeros((n, 2))
    T[0, 0] = 1.0
    T[1:, 1] = 1.0
    d.qpos[:] = T @ np.asarray(q, float)
    d.qvel[:] = T @ np.asarray(qd, float)
    d.qfrc_applied[:] = 0.0
    d.qfrc_applied[1:] = u
    mujoco.mj_forward(m, d)
    full = np.zeros((n, n))
    mujoco.mj_fullM(m, d, full)  # MuJoCo 4 signature (m, d, dst)
    mr = T.T @ full @ T
    rhs = T.T @ (d.qfrc_applied - d.qfrc_bias)
    return mr, rhs, float(d.energy[0])


@pytest.mark.parametrize("method", am.METHODS)
def test_nonlinear_accelerations_match_mujoco(models, method):
    model = models[method]
    m, d = _mujoco(model)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-0.6, 0.6, 2)
        qd = rng.uniform(-3.0, 3.0, 2)
        if model.joint == "prismatic":
            q[1] *= 0.2
        u = rng.uniform(-1.0, 1.0) * model.u_max
        mr, rhs, _ = _reduced(m, d, model, q, qd, u)
        want = np.linalg.solve(mr, rhs)
        got = model.accel((q[0], q[1], qd[0], qd[1]), u)
        assert np.allclose(got, want, rtol=1e-7, atol=1e-7 * np.max(np.abs(want))), (q, qd, u)
        assert np.allclose(model.mass_matrix(q[1]), mr, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("method", am.METHODS)
def test_linearisation_matches_mujoco_mass_matrix_and_potential(models, method):
    model = models[method]
    m, d = _mujoco(model)
    A, B = model.linearise()
    m0, _, _ = _reduced(m, d, model, (0.0, 0.0), (0.0, 0.0), 0.0)

    def V(q):
        return _reduced(m, d, model, q, (0.0, 0.0), 0.0)[2]

    # Hessian of MuJoCo's potential energy by central differences
    h = 1e-3
    H = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            H[i, j] = (V(ei + ej) - V(ei - ej) - V(-ei + ej) + V(-ei - ej)) / (4 * h * h)
    lower = -np.linalg.solve(m0, H)
    binp = np.linalg.solve(m0, np.array([0.0, model.n_actuators]))
    idx = [1, 3]  # rows of the accelerations in (phi1, phi1d, c, cd)
    scale = np.max(np.abs(lower))
    assert np.allclose(A[np.ix_(idx, [0, 2])], lower, rtol=1e-5, atol=1e-6 * scale)
    assert np.allclose(A[np.ix_(idx, [1, 3])], 0.0, atol=1e-9)  # no damping at rest
    assert np.allclose(A[[0, 2]], [[0, 1, 0, 0], [0, 0, 0, 1]], atol=1e-12)
    assert np.allclose(B[idx, 0], binp, rtol=1e-6)
    assert np.allclose(B[[0, 2], 0], 0.0)
    # and the potential itself (MuJoCo's zero is the origin, as ours)
    for q in ((0.3, -0.4), (-0.2, 0.1)):
        assert model.potential(q) == pytest.approx(V(q), rel=1e-9, abs=1e-9)


def test_model_a_with_lumped_masses_is_eq_33_34():
    """Eq. 33/34: m1 at l1/2, the rest lumped at l1 on the joint."""
    m1, i1, l1, mtop, j2, g = 4.0, 0.03, 0.25, 15.0, 0.6, 9.8
    model = am.ThreeLinkModel(
        method="a",
        joint="revolute",
        link1=am.PlanarBody(m1, (0.0, l1 / 2), i1),
        groups=(am.DistalGroup((0.0, l1), am.PlanarBody(mtop, (0.0, 0.0), j2)),),
        u_max=10.0,
        g=g,
    )
    A, B = model.linearise()
    # paper's m2 + 2 m3 = mtop: (m1 + 4 m2 + 8 m3) / 4 = m1/4 + mtop, (m1 + 2m2 + 4m3)/2
    denom = i1 + (m1 / 4 + mtop) * l1**2
    grav = g * l1 * (m1 / 2 + mtop)
    assert A[1, 0] == pytest.approx(grav / denom, rel=1e-6)  # Eq. 33, M = 0
    assert B[1, 0] == pytest.approx(-1.0 / denom, rel=1e-6)  # Eq. 33
    assert A[3, 0] == pytest.approx(-grav / denom, rel=1e-6)  # Eq. 34: phi2dd = M/J - phi1dd
    assert B[3, 0] == pytest.approx(1.0 / j2 + 1.0 / denom, rel=1e-6)


def test_model_b_linearisation_matches_hand_derivation(models):
    model = models["b"]
    l1, grp = model.link1, model.groups[0]
    m1, (a1, b1), i1 = l1.mass_kg, l1.com_m, l1.inertia_kgm2
    m, (a, b), ib = grp.body.mass_kg, grp.body.com_m, grp.body.inertia_kgm2
    p, h = grp.pivot_m
    g = model.g
    # T = 1/2 (I1 + m1|c1|^2 + I + m|s|^2) phid^2 + m (h + b) phid xd + 1/2 m xd^2
    m0 = np.array(
        [
            [i1 + m1 * (a1**2 + b1**2) + ib + m * ((p + a) ** 2 + (h + b) ** 2), m * (h + b)],
            [m * (h + b), m],
        ]
    )
    # V = g (m1 z1 + m z), z = -(p + x + a) sin phi + (h + b) cos phi
    hess = -g * np.array([[m1 * b1 + m * (h + b), m], [m, 0.0]])
    A, B = model.linearise()
    assert np.allclose(A[np.ix_([1, 3], [0, 2])], -np.linalg.solve(m0, hess), rtol=1e-6)
    assert np.allclose(B[[1, 3], 0], np.linalg.solve(m0, [0.0, 1.0]), rtol=1e-6)


@pytest.mark.parametrize("method", am.METHODS)
@pytest.mark.parametrize("sole", [False, True])
def test_free_motion_conserves_energy(method, sole):
    cfg = load_config(None, [f"attitude.sole_moment={'true' if sole else 'false'}"])
    model = am.build_model(cfg, method)
    x0 = np.array([0.15, 0.3 if model.joint == "revolute" else 0.04, 0.4, -0.8])
    sol = solve_ivp(
        lambda _t, y: model.derivative(y, 0.0),
        (0.0, 0.6),
        x0,
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
        dense_output=True,
    )
    e = [model.energy(sol.sol(t)) for t in np.linspace(0.0, 0.6, 31)]
    scale = abs(model.gravity_stiffness_nm_per_rad)  # J per rad^2
    assert max(e) - min(e) < 1e-6 * scale


# ----------------------------------------------------------------------------- geometry


def test_geometry_mass_and_symmetry():
    geo = am.diagonal_geometry(CFG)
    assert geo.total_mass_kg == pytest.approx(CFG.robot.total_mass_kg)
    assert geo.theta_rad == pytest.approx(THETA)
    assert geo.body_centre_m == pytest.approx((0.0, CFG.robot.body_height_m))
    # the swing legs are mirror images across the vertical through the diagonal
    (pa, pb), (sa, sb) = geo.swing_pivot_m, geo.swing_sole_m
    assert pa[0] == pytest.approx(-pb[0]) and pa[1] == pytest.approx(pb[1])
    assert sa[0] == pytest.approx(-sb[0]) and sa[1] == pytest.approx(CFG.gait.lift_height_m)
    every = am.PlanarBody.combine(
        [*geo.support, geo.body, *geo.coxa, *(p for leg in geo.swing_parts for p in leg)]
    )
    assert every.com_m[0] == pytest.approx(0.0, abs=1e-12)


def test_other_diagonal_gives_the_same_model():
    a = am.build_model(CFG, "c", am.diagonal_geometry(CFG, ("fr", "rl")))
    b = am.build_model(CFG, "c", am.diagonal_geometry(CFG, ("rr", "fl")))
    for x, y in zip(a.linearise(), b.linearise(), strict=True):
        assert np.allclose(x, y, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="diagonal pair"):
        am.diagonal_geometry(CFG, ("fl", "fr"))
    with pytest.raises(ValueError, match="method"):
        am.build_model(CFG, "e")


def test_body_box_inertia_about_the_diagonal_by_integration():
    r = CFG.robot
    n = 40
    xs = (np.arange(n) + 0.5) / n - 0.5
    X, Y, Z = np.meshgrid(xs * r.body_length_m, xs * r.body_width_m, xs * r.body_thickness_m)
    e = np.array([-math.sin(THETA), math.cos(THETA), 0.0])
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    dist2 = np.sum(pts**2, axis=1) - (pts @ e) ** 2
    want = r.body_mass_kg * float(np.mean(dist2))
    geo = am.diagonal_geometry(CFG)
    assert geo.body.inertia_kgm2 == pytest.approx(want, rel=2e-3)


def test_rod_and_combine_by_point_masses():
    a, b = (0.1, 0.2), (0.4, -0.2)
    rod = am.PlanarBody.rod(2.0, a, b)
    s = (np.arange(2000) + 0.5) / 2000
    pts = np.outer(1 - s, a) + np.outer(s, b)
    com = pts.mean(axis=0)
    assert rod.com_m == pytest.approx(tuple(com))
    assert rod.inertia_kgm2 == pytest.approx(2.0 * np.mean(np.sum((pts - com) ** 2, 1)), rel=1e-5)
    other = am.PlanarBody(1.0, (-0.3, 0.0), 0.01)
    both = am.PlanarBody.combine([rod, other])
    # inertia about the origin is additive
    about0 = lambda p: p.inertia_kgm2 + p.mass_kg * (p.com_m[0] ** 2 + p.com_m[1] ** 2)  # noqa: E731
    assert about0(both) == pytest.approx(about0(rod) + about0(other))


# ----------------------------------------------------------------------------- LQR


@pytest.mark.parametrize("method", am.METHODS)
def test_lqr_gain_solves_the_riccati_equation(regs, method):
    reg = regs[method]
    S = solve_continuous_are(reg.A, reg.B, reg.Q, reg.R)
    K = np.linalg.solve(reg.R, reg.B.T @ S).ravel()
    assert np.allclose(reg.K, K, rtol=1e-6)
    assert np.all(np.linalg.eigvals(reg.closed_loop).real < 0)


def test_discrete_design_at_the_control_rate_is_close(regs):
    reg = regs["a"]
    d = am.design(reg.model, reg.Q, reg.R, dt_s=1.0 / CFG.control.rate_hz)
    assert np.allclose(d.K, reg.K, rtol=0.03)
    assert np.all(np.abs(d.poles) < 1.0)
    with pytest.raises(ValueError):
        am.design(reg.model, reg.Q, reg.R, dt_s=0.0)


def test_effort_limited_design(regs):
    """(a), (c), (d): the 5 deg start just uses the 10 N m (independently simulated);
    (b): not even a near minimum-energy regulator stays within 100 N."""
    tilt = math.radians(CFG.attitude.design_tilt_deg)
    for m in ("a", "c", "d"):
        reg = regs[m]
        assert reg.limit_met and 0.0 < reg.q_scale < 1.0
        r = am.simulate(reg, tilt, 10.0, 0.001)
        assert r.peaks()["effort"] == pytest.approx(reg.model.u_max, rel=0.01)
        plain = am.design(reg.model, *am.bryson_weights(CFG, reg.model))
        assert am.simulate(plain, tilt, 10.0, 0.001).peaks()["effort"] > reg.model.u_max
    reg = regs["b"]
    assert not reg.limit_met and reg.q_scale == 1.0
    low = am.design(reg.model, 1e-8 * reg.Q, reg.R)
    assert am.simulate(low, tilt, 30.0, 0.001).peaks()["effort"] > reg.model.u_max
    off = am.design_all(load_config(None, ["attitude.limit_effort=false"]))
    assert all(r.q_scale == 1.0 for r in off.values())


def test_paper_form_signs(regs):
    for reg in regs.values():
        k = am.paper_form(reg)
        assert k[0] > 0
        assert np.allclose(np.abs(k), np.abs(reg.K))
    assert set(am.PAPER_REGULATORS) == set(am.METHODS)
    assert am.PAPER_REGULATORS["a"].gains == (118.0, 20.0, 1.0, 1.87)


# ----------------------------------------------------------------------------- simulation


def test_linear_simulation_matches_python_control(regs):
    import control as ct

    reg = regs["c"]
    r = am.simulate(reg, math.radians(5.0), 2.0, 0.002)
    sys = ct.ss(reg.closed_loop, np.zeros((4, 1)), np.eye(4), np.zeros((4, 1)))
    ref = ct.initial_response(sys, timepts=r.t, initial_state=[math.radians(5.0), 0, 0, 0])
    assert np.allclose(r.x, ref.outputs.T, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("method", am.METHODS)
def test_nonlinear_matches_linear_for_small_angles(regs, method):
    reg = regs[method]
    phi0 = math.radians(0.02)
    lin = am.simulate(reg, phi0, 3.0)
    nl = am.simulate(reg, phi0, 3.0, nonlinear=True)
    assert not nl.saturated and nl.stopped_s is None
    for k in (0, 2):
        peak = np.max(np.abs(lin.x[:, k]))
        assert np.max(np.abs(nl.x[:, k] - lin.x[:, k])) < 0.01 * peak


def test_nonlinear_run_stops_outside_the_model_range(regs):
    r = am.simulate(regs["d"], math.radians(5.0), 3.0, nonlinear=True)
    assert r.stopped_s is not None and r.settling_time() == math.inf
    assert np.max(np.abs(r.x[:, 2])) <= math.pi + 1e-6


def test_settling_time_of_an_exponential():
    t = np.linspace(0.0, 10.0, 10001)
    x = np.zeros((t.size, 4))
    x[:, 0] = math.radians(5.0) * np.exp(-t)
    r = am.Response(t, x, np.zeros(t.size), False, False)
    assert r.settling_time() == pytest.approx(math.log(50.0), abs=2e-3)  # 2 % = 0.1 deg
    x[:, 0] = math.radians(5.0) * np.exp(-0.1 * t)
    assert am.Response(t, x, np.zeros(t.size), False, False).settling_time() == math.inf


# ----------------------------------------------------------------------------- runtime


def _plan(t, theta=THETA, heights=0.2, mode="walk", support=(False, True, True, False)):
    r = CFG.robot
    sx = np.array([1.0, 1.0, -1.0, -1.0])
    sy = np.array([1.0, -1.0, 1.0, -1.0])
    feet = np.stack([sx * r.foot_x_m, sy * r.foot_y_m, np.zeros(4)], axis=1)
    h = np.array([0.0 if s else heights for s in support])
    feet[:, 2] = h
    legs = tuple(leg for leg, s in zip(LEGS, support, strict=True) if s)
    diag = (theta, 0.0, legs) if len(legs) == 2 else None
    return Plan(
        t=t,
        mode=mode,
        body_m=np.array([0.0, 0.0, r.body_height_m]),
        body_mps=np.zeros(3),
        body_acc=np.zeros(3),
        zmp_m=np.zeros(2),
        support_diagonal=diag,
        feet_m=feet,
        feet_mps=np.zeros((4, 3)),
        support=support,
        swing=tuple(None if s else 0.5 for s in support),
        swing_height_m=h,
        gait=None,
    )


def _state(tilt, rate, theta=THETA, valid=True):
    """A body turned by ``tilt`` about the diagonal direction e (scipy's rotations)."""
    e = np.array([-math.sin(theta), math.cos(theta), 0.0])
    yaw, pitch, roll = Rotation.from_rotvec(tilt * e).as_euler("ZYX")
    q = np.zeros((4, 3))
    return RobotState(
        q,
        q,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        roll_rate_radps=rate * e[0],
        pitch_rate_radps=rate * e[1],
        attitude_valid=valid,
    )


def test_tilt_about_diagonal_is_the_rotation_angle():
    for theta in (THETA, -THETA, 0.0, 1.2):
        for tilt in (0.01, -0.05, 0.3):
            s = _state(tilt, 0.0, theta)
            got = tilt_about_diagonal(s.roll_rad, s.pitch_rad, theta)
            assert got == pytest.approx(tilt, abs=0.5 * tilt * tilt)
            first = math.cos(theta) * s.pitch_rad - math.sin(theta) * s.roll_rad
            assert got == pytest.approx(first, abs=tilt * tilt)


def _prescribed_plant_step(model, phi, phid, q2, q2d, q2dd, dt):
    """phi1 of the nonlinear model with q2(t) imposed: M11 phidd = -M12 q2dd - C1 - dV/dphi,
    C1 from finite differences of the mass matrix (semi-implicit Euler)."""
    mm = model.mass_matrix(q2)
    h = 1e-6
    dm = (model.mass_matrix(q2 + h) - model.mass_matrix(q2 - h)) / (2 * h)
    c1 = (dm[0, 0] * phid + dm[0, 1] * q2d) * q2d
    g1, _ = model.gravity((phi, q2))
    phidd = (-mm[0, 1] * q2dd - c1 - g1) / mm[0, 0]
    phid += phidd * dt
    return phi + phid * dt, phid


def _control_from_outputs(method, body_off, feet_off, fb, plan):
    """The control variable read back from the hook's outputs (not from the state)."""
    n = np.array([math.cos(THETA), math.sin(THETA), 0.0])
    lever = fb.channels[method].lever_m if method in ("c", "d") else 0.0
    if method == "b":
        return float(body_off @ n)
    if method == "c":  # fl is on the +n side of the fr-rl diagonal
        return math.asin(-feet_off[0, 2] / lever)
    if method == "d":
        return math.asin(-float(feet_off[0] @ n) / lever)
    return fb.diagnostics()["a_c"]


@pytest.mark.parametrize("method", am.METHODS)
def test_runtime_feedback_closes_the_loop_like_the_regulator(regs, method):
    """The runtime feedback at 500 Hz on the nonlinear planar plant (its control variable
    imposed by the hook's output, the tilt read through roll/pitch) follows the linear
    closed loop of its regulator."""
    fb = at.AttitudeFeedback(CFG, (method,))
    reg = regs[method]
    model = reg.model
    phi0 = math.radians(0.05)
    dt = 0.002
    ref = am.simulate(reg, phi0, 3.0, dt)
    phi, phid = phi0, 0.0
    c_hist = [0.0, 0.0]
    out = []
    for k in range(ref.t.size):
        c, cprev = c_hist[-1], c_hist[-2]
        cd = (c - cprev) / dt
        body_tilt = phi + (c if method == "a" else 0.0)
        body_rate = phid + (cd if method == "a" else 0.0)
        plan = _plan(k * dt)
        body_off, feet_off = fb.correct(_state(body_tilt, body_rate), plan)
        out.append((phi, c))
        c_new = _control_from_outputs(method, body_off, feet_off, fb, plan)
        if method != "a":
            assert c_new == pytest.approx(fb.diagnostics()[f"{method}_c"], abs=1e-12)
        cdd = (c_new - 2 * c + cprev) / (dt * dt)
        phi, phid = _prescribed_plant_step(model, phi, phid, c, cd, cdd, dt)
        c_hist.append(c_new)
    got = np.array(out)
    peak_c = np.max(np.abs(ref.x[:, 2]))
    # measured: within 1-5 % (one tick of delay and Euler steps at 500 Hz)
    assert np.max(np.abs(got[:, 0] - ref.x[:, 0])) < 0.08 * phi0
    assert np.max(np.abs(got[:, 1] - ref.x[:, 2])) < 0.08 * peak_c


def test_body_rotation_is_realised_by_turning_the_feet():
    fb = at.AttitudeFeedback(CFG, ("a",))
    for k in range(100):
        body_off, feet_off = fb.correct(_state(math.radians(3.0), 0.0), _plan(k * 0.002))
    phi2 = fb.diagnostics()["a_c"]
    assert phi2 > math.radians(0.5)  # turned towards the tilt (Fig. 13(a))
    plan = _plan(0.198)
    e = np.array([-math.sin(THETA), math.cos(THETA), 0.0])
    rel = plan.feet_m - plan.body_m
    want = Rotation.from_rotvec(-phi2 * e).apply(rel) - rel
    assert np.allclose(feet_off, want, atol=1e-12)
    assert np.allclose(body_off, 0.0)
    # body-frame targets = those of a body turned by +phi2
    assert np.allclose(rel + feet_off, Rotation.from_rotvec(phi2 * e).inv().apply(rel), atol=1e-12)


def test_swing_offsets_move_the_soles_as_the_idealised_legs(models):
    """(c): the +n sole down and the -n sole up by lever sin(phi2); (d): both across the
    diagonal by -lever sin(phi2) (the model's rotation sense: towards +n)."""
    n = np.array([math.cos(THETA), math.sin(THETA), 0.0])
    for method in ("c", "d"):
        fb = at.AttitudeFeedback(CFG, (method,))
        for k in range(60):
            _, feet_off = fb.correct(_state(math.radians(2.0), 0.0), _plan(k * 0.002))
        phi2 = fb.diagnostics()[f"{method}_c"]
        lever = models[method].sole_lever_m
        assert abs(phi2) > 0.01
        assert np.allclose(feet_off[[1, 2]], 0.0)  # support feet untouched
        fl, rr = feet_off[0], feet_off[3]
        if method == "c":
            assert fl[2] == pytest.approx(-lever * math.sin(phi2))
            assert rr[2] == pytest.approx(+lever * math.sin(phi2))
            assert np.allclose(feet_off[:, :2], 0.0)
        else:
            for f in (fl, rr):
                assert np.allclose(f, -lever * math.sin(phi2) * n)


def test_swing_feedback_only_above_the_minimum_height():
    h_min, blend = CFG.attitude.swing_min_height_m, CFG.attitude.swing_gate_blend_m
    fb = at.AttitudeFeedback(CFG, ("c",))
    for k in range(50):  # soles exactly at the threshold: nothing happens
        _, feet_off = fb.correct(_state(math.radians(2.0), 0.0), _plan(k * 0.002, heights=h_min))
    assert not fb.diagnostics()["c_active"] and np.all(feet_off == 0.0)
    # open the gate, then sweep the sole height through it: the offset fades continuously
    for k in range(50, 100):
        fb.correct(_state(math.radians(2.0), 0.0), _plan(k * 0.002))
    heights = np.linspace(h_min + 1.5 * blend, h_min - 0.5 * blend, 41)
    z = []
    for j, h in enumerate(heights):
        _, feet_off = fb.correct(_state(math.radians(2.0), 0.0), _plan(0.2 + j * 1e-4, heights=h))
        z.append(feet_off[0, 2])
    z = np.abs(np.array(z))
    assert z[0] > 0 and z[-1] == 0.0
    assert np.max(np.abs(np.diff(z))) < 0.2 * z[0]


def test_stale_attitude_and_four_leg_support_decay_without_jumps():
    fb = at.AttitudeFeedback(CFG, ("b", "c"))
    assert fb.name == "bc"
    t, dt = 0.0, 0.002
    prev = None
    steps = []
    for k in range(1500):
        t = k * dt
        if k < 200:
            body_off, _ = fb.correct(_state(math.radians(3.0), 0.0), _plan(t))
        elif k < 800:
            body_off, _ = fb.correct(_state(math.radians(3.0), 0.0, valid=False), _plan(t))
        else:  # four-leg support
            body_off, _ = fb.correct(
                _state(math.radians(3.0), 0.0), _plan(t, support=(True,) * 4, mode="walk")
            )
        if prev is not None:
            steps.append(np.linalg.norm(body_off - prev))
        prev = body_off
        if k == 199:
            at_switch = np.linalg.norm(body_off)
    steps = np.array(steps)
    assert at_switch > 0.005
    assert np.max(steps[198:]) <= 1.5 * np.max(steps[:198]) + 1e-12  # no jump at the switch
    assert np.linalg.norm(prev) < 1e-4 * at_switch
    assert not fb.diagnostics()["active"]


def test_no_state_or_stand_gives_zero_and_time_back_resets():
    fb = at.AttitudeFeedback(CFG, ("a", "b"))
    body_off, feet_off = fb.correct(None, _plan(0.0))
    assert np.all(body_off == 0) and np.all(feet_off == 0)
    body_off, feet_off = fb.correct(_state(0.05, 0.0), _plan(0.002, mode="stand"))
    assert np.all(body_off == 0) and np.all(feet_off == 0)
    for k in range(20):
        body_off, _ = fb.correct(_state(0.05, 0.0), _plan(0.004 + k * 0.002))
    assert np.linalg.norm(body_off) > 0
    body_off, feet_off = fb.correct(_state(0.05, 0.0), _plan(0.0))  # time went back
    assert np.all(body_off == 0) and np.all(feet_off == 0)


def test_diagonal_switch_keeps_the_body_offset_continuous():
    fb = at.AttitudeFeedback(CFG, ("b",))
    outs = []
    for k in range(300):
        theta, support = (THETA, (False, True, True, False))
        if k >= 150:
            theta, support = (-THETA, (True, False, False, True))
        body_off, _ = fb.correct(
            _state(math.radians(2.0), 0.0, theta), _plan(k * 0.002, theta, support=support)
        )
        outs.append(body_off.copy())
    steps = np.linalg.norm(np.diff(np.array(outs), axis=0), axis=1)
    assert steps[149] <= 2.0 * np.max(steps[100:149])


def test_deterministic():
    seq = [(_state(0.03 * math.sin(k / 20), 0.01), _plan(k * 0.002)) for k in range(200)]
    a, b = at.AttitudeFeedback(CFG, ("b", "c")), at.AttitudeFeedback(CFG, ("b", "c"))
    for s, p in seq:
        ra, rb = a.correct(s, p), b.correct(s, p)
        assert np.array_equal(ra[0], rb[0]) and np.array_equal(ra[1], rb[1])


def test_make_feedback():
    assert isinstance(at.make_feedback(CFG, "none"), NoFeedback)
    assert isinstance(at.make_feedback(CFG), NoFeedback)  # control.feedback default
    fb = at.make_feedback(CFG, "bc")
    assert isinstance(fb, at.AttitudeFeedback) and fb.methods == ("b", "c")
    cfg = dataclasses.replace(CFG, control=dataclasses.replace(CFG.control, feedback="d"))
    assert at.make_feedback(cfg).name == "d"
    with pytest.raises(ValueError, match="feedback must be one of"):
        at.make_feedback(CFG, "e")
    with pytest.raises(ValueError, match="methods"):
        at.AttitudeFeedback(CFG, ("b", "b"))


def test_trot_controller_uses_the_feedback():
    """In two-leg support a tilt towards +n moves the body towards -n (b): the body-frame
    foot targets move towards +n."""
    fb = at.make_feedback(CFG, "b")
    ctl, ref = TrotController(CFG, feedback=fb), TrotController(CFG)
    t0 = ctl.start_walk(0.0)
    ref.start_walk(0.0)
    t = t0 + 0.1 * CFG.gait.cycle_s
    for k in range(100):
        tgt, plan, _ = ctl.step(_state(math.radians(2.0), 0.0, plan_theta := THETA), t + k * 0.002)
    assert plan.support_diagonal is not None
    theta = plan.support_diagonal[0]
    tgt_ref, _, _ = ref.step(_state(0.0, 0.0, plan_theta), t + 99 * 0.002)
    feet_b = ctl.kin.fk(tgt.q_rad)
    feet_ref = ref.kin.fk(tgt_ref.q_rad)
    n = np.array([math.cos(theta), math.sin(theta), 0.0])
    shift = (feet_b - feet_ref) @ n
    support = [i for i, s in enumerate(plan.support) if s]
    assert np.all(shift[support] > 0.001)


def test_non_finite_attitude_is_treated_as_stale():
    fb = at.AttitudeFeedback(CFG, ("b",))
    for k in range(50):
        body_off, _ = fb.correct(_state(0.03, 0.0), _plan(k * 0.002))
    before = body_off.copy()
    bad = dataclasses.replace(_state(0.03, 0.0), roll_rad=float("nan"))
    body_off, _ = fb.correct(bad, _plan(0.1))
    assert np.all(np.isfinite(body_off)) and not fb.diagnostics()["active"]
    assert np.linalg.norm(body_off - before) < 0.1 * np.linalg.norm(before)


def test_feedback_band_engages_beyond_it_and_lets_go_below_half():
    """attitude.feedback_band_deg: inside the band the corrections stay zero; beyond it
    the regulator acts; it lets go (and decays without a jump) below half the band."""
    band = 1.0
    cfg = dataclasses.replace(
        CFG, attitude=dataclasses.replace(CFG.attitude, feedback_band_deg=band)
    )
    fb = at.AttitudeFeedback(cfg, ("b",))
    for k in range(100):
        body_off, _ = fb.correct(_state(math.radians(0.9 * band), 0.0), _plan(k * 0.002))
    assert np.all(body_off == 0.0) and not fb.diagnostics()["engaged"]
    for k in range(100, 150):
        body_off, _ = fb.correct(_state(math.radians(1.5 * band), 0.0), _plan(k * 0.002))
    assert fb.diagnostics()["engaged"] and np.linalg.norm(body_off) > 1e-4
    engaged_off = body_off.copy()
    # between half the band and the band: still engaged (hysteresis)
    fb.correct(_state(math.radians(0.6 * band), 0.0), _plan(0.3))
    assert fb.diagnostics()["engaged"]
    prev = None
    for k in range(151, 1000):
        body_off, _ = fb.correct(_state(math.radians(0.3 * band), 0.0), _plan(k * 0.002))
        if prev is not None:
            assert np.linalg.norm(body_off - prev) < 0.05 * np.linalg.norm(engaged_off)
        prev = body_off.copy()
    assert not fb.diagnostics()["engaged"]
    assert np.linalg.norm(body_off) < 1e-2 * np.linalg.norm(engaged_off)  # exp(-t / decay_s)


def test_free_pivot_regulators_destabilise_the_sole_supported_plant():
    """Why the band exists: the regulators designed on the free pivot (Eq. 33-44, no sole
    moment) make the linearised model WITH the soles' spring (attitude.sole_moment)
    unstable for every method, while without feedback the soles hold the body (below
    their tilt limit)."""
    cfg = dataclasses.replace(CFG, attitude=dataclasses.replace(CFG.attitude, sole_moment=True))
    regs = am.design_all(CFG)
    for m in am.METHODS:
        A, B = am.build_model(cfg, m).linearise()
        # with the control variable held (the position-controlled robot without feedback)
        # phi1 rocks on the soles' spring: phi1dd = A[1, 0] phi1 with A[1, 0] < 0
        assert A[1, 0] < 0.0
        closed = np.linalg.eigvals(A - B @ regs[m].K.reshape(1, 4)).real.max()
        assert closed > 0.1, m


@pytest.mark.parametrize("height", [None, 0.3])
def test_body_translation_has_a_right_half_plane_zero_near_its_pole(height):
    """Why (b) cannot recover the body fast and robustly (the push scenario's xfail):
    moved as a commanded position, phi1's response to the body shift has the unstable
    pole p = sqrt(G / I) (G the gravity stiffness, I = M11 the inertia about the pivot)
    and the zero z = sqrt(g / h) (h the sliding body's centre-of-mass height), checked
    here against these closed forms; z is close above p, which bounds the sensitivity's
    peak by (z + p) / (z - p) from below. The vertical swing (c), a pure reaction torque,
    has none."""
    cfg = CFG
    if height is not None:
        cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, body_height_m=height))
    model = am.build_model(cfg, "b")
    p, z = am.position_input_pole_zero(model)
    grp = model.groups[0]
    h = grp.pivot_m[1] + grp.body.com_m[1]
    inertia = model.mass_matrix(0.0)[0, 0]
    assert p == pytest.approx(math.sqrt(model.gravity_stiffness_nm_per_rad / inertia), rel=1e-6)
    assert z == pytest.approx(math.sqrt(G / h), rel=1e-6)
    assert p < z < 1.5 * p  # a close pair: (z + p) / (z - p) > 5
    assert math.isnan(am.position_input_pole_zero(am.build_model(cfg, "c"))[1])


def _catch_run(fb, tilts_deg, dt=0.002, x_speed=0.0):
    """Tick fb over a two-leg plan (fl, rr swinging 0.2 m up, moving along x at x_speed),
    one tick per tilt; the last outputs and the soles' commanded positions per tick."""
    soles = []
    out = None
    for k, tilt in enumerate(tilts_deg):
        plan = _plan(k * dt)
        plan.feet_m[[0, 3], 0] += x_speed * k * dt
        out = fb.correct(_state(math.radians(tilt), 0.0), plan)
        soles.append(plan.feet_m + out[1])
    return out, np.asarray(soles)


def test_catch_brings_the_swing_soles_down_beyond_the_tilt_and_lifts_them_once_level():
    """attitude.catch_tilt_deg: beyond it both swing soles go down at catch_speed_mps,
    held where they are horizontally; after catch_hold_s level they lift back to the plan
    over catch_hold_s; below the tilt, or with the catch off, nothing is caught."""
    att = CFG.attitude
    assert att.catch_tilt_deg == 6.0
    fb = at.AttitudeFeedback(CFG, ("c",))
    n = 50  # 0.1 s at 7 deg
    (_, feet), soles = _catch_run(fb, [7.0] * n, x_speed=0.2)
    assert fb.diagnostics()["catch"] == "fl:caught,rr:caught"
    # down by the speed times the time since the first tick (the first has dt = 0)
    down = att.catch_speed_mps * (n - 1) * 0.002
    assert feet[[0, 3], 2] == pytest.approx([-down, -down], abs=1e-9)
    assert np.ptp(soles[:, [0, 3], 0], axis=0) == pytest.approx([0.0, 0.0], abs=1e-12)
    assert feet[[1, 2]] == pytest.approx(np.zeros((2, 3)))  # the support legs untouched
    # down to the planned ground (less the preload) and no further
    fb2 = at.AttitudeFeedback(CFG, ("c",))
    (_, feet), _ = _catch_run(fb2, [7.0] * 400)
    assert feet[[0, 3], 2] == pytest.approx([-0.202, -0.202], abs=1e-9)
    # level: held for catch_hold_s, then lifting over catch_hold_s, then free
    hold = round(att.catch_hold_s / 0.002)
    level = [7.0] * 400 + [0.0] * (hold - 5)
    fb3 = at.AttitudeFeedback(CFG, ("c",))
    _catch_run(fb3, level)
    assert fb3.diagnostics()["catch"] == "fl:caught,rr:caught"
    fb3 = at.AttitudeFeedback(CFG, ("c",))
    (_, feet), soles = _catch_run(fb3, level + [0.0] * (10 + hold // 2))
    assert fb3.diagnostics()["catch"] == "fl:lifting,rr:lifting"
    assert -0.202 < feet[0, 2] < 0.0
    fb3 = at.AttitudeFeedback(CFG, ("c",))
    (_, feet), soles = _catch_run(fb3, level + [0.0] * (10 + hold + 5))
    assert fb3.diagnostics()["catch"] == ""
    assert feet == pytest.approx(np.zeros((4, 3)))
    assert np.abs(np.diff(soles[:, 0, 2])).max() < 0.002  # no jump on the way up
    # within the tilt, or with the catch off: nothing caught
    for cfg, tilt in ((CFG, 5.5), (_with_attitude(catch_tilt_deg=0.0), 20.0)):
        fb4 = at.AttitudeFeedback(cfg, ("c",))
        _catch_run(fb4, [tilt] * 50)
        assert fb4.diagnostics().get("catch", "") == ""


def _with_attitude(**keys):
    return dataclasses.replace(CFG, attitude=dataclasses.replace(CFG.attitude, **keys))


def test_a_catch_the_trot_lands_first_stands_where_caught_and_rejoins_the_plan_in_its_swing():
    """Caught mid-swing and the plan's swing ends: the leg stands where it was caught
    (not at the planned foothold), and in its next swing comes back onto the planned path
    by half of it, without a jump."""
    fb = at.AttitudeFeedback(CFG, ("c",))
    dt = 0.002
    k = 0
    caught_xy = None
    for _ in range(100):  # caught at 7 deg while the plan moves fl, rr along x
        plan = _plan(k * dt)
        plan.feet_m[[0, 3], 0] += 0.2 * k * dt
        _, feet = fb.correct(_state(math.radians(7.0), 0.0), plan)
        caught_xy = (plan.feet_m + feet)[[0, 3], :2]
        k += 1
    assert fb.diagnostics()["catch"] == "fl:caught,rr:caught"
    stance = dataclasses.replace(
        _plan(0.0, heights=0.0, support=(True,) * 4), support_diagonal=None
    )
    stance.feet_m[[0, 3], 0] += 0.05  # the planned footholds, 3 cm past where caught
    for _ in range(50):
        plan = dataclasses.replace(stance, t=k * dt)
        _, feet = fb.correct(_state(0.0, 0.0), plan)
        k += 1
    assert fb.diagnostics()["catch"] == "fl:stance,rr:stance"
    assert (plan.feet_m + feet)[[0, 3], :2] == pytest.approx(caught_xy, abs=1e-9)
    xs = []
    for j in range(101):  # the next swing, to its middle
        s = 0.5 * j / 100
        plan = dataclasses.replace(
            stance, t=k * dt, swing=(s, None, None, s), support=(False, True, True, False)
        )
        _, feet = fb.correct(_state(0.0, 0.0), plan)
        xs.append(float(plan.feet_m[0, 0] + feet[0, 0]))
        k += 1
    assert fb.diagnostics()["catch"] == ""
    assert feet == pytest.approx(np.zeros((4, 3)))
    assert xs[0] == pytest.approx(caught_xy[0, 0], abs=1e-9)
    assert np.all(np.diff(xs) >= -1e-12) and np.abs(np.diff(xs)).max() < 0.002
