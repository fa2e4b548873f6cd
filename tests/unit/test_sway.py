"""Sec. 2 of the paper: sway compensation trajectories and their cost rho.

References used here, independent of the code under test: the paper's printed Table I
and equations (typed in below from the paper), numeric integration (scipy quad),
finite differences, and generic numeric optimisation (scipy Nelder-Mead / Brent).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize, minimize_scalar

from titan_daemon.control import sway
from titan_daemon.control.gravity import G
from titan_daemon.control.sway import SwayTrajectory

TH30 = math.radians(30.0)
PAPER = {"T": 1.0, "H": 0.2, "L": 0.2, "theta": TH30}

# Table I as printed: (value, decimals printed).
TABLE_I = {
    "lateral": {
        "rho": (0.623, 3),
        "rho_x": (0, 0),
        "rho_y": (0.623, 3),
        "rho_z": (0, 0),
        "a1x": (0.2, 1),
        "A": (0.0204, 4),
    },
    "lateral_longitudinal": {
        "rho": (0.334, 3),
        "rho_x": (0.155, 3),
        "rho_y": (0.179, 3),
        "rho_z": (0, 0),
        "a1x": (0.107, 3),
        "A": (0.0204, 4),
    },
    "3d": {
        "rho": (0.331, 3),
        "rho_x": (0.153, 3),
        "rho_y": (0.175, 3),
        "rho_z": (0.003, 3),
        "a1x": (0.107, 3),
        "A": (0.0207, 4),
    },
}

SETTINGS = dict(max_examples=40, deadline=None, derandomize=True)

T_ = st.floats(0.2, 5.0)
H_ = st.floats(0.05, 1.0)
L_ = st.floats(0.01, 1.0)
THETA_ = st.floats(5.0, 85.0).map(math.radians)
D_ = st.floats(-0.3, 0.3)
A2X_ = st.floats(-0.5, 0.5)
DV_ = st.floats(-0.3, 0.3)
AFAC_ = st.floats(0.6, 1.6)  # A / (H/g) for the 3D kind


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def _assert_cost_close(got: sway.SwayCost, ref: sway.SwayCost, rel: float = 1e-6) -> None:
    """Each part within rel of the reference, relative to the total (parts can be 0)."""
    scale = max(ref.rho, 1e-300)
    for name, g, r in zip(ref._fields, got, ref, strict=True):
        assert abs(g - r) <= rel * scale, f"{name}: {g} vs {r}"
    assert _rel(got.rho, ref.rho) < rel


def _table1_columns():
    out = {}
    for kind, build in sway.OPTIMA.items():
        traj = build(**PAPER)
        cf = sway.rho_closed_form(PAPER["T"], PAPER["H"], PAPER["L"], TH30, traj.a1x, traj.A)
        out[kind] = (traj, cf)
    return out


# --------------------------------------------------------------------------------------
# Table I
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(TABLE_I))
def test_table1_every_row_to_the_printed_precision(kind):
    traj, cf = _table1_columns()[kind]
    num = sway.rho_numeric(traj)
    for source, cost in (("closed form", cf), ("numeric", num), ("coefficients", traj.cost())):
        got = {**cost._asdict(), "a1x": traj.a1x, "A": traj.A}
        for row, (printed, decimals) in TABLE_I[kind].items():
            if printed == 0:  # a structural zero: this kind has no sway along that axis
                assert abs(got[row]) < 1e-12, (source, row, got[row])
            else:
                half_unit = 0.5 * 10.0**-decimals
                assert abs(got[row] - printed) <= half_unit + 1e-12, (source, row, got[row])


def test_table1_eq28_eq31_literal():
    """The paper's own closed forms (corrected) give the first two columns' rho."""
    assert round(sway.rho_eq28(1.0, 0.2, 0.2, TH30), 3) == 0.623
    assert round(sway.rho_eq31(1.0, 0.2, 0.2, TH30), 3) == 0.334
    assert round(sway.a1x_eq30(1.0, 0.2, 0.2, TH30), 3) == 0.107


# --------------------------------------------------------------------------------------
# Closed forms against numeric integration, at random settings
# --------------------------------------------------------------------------------------


@settings(**SETTINGS)
@given(T=T_, H=H_, L=L_, theta=THETA_, d=D_)
def test_eq28_and_eq31_match_numeric_integration(T, H, L, theta, d):
    lat = sway.optimum_lateral(T, H, L, theta, d)
    num = sway.rho_numeric(lat)
    assert _rel(sway.rho_eq28(T, H, L, theta), num.rho) < 1e-6
    assert num.rho_x == 0.0 and num.rho_z < 1e-30
    _assert_cost_close(sway.rho_closed_form(T, H, L, theta, L / T), num)

    ll = sway.optimum_lateral_longitudinal(T, H, L, theta, d)
    assert ll.a1x == pytest.approx(sway.a1x_eq30(T, H, L, theta), rel=1e-15)
    num = sway.rho_numeric(ll)
    assert _rel(sway.rho_eq31(T, H, L, theta), num.rho) < 1e-6
    _assert_cost_close(sway.rho_closed_form(T, H, L, theta, ll.a1x), num)


@settings(**SETTINGS)
@given(T=T_, H=H_, L=L_, theta=THETA_, d=D_, afac=AFAC_, a1fac=st.floats(0.0, 1.5))
def test_rho_closed_form_with_vertical_sway_matches_numeric(T, H, L, theta, d, afac, a1fac):
    A = afac * H / G
    a1x = a1fac * L / T
    traj = SwayTrajectory(kind="3d", T=T, H=H, L=L, theta=theta, d=d, a1x=a1x, A=A)
    num = sway.rho_numeric(traj)
    _assert_cost_close(sway.rho_closed_form(T, H, L, theta, a1x, A), num)
    assert _rel(sway.rho_z_closed_form(T, H, A), num.rho_z) < 1e-6 or abs(afac - 1) < 1e-9


@settings(**SETTINGS)
@given(
    kind=st.sampled_from(sway.KINDS),
    T=T_,
    H=H_,
    L=L_,
    theta=THETA_,
    d=D_,
    a2x=A2X_,
    dv=DV_,
    afac=AFAC_,
)
def test_generic_cost_matches_numeric_with_acceleration(kind, T, H, L, theta, d, a2x, dv, afac):
    """traj.cost() covers a2x != 0 (start/stop) and dv != 0, which Eq. 28/31 do not."""
    traj = SwayTrajectory(
        kind=kind,
        T=T,
        H=H,
        L=L,
        theta=theta,
        d=d,
        a2x=a2x,
        dv=0.0 if kind == "lateral" else dv,
        A=afac * H / G if kind == "3d" else None,
    )
    _assert_cost_close(traj.cost(), sway.rho_numeric(traj))


def test_closed_forms_stay_finite_and_accurate_at_extreme_ratios():
    """Long cycles over a small A (e^{T/sqrt A} ~ 1e300 and beyond) and tiny T/sqrt A."""
    for T, H in ((60.0, 0.05), (400.0, 0.02), (1e-3, 0.5), (1e-5, 0.5)):
        traj = sway.optimum_lateral_longitudinal(T, H, 0.2 * T, TH30)
        cost = traj.cost()
        assert all(math.isfinite(c) for c in cost)
        assert _rel(sway.rho_eq31(T, H, 0.2 * T, TH30), cost.rho) < 1e-9
        pos, _, acc = traj.state(np.linspace(0, T / 2, 101))
        assert np.all(np.isfinite(pos)) and np.all(np.isfinite(acc))
    # Against numeric integration where quad is still reliable.
    traj = sway.optimum_lateral(30.0, 0.05, 6.0, TH30)
    assert _rel(sway.rho_eq28(30.0, 0.05, 6.0, TH30), sway.rho_numeric(traj).rho) < 1e-6


# --------------------------------------------------------------------------------------
# ZMP on the support diagonal; derivatives; boundary conditions
# --------------------------------------------------------------------------------------


def _build(kind, T, H, L, theta, d, a2x, dv, afac):
    return SwayTrajectory(
        kind=kind,
        T=T,
        H=H,
        L=L,
        theta=theta,
        d=d,
        a2x=a2x,
        dv=0.0 if kind == "lateral" else dv,
        A=afac * H / G if kind == "3d" else None,
    )


@settings(**SETTINGS)
@given(
    kind=st.sampled_from(sway.KINDS),
    T=T_,
    H=H_,
    L=L_,
    theta=THETA_,
    d=D_,
    a2x=A2X_,
    dv=DV_,
    afac=AFAC_,
)
def test_zmp_stays_on_the_support_diagonal(kind, T, H, L, theta, d, a2x, dv, afac):
    traj = _build(kind, T, H, L, theta, d, a2x, dv, afac)
    t = np.linspace(0.0, T / 2.0, 2001)
    pos, _, acc = traj.state(t)
    # Full point-mass ZMP with vertical acceleration, computed here from scratch.
    lever = pos[:, 2] / (G + acc[:, 2])
    xz = pos[:, 0] - lever * acc[:, 0]
    yz = pos[:, 1] - lever * acc[:, 1]
    residual = math.cos(theta) * xz + math.sin(theta) * yz - d
    assert np.max(np.abs(residual)) < 1e-9
    assert np.max(np.abs(traj.diagonal_residual(t))) < 1e-9
    if kind == "3d":  # the reason the same A governs x and y: z/(g + zdd) = A
        assert np.max(np.abs(lever - traj.A)) < 1e-12 * traj.A * 1e3


@settings(**SETTINGS)
@given(
    kind=st.sampled_from(sway.KINDS),
    T=st.floats(0.3, 3.0),
    H=st.floats(0.1, 1.0),
    L=L_,
    theta=THETA_,
    d=D_,
    a2x=A2X_,
    dv=DV_,
    afac=AFAC_,
)
def test_velocity_and_acceleration_are_the_derivatives_of_position(
    kind, T, H, L, theta, d, a2x, dv, afac
):
    """Without this, the ZMP test could pass with a wrong acceleration."""
    traj = _build(kind, T, H, L, theta, d, a2x, dv, afac)
    h = 1e-4
    t = np.linspace(2 * h, T / 2 - 2 * h, 41)
    pos, vel, acc = traj.state(t)
    p = [traj.state(t + k * h)[0] for k in (-2, -1, 1, 2)]
    vel_fd = (p[0] - 8 * p[1] + 8 * p[2] - p[3]) / (12 * h)
    acc_fd = (-p[0] + 16 * p[1] - 30 * pos + 16 * p[2] - p[3]) / (12 * h * h)
    assert np.max(np.abs(vel_fd - vel)) < 1e-7 * max(1.0, np.max(np.abs(vel)))
    assert np.max(np.abs(acc_fd - acc)) < 1e-4 * max(1.0, np.max(np.abs(acc)))


@settings(**SETTINGS)
@given(
    kind=st.sampled_from(sway.KINDS),
    T=T_,
    H=H_,
    L=L_,
    theta=THETA_,
    d=D_,
    a2x=A2X_,
    dv=DV_,
    afac=AFAC_,
)
def test_boundary_conditions(kind, T, H, L, theta, d, a2x, dv, afac):
    traj = _build(kind, T, H, L, theta, d, a2x, dv, afac)
    (p0, p1), (v0, v1), _ = traj.state(np.array([0.0, T / 2.0]))
    tol = 1e-9
    # Lateral (Sec. 2.1): ydot = 0 at both switches, y(T/2) = -y(0).
    assert abs(v0[1]) < tol and abs(v1[1]) < tol
    assert abs(p1[1] + p0[1]) < tol
    if kind == "lateral":  # constant body acceleration 2 a2x
        assert abs((v1[0] - v0[0]) - 2 * a2x * T / 2) < tol
        assert abs(v0[0] - traj.a1x) < tol
    else:  # Sec. 2.2: stroke L/2 per phase, speed change dv
        assert abs((p1[0] - p0[0]) - L / 2) < tol
        assert abs((v1[0] - v0[0]) - dv) < tol
    # Sec. 2.3: z(0) = z(T/2) = H.
    assert abs(p0[2] - H) < tol and abs(p1[2] - H) < tol
    if kind != "3d":
        assert np.max(np.abs(traj.state(np.linspace(0, T / 2, 50))[0][:, 2] - H)) < 1e-15


@settings(**SETTINGS)
@given(kind=st.sampled_from(sway.KINDS), T=T_, H=H_, L=L_, theta=THETA_, d=D_, afac=AFAC_)
def test_mirror_symmetry_and_continuity_across_support_switches(kind, T, H, L, theta, d, afac):
    a1x = sway.a1x_eq30(T, H, L, theta) if kind != "lateral" else None
    traj = SwayTrajectory(
        kind=kind,
        T=T,
        H=H,
        L=L,
        theta=theta,
        d=d,
        a1x=a1x,
        A=afac * H / G if kind == "3d" else None,
    )
    half = T / 2.0
    # Within a phase (a2x = 0): y odd, x odd and z even about mid-phase T/4.
    t = np.linspace(0.0, half, 101)
    pos, _, _ = traj.state(t)
    rev, _, _ = traj.state(half - t)
    assert np.max(np.abs(rev[:, 1] + pos[:, 1])) < 1e-12
    assert np.max(np.abs(rev[:, 0] + pos[:, 0] - pos[0, 0] - pos[-1, 0])) < 1e-12
    assert np.max(np.abs(rev[:, 2] - pos[:, 2])) < 1e-12
    # Across the switches of the periodic walk: position and velocity continuous.
    eps = 1e-8
    for k in range(1, 5):
        (pl, pr), (vl, vr), _ = traj.cycle_state(np.array([k * half - eps, k * half + eps]))
        assert np.max(np.abs(pr - pl)) < 1e-6, k
        assert np.max(np.abs(vr[:2] - vl[:2])) < 1e-5, k
        # Vertical velocity flips sign at the switch (the impulse the paper ignores).
        assert abs(vr[2] + vl[2]) < 1e-5
    # Each phase's ZMP lies on that phase's diagonal (they alternate). Not at the switch
    # instant itself: k * half may round to either side of it.
    for k in range(4):
        tk = k * half + np.linspace(half * 1e-9, half * (1 - 1e-9), 200)
        pos, _, acc = traj.cycle_state(tk)
        zmp = sway.zmp_point_mass(pos, acc, G)
        angle, offset = traj.support_diagonal(k)
        res = sway.support_diagonal_residual(zmp[:, 0], zmp[:, 1], angle, offset)
        assert np.max(np.abs(res)) < 1e-9, k


def test_cycle_state_refuses_non_periodic_trajectories():
    with pytest.raises(ValueError, match="periodic"):
        SwayTrajectory(kind="lateral", a2x=0.1, **PAPER).cycle_state(0.7)
    with pytest.raises(ValueError, match="periodic"):
        SwayTrajectory(kind="3d", dv=0.1, **PAPER).cycle_state(0.7)


def test_state_is_vectorised_and_checks_the_phase():
    traj = sway.optimum_3d(**PAPER)
    pos, vel, acc = traj.state(0.1)
    assert pos.shape == vel.shape == acc.shape == (3,)
    pos, _, _ = traj.state(np.zeros((4, 5)))
    assert pos.shape == (4, 5, 3)
    assert traj.zmp(np.zeros(7)).shape == (7, 2)
    with pytest.raises(ValueError, match="support phase"):
        traj.state(0.6)
    with pytest.raises(ValueError, match="support phase"):
        traj.state(-0.01)


# --------------------------------------------------------------------------------------
# Coefficients against the paper's printed equations
# --------------------------------------------------------------------------------------


@settings(**SETTINGS)
@given(
    T=st.floats(0.2, 3.0),
    H=st.floats(0.1, 1.0),
    L=L_,
    theta=THETA_,
    d=D_,
    a2x=A2X_,
    a1x=st.floats(0.0, 0.5),
    afac=AFAC_,
)
def test_coefficients_match_the_printed_equations(T, H, L, theta, d, a2x, a1x, afac):
    """Eq. 9, 10, 12-14 (lateral), 16-23 (longitudinal), 25, 26 (vertical), as printed
    except Eq. 11 (a2y = -2 a2x cot theta is a misprint of Eq. 20's -a2x cot theta)."""
    A = afac * H / G
    s = math.sqrt(A)
    E = math.exp(T / (2 * s))
    cot = 1 / math.tan(theta)
    c = SwayTrajectory(
        kind="3d", T=T, H=H, L=L, theta=theta, d=d, a1x=a1x, a2x=a2x, A=A
    ).coefficients
    paper = {
        "C1y": s * cot * (T * a2x + (1 - 1 / E) * a1x) / (E - 1 / E),  # Eq. 9 / 18
        "C2y": s * cot * (T * a2x + (1 - E) * a1x) / (E - 1 / E),  # Eq. 10 / 19
        "a2y": -a2x * cot,  # Eq. 20
        "a1y": -a1x * cot,  # Eq. 12 / 21
        "a0x": d / math.cos(theta)
        + 0.5 * (s * T * (E + 1 / E + 2) / (E - 1 / E) - T**2 / 4) * a2x
        - T / 4 * a1x,  # Eq. 14 / 23
        "C1x": -((T**2 + 4 * s * T) * a2x + 2 * T * a1x - 2 * L) / (8 * (E - 1)),  # Eq. 16
        "C2x": -((T**2 - 4 * s * T) * a2x + 2 * T * a1x - 2 * L) / (8 * (1 / E - 1)),  # 17
        "a2x": a2x,
        "a1x": a1x,
        "C1z": -(A * G - H) / (1 + E),  # Eq. 25
        "C2z": -(A * G - H) * E / (1 + E),  # Eq. 26
        "a0z": A * G,  # Eq. 24
    }
    paper["a0y"] = -paper["a0x"] * cot + d / math.sin(theta)  # Eq. 13 / 22
    for name, value in paper.items():
        assert c[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name


def test_eq11_as_printed_would_leave_the_diagonal():
    """Evidence for the correction: with a2y = -2 a2x cot theta the ZMP drifts off."""
    traj = SwayTrajectory(kind="lateral", a2x=0.2, **PAPER)
    t = np.linspace(0, 0.5, 51)
    pos, _, acc = traj.state(t)
    cot = 1 / math.tan(TH30)
    wrong_y = pos[:, 1] + (-2 * 0.2 * cot - traj.coefficients["a2y"]) * t**2  # Eq. 11
    yz = wrong_y - traj.A * (acc[:, 1] + 2 * (-0.2 * cot))
    res = sway.support_diagonal_residual(pos[:, 0] - traj.A * acc[:, 0], yz, TH30, 0.0)
    assert np.max(np.abs(res)) > 1e-3
    assert np.max(np.abs(traj.diagonal_residual(t))) < 1e-12


def test_kinds_reduce_to_each_other():
    T, H, L, th = 0.8, 0.25, 0.3, math.radians(40)
    t = np.linspace(0, T / 2, 33)
    # Longitudinal with a1x = L/T has no x sway: it is the conventional trajectory.
    lat = sway.optimum_lateral(T, H, L, th, 0.05)
    ll = SwayTrajectory(kind="lateral_longitudinal", T=T, H=H, L=L, theta=th, d=0.05, a1x=L / T)
    np.testing.assert_allclose(ll.state(t)[0], lat.state(t)[0], atol=1e-14)
    # 3D with A = H/g has no vertical sway.
    ll2 = sway.optimum_lateral_longitudinal(T, H, L, th)
    v3 = SwayTrajectory(kind="3d", T=T, H=H, L=L, theta=th, a1x=ll2.a1x, A=H / G)
    np.testing.assert_allclose(v3.state(t)[0], ll2.state(t)[0], atol=1e-14)
    # An accelerating conventional phase is the longitudinal one with dv = 2 a2x T/2.
    a1x, a2x = 0.1, 0.3
    acc_lat = SwayTrajectory(kind="lateral", T=T, H=H, theta=th, a1x=a1x, a2x=a2x)
    acc_ll = SwayTrajectory(
        kind="lateral_longitudinal",
        T=T,
        H=H,
        theta=th,
        a1x=a1x,
        a2x=a2x,
        L=2 * acc_lat.stroke,
        dv=a2x * T,
    )
    for a, b in zip(acc_lat.state(t), acc_ll.state(t), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_rho_is_independent_of_d_and_d_shifts_x():
    a = sway.optimum_3d(**PAPER)
    b = sway.optimum_3d(**PAPER, d=0.07)
    assert b.cost().rho == pytest.approx(a.cost().rho, rel=1e-12)
    t = np.linspace(0, 0.5, 11)
    dx = b.state(t)[0] - a.state(t)[0]
    np.testing.assert_allclose(dx[:, 0], 0.07 / math.cos(TH30), atol=1e-14)
    np.testing.assert_allclose(dx[:, 1:], 0.0, atol=1e-14)


# --------------------------------------------------------------------------------------
# Optima
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "setting",
    [
        PAPER,
        {"T": 0.6, "H": 0.3, "L": 0.15, "theta": 0.4},
        {"T": 2.0, "H": 0.12, "L": 0.4, "theta": 1.1},
    ],
)
def test_eq30_is_the_numeric_minimum_over_a1x(setting):
    def rho(a1x):
        return sway.rho_numeric(SwayTrajectory(kind="lateral_longitudinal", a1x=a1x, **setting)).rho

    T, L = setting["T"], setting["L"]
    res = minimize_scalar(rho, bracket=(0.0, L / T), tol=1e-10)
    assert sway.a1x_eq30(setting["T"], setting["H"], L, setting["theta"]) == pytest.approx(
        res.x, rel=1e-5
    )


@pytest.mark.parametrize(
    "setting",
    [
        PAPER,
        {"T": 0.6, "H": 0.3, "L": 0.15, "theta": 0.4},
        {"T": 2.0, "H": 0.12, "L": 0.4, "theta": 1.1},
    ],
)
def test_3d_optimum_against_a_2d_nelder_mead(setting):
    """Our (a1x, A) against a generic 2-D search on the coefficient-based cost."""
    H = setting["H"]

    def rho(p):
        return SwayTrajectory(kind="3d", a1x=p[0], A=H / G * math.exp(p[1]), **setting).cost().rho

    T, L = setting["T"], setting["L"]
    res = minimize(
        rho,
        x0=[L / T, 0.0],
        method="Nelder-Mead",
        options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000},
    )
    ours = sway.optimum_3d(**setting)
    assert ours.cost().rho <= res.fun * (1 + 1e-10)
    assert ours.a1x == pytest.approx(res.x[0], rel=1e-4)
    assert math.isclose(ours.A, H / G * math.exp(res.x[1]), rel_tol=1e-4)


@settings(**SETTINGS)
@given(T=T_, H=H_, L=L_, theta=THETA_)
def test_3d_never_costs_more_than_the_conventional_trajectory(T, H, L, theta):
    lat = sway.optimum_lateral(T, H, L, theta).cost().rho
    ll = sway.optimum_lateral_longitudinal(T, H, L, theta).cost().rho
    v3 = sway.optimum_3d(T, H, L, theta).cost().rho
    assert v3 <= ll * (1 + 1e-12)
    assert ll <= lat * (1 + 1e-12)
    assert ll < lat  # strictly, for theta < 90 deg and finite A (paper, after Eq. 31)


# --------------------------------------------------------------------------------------
# Limits stated after Eq. 31
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("H, theta_deg, V", [(0.2, 30, 0.2), (0.5, 60, 0.05), (0.08, 15, 0.4)])
def test_limits_at_constant_speed(H, theta_deg, V):
    theta = math.radians(theta_deg)
    A = H / G
    cot2 = 1 / math.tan(theta) ** 2
    Ts = np.logspace(-3, 3, 121)
    r31 = np.array([sway.rho_eq31(T, H, V * T, theta) for T in Ts])
    r28 = np.array([sway.rho_eq28(T, H, V * T, theta) for T in Ts])
    r3d = np.array([sway.optimum_3d(T, H, V * T, theta).cost().rho for T in Ts])
    # Monotone increasing in T: strictly until Eq. 28 saturates to its limit within
    # rounding (its approach is exponential), never decreasing beyond.
    upto = Ts / math.sqrt(A) <= 40.0
    assert np.all(np.diff(r31) > 0) and np.all(np.diff(r28[upto]) > 0)
    assert np.all(np.diff(r28) >= -1e-15 * r28[1:])
    assert np.all(r31 < r28) and np.all(r3d <= r31 * (1 + 1e-12))
    # T -> 0: rho -> 0, at the rates of the series expansion.
    T0 = 1e-4
    assert sway.rho_eq31(T0, H, V * T0, theta) / (
        V**2 * cot2 * T0**3 / (96 * A**2 * (1 + cot2))
    ) == pytest.approx(1, rel=1e-4)
    assert sway.rho_eq28(T0, H, V * T0, theta) / (
        V**2 * cot2 * T0**3 / (96 * A**2)
    ) == pytest.approx(1, rel=1e-4)
    # T -> inf: V^2 cot^2(theta) / sqrt(A) for both.
    limit = V**2 * cot2 / math.sqrt(A)
    assert sway.rho_limit_long_cycle(V, theta, A) == pytest.approx(limit, rel=1e-14)
    assert sway.rho_eq31(1e5, H, V * 1e5, theta) == pytest.approx(limit, rel=1e-8)
    assert sway.rho_eq28(1e5, H, V * 1e5, theta) == pytest.approx(limit, rel=1e-8)
    assert r31[-1] < limit and r28[-1] <= limit * (1 + 1e-15)
    # The same limit by numeric integration of a long-cycle trajectory.
    T = 40.0
    num = sway.rho_numeric(sway.optimum_lateral_longitudinal(T, H, V * T, theta)).rho
    assert num == pytest.approx(limit, rel=1e-2)


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"T": 0.0}, "T"),
        ({"T": -1.0}, "T"),
        ({"H": 0.0}, "H"),
        ({"theta": 0.0}, "theta"),
        ({"theta": math.pi / 2}, "theta"),
        ({"T": float("nan")}, "T"),
        ({"d": float("inf")}, "d"),
        ({"kind": "4d"}, "kind"),
    ],
)
def test_bad_parameters_raise_naming_them(kw, name):
    args = {"kind": "3d", **PAPER, **kw}
    with pytest.raises(ValueError, match=name):
        SwayTrajectory(**args)


def test_a_is_free_only_for_3d():
    with pytest.raises(ValueError, match="A is a free parameter"):
        SwayTrajectory(kind="lateral_longitudinal", A=0.03, **PAPER)
    with pytest.raises(ValueError, match="A"):
        SwayTrajectory(kind="3d", A=-0.01, **PAPER)
    with pytest.raises(ValueError, match="theta"):
        sway.rho_eq28(1.0, 0.2, 0.2, 2.0)


def test_trajectory_is_immutable():
    traj = sway.optimum_3d(**PAPER)
    with pytest.raises(AttributeError):
        traj.T = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        traj._coef[0, 0] = 1.0
