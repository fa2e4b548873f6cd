"""(b) driven by the measured centre of mass (``attitude.translation_input = com``,
titan_daemon/control/attitude.py): the measurement against scipy's rotations and the
plan's own geometry, and the slow PI on it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from titan_daemon.config import LEGS, Config
from titan_daemon.control import attitude as at
from titan_daemon.control.plan import RobotState
from titan_daemon.control.support import line_distance, support_line
from titan_daemon.control.trot import TrotController


def _cfg(**att) -> Config:
    c = Config()
    return dataclasses.replace(
        c,
        gait=dataclasses.replace(c.gait, duty_factor=0.5, cycle_s=10.0, speed_mps=0.01),
        attitude=dataclasses.replace(c.attitude, **att),
    )


# every term of the PI at work (the defaults: integral only, no band)
CFG = _cfg(translation_input="com", com_gain_p=1.0, com_gain_i_per_s=10.0, com_band_m=0.004)


@pytest.fixture(scope="module")
def ctl() -> TrotController:
    c = TrotController(CFG)
    c.start_walk(0.0)
    return c


def _two_leg(ctl, t):
    p = ctl.plan(t)
    assert p.mode == "walk" and p.support_diagonal is not None and sum(p.support) == 2
    i, j = (LEGS.index(leg) for leg in p.support_diagonal[2])
    return p, (i, j)


@pytest.mark.parametrize("t", [12.0, 13.3, 17.5])
def test_a_level_body_on_its_planned_legs_measures_the_plans_offset(ctl, t):
    # the plan places the body so that body + com_offset(IK) is its centre of mass
    p, (i, j) = _two_leg(ctl, t)
    q = ctl.kin.ik(p.feet_m - p.body_m).q_rad
    theta, e = at.measured_com_offset(ctl.kin, ctl.mass, q, 0.0, 0.0, p.yaw_rad, (i, j))
    th_p, d_p = support_line(p.feet_m[i], p.feet_m[j])
    assert theta == pytest.approx(th_p, abs=1e-9)
    assert e == pytest.approx(line_distance(p.com_m, th_p, d_p), abs=1e-9)


@pytest.mark.parametrize("rpy_deg", [(3.0, 0.0, 0.0), (0.0, -4.0, 0.0), (2.0, 3.0, 25.0)])
def test_the_measurement_turns_soles_and_centre_of_mass_by_the_attitude(ctl, rpy_deg):
    p, (i, j) = _two_leg(ctl, 12.0)
    q = ctl.kin.ik(p.feet_m - p.body_m).q_rad
    roll, pitch, yaw = (math.radians(v) for v in rpy_deg)
    theta, e = at.measured_com_offset(ctl.kin, ctl.mass, q, roll, pitch, yaw, (i, j))
    r = Rotation.from_euler("ZYX", [yaw, pitch, roll])  # z-y-x: the sensor's Euler angles
    feet = r.apply(ctl.kin.fk(q))
    com = r.apply(ctl.mass.com_offset(q))
    th_ref, d_ref = support_line(feet[i], feet[j])
    assert theta == pytest.approx(th_ref, abs=1e-9)
    assert e == pytest.approx(line_distance(com, th_ref, d_ref), abs=1e-9)
    # a tilt about the diagonal moves the centre of mass across it by about h sin(tilt)
    if rpy_deg[2] == 0.0:
        e0 = at.measured_com_offset(ctl.kin, ctl.mass, q, 0.0, 0.0, 0.0, (i, j))[1]
        h = -float(np.mean(ctl.kin.fk(q)[[i, j], 2]) - ctl.mass.com_offset(q)[2])
        tilt = at.tilt_about_diagonal(roll, pitch, theta)
        assert e - e0 == pytest.approx(h * math.sin(tilt), rel=0.1)


def _state_shifted(ctl, p, shift_m: float) -> RobotState:
    """The joint angles of the body shifted by shift_m along the diagonal's normal while
    the soles stand where planned (level, at rest)."""
    theta = p.support_diagonal[0]
    body = p.body_m + shift_m * np.array([math.cos(theta), math.sin(theta), 0.0])
    q = ctl.kin.ik(p.feet_m - body).q_rad
    return RobotState(q_rad=q, qd_radps=np.zeros((4, 3)))


def test_the_body_moves_against_the_measured_offset_at_the_integral_rate(ctl):
    p0, _ = _two_leg(ctl, 12.0)
    theta = p0.support_diagonal[0]
    n = np.array([math.cos(theta), math.sin(theta)])
    state = _state_shifted(ctl, p0, 0.01)  # the centre of mass 1 cm towards +n
    fb = at.AttitudeFeedback(CFG, ("b",))
    dt, ticks = 0.002, 50
    for k in range(ticks + 1):
        body, feet = fb.correct(state, dataclasses.replace(p0, t=12.0 + k * dt))
    e = fb.com_error_m
    assert 0.005 < e < 0.0101  # most of the body's shift moves the centre of mass
    # constant error: only the integral acts, on the offset beyond the band,
    # x = -ki (e - band) t, along -n; feet untouched
    ki, band = CFG.attitude.com_gain_i_per_s, CFG.attitude.com_band_m
    assert float(body[:2] @ n) == pytest.approx(-ki * (e - band) * ticks * dt, rel=1e-6)
    assert abs(float(body[0] * -n[1] + body[1] * n[0])) < 1e-12
    assert not feet.any()
    # a step in the error moves the body by kp times it at once (with the integral's
    # rest on fast changes off: the next test)
    fb2 = at.AttitudeFeedback(_with_rate_limit(0.0), ("b",))
    fb2.correct(_state_shifted(ctl, p0, 0.0), p0)
    e0 = fb2.com_error_m
    b2, _ = fb2.correct(state, dataclasses.replace(p0, t=12.0 + dt))
    assert abs(e0) < band  # within the band: nothing moves
    step = (fb2.com_error_m - band) * CFG.attitude.com_gain_p
    assert float(b2[:2] @ n) == pytest.approx(-step - ki * (e - band) * dt, rel=1e-6)
    inside = at.AttitudeFeedback(CFG, ("b",))
    small = _state_shifted(ctl, p0, 0.003)
    for k in range(50):
        b3, _ = inside.correct(small, dataclasses.replace(p0, t=12.0 + k * dt))
    assert 0.0 < inside.com_error_m < band and not b3.any()
    # clamped to (b)'s range
    for k in range(2000):
        body, _ = fb.correct(state, dataclasses.replace(p0, t=12.2 + k * dt))
    assert float(body[:2] @ n) == pytest.approx(-CFG.attitude.body_translation_max_m)


def _with_rate_limit(v: float) -> Config:
    return dataclasses.replace(
        CFG, attitude=dataclasses.replace(CFG.attitude, com_rate_limit_mps=v)
    )


def test_the_integral_rests_while_the_offset_changes_faster_than_the_limit(ctl):
    """An offset growing at 2 cm/s (unknown ground) is integrated; one growing at
    20 cm/s (a push) is not, until it stops changing (attitude.com_rate_limit_mps)."""
    p0, _ = _two_leg(ctl, 12.0)
    n = np.array([math.cos(p0.support_diagonal[0]), math.sin(p0.support_diagonal[0])])
    dt = 0.002
    cfg = _cfg(translation_input="com")  # the defaults: an integral only, no band
    limit = cfg.attitude.com_rate_limit_mps
    assert limit == 0.05 and cfg.attitude.com_gain_p == 0.0 == cfg.attitude.com_band_m
    moved = {}
    for rate in (0.02, 0.2):
        fb = at.AttitudeFeedback(cfg, ("b",))
        ticks = round(0.01 / rate / dt)  # to a 1 cm shift
        for k in range(ticks + 1):
            st = _state_shifted(ctl, p0, rate * k * dt)
            body, _ = fb.correct(st, dataclasses.replace(p0, t=12.0 + k * dt))
        moved[rate] = float(body[:2] @ n)
        assert (abs(fb.com_rate_mps) > limit) == (rate > limit)
        for k in range(ticks + 1, ticks + 60):  # it stops: the integral resumes
            body, _ = fb.correct(st, dataclasses.replace(p0, t=12.0 + k * dt))
        assert abs(fb.com_rate_mps) < limit
        moved[rate, "after"] = float(body[:2] @ n)
    assert moved[0.02] < -2e-3  # integrated on the way
    assert abs(moved[0.2]) < 2e-5  # rested (but for the filter's first 6 ms)
    assert moved[0.2, "after"] < -2e-4


def test_without_joint_angles_or_two_leg_support_it_decays_and_tilt_input_is_unchanged(ctl):
    p0, _ = _two_leg(ctl, 12.0)
    state = _state_shifted(ctl, p0, 0.01)
    fb = at.AttitudeFeedback(CFG, ("b",))
    for k in range(100):
        body, _ = fb.correct(state, dataclasses.replace(p0, t=12.0 + k * 0.002))
    x0 = float(np.linalg.norm(body))
    assert x0 > 0.005
    bad = dataclasses.replace(state, q_rad=np.full((4, 3), np.nan))
    prev = body
    for k in range(1, 1500):  # critically damped back to zero (decay_s), without a jump
        body, _ = fb.correct(bad, dataclasses.replace(p0, t=12.2 + k * 0.002))
        assert float(np.linalg.norm(body - prev)) < 4e-4  # the PI ran at ki e = 0.07 m/s
        prev = body
    assert float(np.linalg.norm(body)) < 0.01 * x0
    # the tilt LQR input: a level body gives no correction at all
    tilt = at.AttitudeFeedback(_cfg(translation_input="tilt"), ("b",))
    assert not tilt.com_input
    for k in range(50):
        body, _ = tilt.correct(state, dataclasses.replace(p0, t=12.0 + k * 0.002))
    assert not body.any()


# ----------------------------------------------------------------- touchdown = contact


def test_sole_vertical_force_inverts_the_legs_statics(ctl):
    p, _ = _two_leg(ctl, 12.0)
    q = ctl.kin.ik(p.feet_m - p.body_m).q_rad
    push = np.array([[0.0, 0.0, -5.0], [1.0, -2.0, -40.0], [0.0, 0.0, 0.0], [3.0, 1.0, -90.0]])
    tau = ctl.kin.joint_torques(q, push) + ctl.mass.gravity_torques(q)
    f = at.sole_vertical_force(ctl.kin, ctl.mass, q, tau)
    assert f == pytest.approx([5.0, 40.0, 0.0, 90.0], abs=1e-9)


def _descent(ctl, leg: int):
    """Plans of one swing of ``leg``: two in its descent below the swing gate, one in
    the stance after it, and its next swing at s = 0.25 and 0.6."""
    ts = np.arange(0.0, 40.0, 0.01)
    plans = [ctl.plan(float(t)) for t in ts]
    k = next(
        n
        for n, p in enumerate(plans)
        if p.mode == "walk"
        and p.swing[leg] is not None
        and p.swing[leg] > 0.7
        and 0.01 < p.swing_height_m[leg] < 0.03
    )
    stance = next(n for n in range(k, len(plans)) if plans[n].swing[leg] is None) + 50
    nxt = [
        next(n for n in range(stance, len(plans)) if (plans[n].swing[leg] or 0.0) >= s)
        for s in (0.25, 0.6)
    ]
    return plans[k], plans[k + 5], plans[stance], plans[nxt[0]], plans[nxt[1]]


def _landed(ctl, p, leg: int, sole_z: float, force_n: float) -> RobotState:
    """Level, at the planned body; ``leg``'s sole at world height sole_z pressed up by
    force_n, the other legs as planned."""
    feet = p.feet_m.copy()
    feet[leg, 2] = sole_z
    q = ctl.kin.ik(feet - p.body_m).q_rad
    f = np.zeros((4, 3))
    f[leg, 2] = -force_n
    tau = ctl.kin.joint_torques(q, f) + ctl.mass.gravity_torques(q)
    return RobotState(q_rad=q, qd_radps=np.zeros((4, 3)), tau_nm=tau)


def test_a_sole_that_lands_early_stays_where_it_landed_and_lifts_from_there(ctl):
    leg = LEGS.index("fr")
    d0, d1, stance, mid, late = _descent(ctl, leg)
    z_step = float(d0.feet_m[leg, 2]) + 0.012  # the sole met ground 12 mm above its plan
    cfg = _cfg(touchdown="contact", touchdown_confirm_s=0.0)  # confirmation: next test
    thr = cfg.attitude.touchdown_force_n
    preload = at._TOUCHDOWN_PRELOAD_M
    # touchdown plan follows the plan; a light touch, or a sole pressed up but not above
    # its command (a fast swing's inertia), is not a landing
    z_lag = float(d0.feet_m[leg, 2]) + 0.5 * cfg.attitude.touchdown_stop_m
    plan = _cfg(touchdown="plan")
    for c, z, force in ((plan, z_step, 3 * thr), (cfg, z_step, 0.5 * thr), (cfg, z_lag, 3 * thr)):
        fb = at.AttitudeFeedback(c, ("c",))
        _, feet = fb.correct(_landed(ctl, d0, leg, z, force), d0)
        assert feet[leg, 2] == 0.0
    fb = at.AttitudeFeedback(cfg, ("c",))
    _, feet = fb.correct(_landed(ctl, d0, leg, z_step, 2 * thr), d0)
    assert feet[leg, 2] == pytest.approx(z_step - preload - d0.feet_m[leg, 2], abs=1e-9)
    assert not feet[[i for i in range(4) if i != leg]].any()
    # the plan goes on down: the command stays at the sole (less the preload)
    _, feet = fb.correct(_landed(ctl, d1, leg, z_step, 2 * thr), d1)
    assert d1.feet_m[leg, 2] < d0.feet_m[leg, 2]
    assert d1.feet_m[leg, 2] + feet[leg, 2] == pytest.approx(z_step - preload, abs=1e-9)
    # it stands there through its stance (the plan has it on the ground, z = 0)
    _, feet = fb.correct(_landed(ctl, stance, leg, z_step, 60.0), stance)
    assert stance.feet_m[leg, 2] + feet[leg, 2] == pytest.approx(z_step - preload, abs=1e-9)
    # and lifts from there, the offset gone by mid-swing (smoothstep5 over the first half)
    s = mid.swing[leg]
    _, feet = fb.correct(_landed(ctl, mid, leg, 0.1, 0.0), mid)
    expect = (z_step - preload) * (1.0 - at.smoothstep5(2.0 * s))
    assert feet[leg, 2] == pytest.approx(expect, abs=1e-9) and 0.0 < expect < z_step
    _, feet = fb.correct(_landed(ctl, late, leg, 0.1, 0.0), late)
    assert feet[leg, 2] == 0.0


def test_a_landing_counts_once_it_has_lasted_touchdown_confirm_s(ctl):
    """A sole that reads as landed for less than touchdown_confirm_s (a fast swing
    decelerating in the air) is not held; one that reads so for longer is."""
    leg = LEGS.index("fr")
    d0, *_ = _descent(ctl, leg)
    cfg = _cfg(touchdown="contact")
    confirm = cfg.attitude.touchdown_confirm_s
    assert confirm == 0.02
    z_step = float(d0.feet_m[leg, 2]) + 0.012
    force = 2 * cfg.attitude.touchdown_force_n
    landed = _landed(ctl, d0, leg, z_step, force)
    fb = at.AttitudeFeedback(cfg, ("c",))
    for k in range(5):  # 8 ms of it
        _, feet = fb.correct(landed, dataclasses.replace(d0, t=d0.t + 0.002 * k))
        assert feet[leg, 2] == 0.0
    _, feet = fb.correct(_landed(ctl, d0, leg, 0.1, 0.0), dataclasses.replace(d0, t=d0.t + 0.01))
    for k in range(11):  # it let go: starts again, 20 ms of it
        _, feet = fb.correct(landed, dataclasses.replace(d0, t=d0.t + 0.012 + 0.002 * k))
        assert (feet[leg, 2] > 0.0) == (k == 10)


def test_no_landing_is_seen_above_the_swing_gate(ctl):
    # (c), (d) move the sole there, whose inertia reads as a force
    leg = LEGS.index("fr")
    cfg = _cfg(touchdown="contact")
    ts = np.arange(0.0, 40.0, 0.01)
    high = next(
        p
        for p in (ctl.plan(float(t)) for t in ts)
        if p.mode == "walk"
        and p.swing[leg] is not None
        and p.swing[leg] > 0.5
        and p.swing_height_m[leg] > cfg.attitude.swing_min_height_m
    )
    fb = at.AttitudeFeedback(cfg, ("c",))
    z = float(high.feet_m[leg, 2])
    _, feet = fb.correct(_landed(ctl, high, leg, z, 10 * cfg.attitude.touchdown_force_n), high)
    assert feet[leg, 2] == 0.0


def test_a_sole_meeting_ground_at_its_planned_landing_follows_the_plan(ctl):
    leg = LEGS.index("fr")
    cfg = _cfg(touchdown="contact")
    ts = np.arange(0.0, 40.0, 0.01)
    last = next(
        p
        for p in (ctl.plan(float(t)) for t in ts)
        if p.mode == "walk"
        and p.swing[leg] is not None
        and p.swing[leg] > 0.9
        and 0.0 < p.swing_height_m[leg] < cfg.attitude.touchdown_min_height_m
    )
    fb = at.AttitudeFeedback(cfg, ("c",))
    z = float(last.feet_m[leg, 2])
    _, feet = fb.correct(_landed(ctl, last, leg, z, 10 * cfg.attitude.touchdown_force_n), last)
    assert feet[leg, 2] == 0.0 and fb.diagnostics()["touchdown"] == ""
