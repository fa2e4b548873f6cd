"""Closed loop through the whole CAN path in lockstep sim time (controller -> drivers ->
virtual CAN -> emulated joints -> MuJoCo -> emulated sensors -> drivers).

The flat-trot and energy tests assert the walking criteria at the default gait (trot,
T = 1 s, 0.2 m/s) and at half that speed; every figure comes from the plant's truth
(metrics.Metrics), not from what the controller believes."""

from __future__ import annotations

import dataclasses
import json

import pytest

from titan_daemon.cli import main
from titan_daemon.config import load_config
from titan_daemon.lockstep import metrics, scenario, walks

pytestmark = [pytest.mark.slow]

SPEEDS = [pytest.param(None, id="default_0.2mps"), pytest.param(0.1, id="0.1mps")]
# The plant's soles are 0.052 m square pads (sim_bus/models/titan8.xml): a ZMP more than
# their half width (0.026 m) from the diagonal leaves the soles in the worst direction.
PAD_HALF_WIDTH_M = 0.026


def config(speed: float | None):
    return load_config(None, [] if speed is None else [f"gait.speed_mps={speed}"])


@pytest.mark.timeout(60)
def test_stand_holds_height_and_attitude_through_the_can_path(monkeypatch):
    monkeypatch.setattr(walks, "STAND_HOLD_S", 1.0)
    r = scenario.run_scenario(load_config(None), "stand")
    assert not r["fell"]
    assert r["missing_replies"] == 0 and r["ik_faults"] == 0
    assert r["sim_time_s"] == pytest.approx(2.0 + 1.0 + 1.0 + 0.002, abs=0.01)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("speed", SPEEDS)
def test_flat_trot_20_s_meets_the_issue_criteria(speed):
    """20 s of walking: no fall, >= 90 % of the commanded distance, phi1 under 3 deg, no
    swing-leg contact, and the ZMP near the support diagonal (on the soles)."""
    cfg = config(speed)
    r = scenario.run_scenario(cfg, "flat-trot")
    T = cfg.gait.cycle_s
    assert walks.FLAT_TROT_S == 20.0
    # stand-up, 1 s of standing, 20 s of walking (one cycle of it is the pre-sway), the
    # post-sway and 0.5 s of rest
    assert r["sim_time_s"] >= cfg.control.stand_up_s + 1.0 + 20.0 + T
    assert not r["fell"]
    assert r["missing_replies"] == 0 and r["ik_faults"] == 0
    # the support phases run from the end of the pre-sway to the stop request
    commanded = cfg.gait.speed_mps * (20.0 - T)
    assert r["distance_commanded_m"] == pytest.approx(commanded, abs=0.01)
    assert r["distance_m"] >= 0.9 * commanded, r
    assert r["phi1_max_deg"] < 3.0, r
    assert r["swing_contacts"] == 0, r
    assert r["zmp_to_diagonal_max_m"] < PAD_HALF_WIDTH_M, r
    assert r["zmp_to_diagonal_rms_m"] < PAD_HALF_WIDTH_M / 2, r


@pytest.mark.timeout(150)
@pytest.mark.parametrize("speed", SPEEDS)
def test_energy_3d_sway_costs_less_than_the_lateral_sway(speed):
    """Table II's ordering: the 3D sway trajectory needs less energy and has a lower
    specific resistance than the conventional lateral-only one. (At 0.2 m/s the lateral
    sway asks a knee for more torque than the actuators give: the energy scenario walks it
    with gait.torque_check = report, and the result says so.)"""
    cfg = scenario.scenario_config(
        "energy", None, [] if speed is None else [f"gait.speed_mps={speed}"]
    )
    runs = {}
    for sway in ("lateral", "3d"):
        c = dataclasses.replace(cfg, gait=dataclasses.replace(cfg.gait, sway=sway))
        runs[sway] = scenario.run_scenario(c, "flat-trot", duration_s=8.0)
    assert not runs["3d"]["fell"] and not runs["lateral"]["fell"]
    assert runs["3d"]["torque_check"] is None
    if speed is None:
        assert "feedforward torque" in runs["lateral"]["torque_check"]
    assert runs["3d"]["energy_j"] < runs["lateral"]["energy_j"], runs
    assert runs["3d"]["specific_resistance"] < runs["lateral"]["specific_resistance"], runs


