"""The paper's experiment scenarios in closed loop (titan_daemon/scenario_paper.py).

What the issue asks to hold, each at the scenario defaults and at one other setting. The
walks run at the scenario durations (shorter ones do not show the criteria: the walk
starts after a one-cycle pre-sway); the push runs observe 2 s instead of 3. Criteria the simulation
does not show are strict xfails whose reason gives the figures (the closing note of the
issue explains them); they turn into failures the day they hold.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import pytest

from titan_daemon.config import Config
from titan_daemon.scenario import SCENARIOS, run_scenario
from titan_daemon.scenario_paper import (
    GENERALIZED_TROT,
    TwoLegStand,
    run_push_one,
    settling_time,
    with_scenario,
)

CFG = Config()


def _with(cfg: Config, **sections) -> Config:
    return dataclasses.replace(
        cfg,
        **{
            name: dataclasses.replace(getattr(cfg, name), **keys) for name, keys in sections.items()
        },
    )


def test_scenarios_are_registered():
    for name in ("generalized-trot", "step", "push"):
        assert name in SCENARIOS


def test_scenario_settings_keep_explicit_overrides():
    cfg = with_scenario(_with(CFG, gait={"cycle_s": 2.0}), GENERALIZED_TROT)
    assert cfg.gait.cycle_s == 2.0  # --set wins
    assert cfg.gait.duty_factor == 0.65 and cfg.gait.lift_height_m == 0.08
    assert CFG.gait.cycle_s == Config().gait.cycle_s  # nothing changed in place


def test_two_leg_stand_plans_a_lasting_two_leg_phase():
    ctl = TwoLegStand(CFG)
    ctl.lift(1.0, ("fr", "rl"), 0.08, 1.0)
    assert ctl.plan(0.5).mode == "stand"
    mid, held = ctl.plan(1.5), ctl.plan(30.0)
    assert mid.mode == held.mode == "walk" and held.support == (False, True, True, False)
    assert held.support_diagonal[2] == ("fr", "rl")
    assert held.swing_height_m[0] == pytest.approx(0.08)
    assert held.swing_height_m[3] == pytest.approx(0.08)
    assert 0.0 < mid.swing_height_m[0] < 0.08
    with pytest.raises(ValueError, match="support"):
        ctl.lift(0.0, ("fl", "fr"), 0.08, 1.0)


def test_settling_time():
    import numpy as np

    t = np.linspace(0.0, 1.0, 11)
    phi = np.array([5, 4, 3, 2, 1, 0.5, 0.1, 0.05, 0.0, 0.0, 0.0])
    assert settling_time(t, phi, 0.0, 0.2) == pytest.approx(0.6)
    assert settling_time(t, phi + 1.0, 0.0, 0.2) == math.inf


# ----------------------------------------------------------------------------- push


def _push(feedback: str, tilt: float, **att) -> dict:
    cfg = _with(
        CFG,
        control={"feedback": feedback},
        gait={"lift_height_m": 0.08},
        attitude=att or {},
    )
    return asyncio.run(run_push_one(cfg, tilt_deg=tilt, observe_s=2.0))


@pytest.mark.slow
@pytest.mark.timeout(90)
@pytest.mark.parametrize(("small", "large", "lift"), [(4.0, 8.0, 0.08), (5.0, 7.5, 0.10)])
def test_push_without_control_recovers_only_from_small_tilts(small, large, lift):
    """Sec. 4.1: the soles bring the body back below about 8 deg (here about 6.5 deg with
    the controller's soft support legs); beyond it the body falls onto a lifted leg."""
    cfg = _with(CFG, gait={"lift_height_m": lift})
    ok = asyncio.run(run_push_one(cfg, tilt_deg=small, observe_s=2.5))
    bad = asyncio.run(run_push_one(cfg, tilt_deg=large, observe_s=2.0))
    assert ok["recovered"] and ok["swing_contact_ticks"] == 0
    assert abs(ok["phi1_final_deg"]) < 0.5
    assert not bad["recovered"] and bad["swing_contact_ticks"] > 0
    assert abs(bad["phi1_final_deg"]) > 8.0


@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize("method", ["b", "d", "bc"])
def test_feedback_keeps_the_two_leg_stand_at_rest(method):
    """The sign/gain bug of the first closed loop: the free-pivot regulators tipped the
    robot over from rest on its soles ((d) to 20 deg); with the feedback band they stay
    out of the soles' elastic range and the stand stays level."""
    r = _push(method, 0.0)
    assert abs(r["phi1_rest_deg"]) < 0.3 and r["phi1_peak_deg"] < 0.3
    assert r["swing_contact_ticks"] == 0


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.xfail(
    strict=True,
    reason="push 8 deg (scenario defaults): no method settles (bc peak 9.3 deg, final "
    "-4.3 deg, 141 swing-contact ticks; b peak 12.3 deg). Body translation is non-minimum-"
    "phase: unstable pole 5.0/s, zero 6.27/s (attitude.position_input_pole_zero), so the "
    "tilt first grows (>= 3.7x at 660 N/deg, limit 100 N); (c)'s reaction torque must lower "
    "the falling side's lifted sole, 3 cm above ground at 8 deg (scenario_paper doc)",
)
def test_push_bc_recovers_where_the_soles_alone_do_not():
    bc = _push("bc", 8.0)
    none = _push("none", 8.0)
    assert not none["recovered"]
    assert bc["recovered"]


# ----------------------------------------------------------------------------- walks


def _walk(name: str, feedback: str, **sections) -> dict:
    """Scenario ``name`` at its default duration with ``feedback`` and config overrides
    per section (``gait={...}``, ``sim={...}``)."""
    return run_scenario(_with(CFG, control={"feedback": feedback}, **sections), name, None)


@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize(
    "gait",
    [
        {},
        pytest.param(
            {"speed_mps": 0.05},
            marks=pytest.mark.xfail(
                reason="at 0.05 m/s the feedforward alone keeps phi1 at 0.15 deg rms (inside "
                "the feedback band): nothing to halve"
            ),
        ),
    ],
    ids=["defaults", "speed-0.05"],
)
def test_generalized_trot_bc_halves_phi1(gait):
    """Fig. 20, 21: phi1_rms with bc at most half of that without feedback, over the
    scenario's four cycles (measured: none 11.1 deg, bc 4.6 deg; over two cycles the
    ratio is 0.71, the first falls are alike)."""
    none = _walk("generalized-trot", "none", gait=gait)
    bc = _walk("generalized-trot", "bc", gait=gait)
    assert not none["fell"] and not bc["fell"]
    assert none["phi1_rms_deg"] > 1.0  # the feedforward alone tilts at this slow cycle
    assert bc["phi1_rms_deg"] <= 0.5 * none["phi1_rms_deg"]


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sim", [{}, {"step_height_m": 0.04}], ids=["defaults", "height-0.04"])
def test_step_without_feedback_tilts_or_strikes(sim):
    """Fig. 23: without control the body tilts strongly or a swing leg touches the
    ground (the scenario's 20 s: one cycle of four-leg pre-sway, one cycle of walk)."""
    r = _walk("step", "none", sim=sim)
    assert r["phi1_max_deg"] > 5.0 or r["swing_contacts"] > 0


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.xfail(
    strict=True,
    reason="step, scenario defaults (20 s): none phi1_max 22.3 deg, 11 swing contacts; bc "
    "phi1_max 13.5 deg (0.61 of none's), 24 swing contacts, 15 of them while (c) lowers "
    "that sole (its reaction torque needs the falling side's sole to go down); capping the "
    "lowering at the tilt-corrected clearance: 139 contacts (scenario_paper doc)",
)
def test_step_bc_no_swing_contact_and_half_the_tilt():
    none = _walk("step", "none")
    bc = _walk("step", "bc")
    assert bc["swing_contacts"] == 0
    assert bc["phi1_max_deg"] <= 0.5 * none["phi1_max_deg"]
