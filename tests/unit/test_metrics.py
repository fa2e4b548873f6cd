"""The scenario figures (lockstep.metrics.Metrics) on synthetic plant truths: each figure
against a value worked out by hand."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from titan_daemon.config import load_config
from titan_daemon.control.support import polygon_margin
from titan_daemon.lockstep.metrics import RESTING_S, RESTING_TILT_DEG, Metrics

CFG = load_config(None)
FEET = np.array([[0.25, 0.25, 0.0], [0.25, -0.25, 0.0], [-0.25, 0.25, 0.0], [-0.25, -0.25, 0.0]])


def _truth(
    *,
    x=0.0,
    com_x=None,
    z=0.25,
    roll=0.0,
    tau=0.0,
    contact=(True, True, True, True),
    fz=(50.0, 50.0, 50.0, 50.0),
):
    q = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    return SimpleNamespace(
        body_pos_m=np.array([x, 0.0, z]),
        body_quat=q,
        body_rpy_rad=np.array([roll, 0.0, 0.0]),
        com_pos_m=np.array([x if com_x is None else com_x, 0.0, z]),
        tau_nm=np.full(12, float(tau)),
        qd_radps=np.zeros(12),
        foot_pos_m=FEET.copy(),
        foot_contact=np.array(contact),
        foot_force_n=np.array([[0.0, 0.0, f] for f in fz]),
    )


def _plan(*, support=(True, True, True, True), swing=(None,) * 4, heights=(0.0,) * 4):
    diag = None
    if sum(support) == 2:
        legs = tuple(leg for leg, s in zip(("fl", "fr", "rl", "rr"), support, strict=True) if s)
        diag = (0.0, 0.0, legs)
    return SimpleNamespace(
        mode="walk",
        support=tuple(support),
        swing=tuple(swing),
        swing_height_m=np.array(heights),
        support_diagonal=diag,
        gait=SimpleNamespace(cycle=0, half=0),
    )


def test_polygon_margin_is_the_distance_to_the_nearest_edge():
    square = FEET[:, :2]
    assert polygon_margin(np.zeros(2), square) == pytest.approx(0.25)
    assert polygon_margin(np.array([0.2, 0.0]), square) == pytest.approx(0.05)
    assert polygon_margin(np.array([0.3, 0.0]), square) == pytest.approx(-0.05)
    tri = FEET[[0, 1, 2], :2]  # fl fr rl: the hypotenuse runs fr -> rl through the centre
    assert polygon_margin(np.zeros(2), tri) == pytest.approx(0.0, abs=1e-12)


def test_distance_follows_the_centre_of_mass_and_the_commanded_speed():
    m = Metrics.for_config(CFG)
    for k in range(101):
        t = 0.01 * k
        m.update(_truth(x=0.05 + 0.2 * t, com_x=0.2 * t), _plan(), 0.01, t)
    r = m.result()
    assert r["distance_m"] == pytest.approx(0.2)
    assert r["distance_commanded_m"] == pytest.approx(CFG.gait.speed_mps * 1.0)
    assert r["distance_ratio"] == pytest.approx(0.2 / CFG.gait.speed_mps)


def test_centre_of_pressure_margin_and_distance_to_the_diagonal():
    m = Metrics.for_config(CFG)
    # four feet, the front ones carrying three times the rear: CoP at x = 0.125
    m.update(_truth(fz=(75, 75, 25, 25)), _plan(), 0.002, 0.0)
    # planned two-leg support on fr-rl, but fl still touches with 10 N: the CoP leaves
    # the diagonal x + y = 0 towards fl, by |x + y| / sqrt(2)
    two = _plan(support=(False, True, True, False), swing=(0.5, None, None, 0.5))
    m.update(_truth(fz=(10, 60, 40, 0), contact=(True, True, True, False)), two, 0.002, 0.002)
    r = m.result()
    x, y = (2.5 + 15 - 10) / 110, (2.5 - 15 + 10) / 110
    off = abs(x + y) / math.sqrt(2)
    assert r["cop_to_diagonal_max_m"] == pytest.approx(off)
    # inside the triangle fl fr rl by that much, less than the four-leg tick's 0.125
    assert r["support_margin_min_m"] == pytest.approx(off)


def test_saturation_counts_ticks_with_a_joint_at_its_peak_torque():
    m = Metrics.for_config(CFG)
    peak = CFG.actuator.peak_torque_nm
    for k in range(10):
        m.update(_truth(tau=peak if k < 3 else 0.5 * peak), _plan(), 0.002, 0.002 * k)
    r = m.result()
    assert r["saturation_fraction"] == pytest.approx(0.3)
    assert set(r["torque_ratio_max"]) == {j.name for j in CFG.joints}
    assert max(r["torque_ratio_max"].values()) == pytest.approx(1.0)


def test_fell_counts_a_tilt_beyond_the_safety_limit_and_resting_on_a_swing_leg():
    m = Metrics.for_config(CFG)
    m.update(_truth(roll=math.radians(CFG.control.tilt_limit_deg - 1)), _plan(), 0.002, 0.0)
    assert not m.fell
    m.update(_truth(roll=math.radians(CFG.control.tilt_limit_deg + 1)), _plan(), 0.002, 0.0)
    assert m.fell and "beyond the limit" in m.result()["fell_reason"]

    swing = _plan(support=(False, True, True, False), swing=(0.5, None, None, 0.5))
    swing.swing_height_m = np.array([0.05, 0.0, 0.0, 0.05])
    dt = 0.002
    n = round(RESTING_S / dt)
    for tilt_deg, falls in ((1.0, False), (RESTING_TILT_DEG + 2.0, True)):
        m = Metrics.for_config(CFG)
        truth = _truth(roll=math.radians(tilt_deg))
        for k in range(n - 2):
            m.update(truth, swing, dt, k * dt)
        assert not m.fell and m.result()["swing_contacts"] == 2  # both swing soles down
        for k in range(n - 2, n + 2):
            m.update(truth, swing, dt, k * dt)
        # level: a sole that met unknown ground early; tilted: the robot leans on it
        assert m.fell is falls
        if falls:
            assert "resting on the swing leg" in m.result()["fell_reason"]


def test_swing_strikes_are_the_swing_contacts_in_mid_swing():
    # fl touches at s = 0.5 (a strike), rr at s = 0.9 and 0.1 (the ends of a swing: an
    # early touch-down on unknown ground, a late lift-off): all three are swing contacts
    m = Metrics.for_config(CFG)
    heights = (0.05, 0.0, 0.0, 0.05)
    sup = (False, True, True, False)
    m.update(
        _truth(contact=(False, True, True, False)),
        _plan(support=sup, swing=(0.5, None, None, 0.9), heights=heights),
        0.002,
        0.0,
    )
    m.update(
        _truth(contact=(True, True, True, True)),
        _plan(support=sup, swing=(0.5, None, None, 0.9), heights=heights),
        0.002,
        0.002,
    )
    m.update(
        _truth(contact=(False, True, True, False)),
        _plan(support=sup, swing=(0.5, None, None, 0.1), heights=heights),
        0.002,
        0.004,
    )
    m.update(
        _truth(contact=(False, True, True, True)),
        _plan(support=sup, swing=(0.5, None, None, 0.1), heights=heights),
        0.002,
        0.006,
    )
    r = m.result()
    assert r["swing_contacts"] == 3 and r["swing_strikes"] == 1