@pytest.mark.timeout(60)
def test_scenario_json_shape_and_bad_override_exit_2(capsys):
    assert main(["scenario", "stand", "--json", "--set", "gait.duty_factor=0.9"]) == 2
    assert "gait.duty_factor" in capsys.readouterr().err
    assert main(["scenario", "flat-trot", "--duration", "1.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in (
        "scenario",
        "feedback",
        "sim_time_s",
        "wall_time_s",
        "distance_m",
        "distance_commanded_m",
        "distance_ratio",
        "mean_speed_mps",
        "lateral_drift_m",
        "yaw_drift_deg",
        "phi1_rms_deg",
        "phi1_max_deg",
        "zmp_to_diagonal_rms_m",
        "zmp_to_diagonal_max_m",
        "swing_contacts",
        "fell",
        "energy_j",
        "specific_resistance",
    ):
        assert k in out, k
    assert out["scenario"] == "flat-trot" and out["feedback"] == "none"
    assert out["distance_commanded_m"] == pytest.approx(0.2 * 0.5, abs=0.01)


# ----------------------------------------------------------------------------- metrics


def _fake(t, com, quat=(1.0, 0.0, 0.0, 0.0), contact=(True,) * 4, swing_height=0.0):
    """A PlantTruth-like and a Plan-like object in two-leg support on fr + rl."""
    from types import SimpleNamespace

    import numpy as np

    feet = np.array([[0.2, 0.35, 0.0], [0.2, -0.35, 0.0], [-0.2, 0.35, 0.0], [-0.2, -0.35, 0.0]])
    truth = SimpleNamespace(
        tau_nm=np.zeros(12),
        qd_radps=np.zeros(12),
        body_rpy_rad=np.zeros(3),
        body_pos_m=np.array([com[0], com[1], 0.25]),
        body_quat=np.asarray(quat),
        com_pos_m=np.asarray(com, dtype=float),
        foot_pos_m=feet,
        foot_contact=np.asarray(contact),
    )
    plan = SimpleNamespace(
        mode="walk",
        swing=(0.5, None, None, 0.5),
        swing_height_m=np.array([swing_height, 0.0, 0.0, swing_height]),
        support=(False, True, True, False),
        support_diagonal=(0.0, 0.0, ("fr", "rl")),
        gait=SimpleNamespace(cycle=0, half=0),
    )
    return truth, plan


@pytest.mark.timeout(30)
@pytest.mark.parametrize(("n", "window"), [(5, 5), (26, 25), (40, 25), (300, 51)])
def test_savgol_second_derivative_matches_scipy_and_is_exact_on_cubics(n, window):
    import numpy as np
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, 3)).cumsum(axis=0)
    got = metrics.savgol_second_derivative(x, window, 0.002)
    want = savgol_filter(x, window, 3, deriv=2, delta=0.002, axis=0, mode="interp")
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    t = 0.002 * np.arange(n)
    cubic = 3.0 - t + 2.0 * t**2 - 5.0 * t**3  # a cubic fit is the cubic: d2 = 4 - 30 t
    np.testing.assert_allclose(metrics.savgol_second_derivative(cubic, window, 0.002), 4 - 30 * t)
    with pytest.raises(ValueError, match="window"):
        metrics.savgol_second_derivative(x, 4, 0.002)


def test_metrics_zmp_is_smoothed_and_phi1_is_the_tilt_about_the_true_diagonal():
    import math

    import numpy as np

    from titan_daemon.control.support import line_distance, support_line

    dt = 0.002
    rng = np.random.default_rng(0)
    m = metrics.Metrics(19.0, 0.25, 0.2)
    w, amp, z = 2 * math.pi * 2.0, 0.02, 0.24
    ts = np.arange(0.0, 0.5, dt)
    for t in ts:  # a CoM swaying sideways, sampled with 10 um of noise
        c = np.array([0.1 * t, amp * math.sin(w * t), z]) + rng.normal(0.0, 1e-5, 3)
        m.update(*_fake(t, c), dt, t)
    theta, d = support_line((0.2, -0.35), (-0.2, 0.35))
    # exact ZMP of the noiseless motion: y - z ydd / g = amp sin(w t) (1 + z w^2 / g)
    exact = [
        abs(line_distance((0.1 * t, amp * math.sin(w * t) * (1 + z * w * w / 9.8)), theta, d))
        for t in ts
    ]
    got = m.zmp_distances()
    assert len(got) == len(ts)
    inner = slice(20, -20)  # the Savitzky-Golay edges extrapolate
    np.testing.assert_allclose(got[inner], np.asarray(exact)[inner], atol=2e-3)
    # a one-tick finite difference of the same samples would be off by about
    # z * 4 * 1e-5 / dt^2 = 2.4 m: that is what the smoothing is for.
    # phi1: a body turned by 2 deg about the diagonal's direction e = (-sin, cos, 0)
    m2 = metrics.Metrics(19.0, 0.25, 0.2)
    half = math.radians(2.0) / 2
    quat = (math.cos(half), -math.sin(theta) * math.sin(half), math.cos(theta) * math.sin(half), 0)
    m2.update(*_fake(0.0, (0.0, 0.0, 0.24), quat=quat), dt, 0.0)
    assert math.degrees(m2.phi1[0]) == pytest.approx(2.0, rel=1e-6)


def test_metrics_count_a_swing_foot_touching_the_ground_once_per_contact():
    m = metrics.Metrics(19.0, 0.25, 0.2)
    low, high = metrics.SWING_CLEARANCE_M / 2, 2 * metrics.SWING_CLEARANCE_M
    down = (True, True, True, True)
    up = (False, True, True, False)
    seq = [(down, low), (down, high), (down, high), (up, high), (down, high), (up, low)]
    for k, (contact, h) in enumerate(seq):  # lift-off, a drag, a clear swing, a stub
        m.update(*_fake(k * 0.002, (0.0, 0.0, 0.24), contact=contact, swing_height=h), 0.002, 0.0)
    # fl and rr: dragged at lift-off (one contact each, not one per tick), stubbed once
    assert m.swing_contacts == 4
