"""The paper's experiment scenarios in closed loop (titan_daemon/lockstep/paper_scenarios.py).

What the paper's experiments show, each at the scenario defaults and at one other setting. The
walks run at the scenario durations (shorter ones do not show the criteria: the walk
starts after a one-cycle pre-sway); the push runs observe 2 s instead of 3. Criteria the simulation
does not show are strict xfails whose reason gives the figures, each far from its limit;
they turn into failures the day they hold. A run that collapses onto its swing legs is
chaotic (its figures move between noise seeds and MuJoCo releases): comparisons of such
runs are reported by tests/bench/bench_paper_scenarios.py, with their spread, not asserted.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math

import pytest

from titan_daemon.config import Config
from titan_daemon.control.trot import TrotController
from titan_daemon.control.two_leg import TwoLegLift
from titan_daemon.lockstep import paper_scenarios
from titan_daemon.lockstep.paper_scenarios import run_push_one, settling_time
from titan_daemon.lockstep.scenario import (
    SCENARIOS,
    recording_labels,
    run_scenario,
    scenario_config,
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
    for name in ("generalized-trot", "step", "push", "payload", "mass-error"):
        assert name in SCENARIOS
    cfg = scenario_config("payload", None, ["sim.payload_kg=3"])
    assert cfg.sim.payload_kg == 3.0 and cfg.sim.payload_offset_m == (0.0, 0.15, 0.06)


@pytest.mark.timeout(30)
def test_mass_error_walks_each_plant_with_the_configs_feedback(monkeypatch):
    """One flat-trot walk per MASS_ERROR plant, the run labelled for its recording; the
    controller keeps the config (only sim.mass_scale differs)."""
    walked = []

    async def walk(c, *, walk_s, name, progress, observer):
        walked.append((c, walk_s, name, observer))
        return {"scenario": name, "feedback": c.control.feedback}

    monkeypatch.setattr(paper_scenarios, "run_walk", walk)
    cfg = scenario_config("mass-error", None, ["control.feedback=bc"])
    r = run_scenario(cfg, "mass-error", observer_for=lambda label, c, name: (label, name))
    assert recording_labels("mass-error") == ["heavy", "light"]
    assert [(x["label"], x["mass_scale"]) for x in r["runs"]] == [("heavy", 1.15), ("light", 0.85)]
    assert [(w[1], w[2], w[3]) for w in walked] == [
        (12.0, "mass-error/heavy", ("heavy", "mass-error/heavy")),
        (12.0, "mass-error/light", ("light", "mass-error/light")),
    ]
    for c, *_ in walked:
        assert dataclasses.replace(c, sim=cfg.sim) == cfg
    assert (r["scenario"], r["feedback"]) == ("mass-error", "bc")


def test_scenario_settings_yield_to_every_explicit_override():
    cfg = scenario_config("generalized-trot", None, ["gait.cycle_s=2.0"])
    assert cfg.gait.cycle_s == 2.0  # --set wins
    assert cfg.gait.duty_factor == 0.65 and cfg.gait.lift_height_m == 0.08
    # an override equal to the config default wins too (it used to be dropped)
    assert scenario_config("generalized-trot", None, ["gait.cycle_s=1.0"]).gait.cycle_s == 1.0
    assert scenario_config("step", None, ["gait.sway=3d"]).gait.sway == "3d"
    assert scenario_config("flat-trot") == Config()


def test_two_leg_stand_plans_a_lasting_two_leg_phase():
    ctl = TrotController(CFG, plan_override=TwoLegLift(1.0, ("fr", "rl"), 0.08, 1.0))
    assert ctl.plan(0.5).mode == "stand"
    mid, held = ctl.plan(1.5), ctl.plan(30.0)
    assert mid.mode == held.mode == "walk" and held.support == (False, True, True, False)
    assert held.support_diagonal[2] == ("fr", "rl")
    assert held.swing_height_m[0] == pytest.approx(0.08)
    assert held.swing_height_m[3] == pytest.approx(0.08)
    assert 0.0 < mid.swing_height_m[0] < 0.08
    with pytest.raises(ValueError, match="support"):
        TwoLegLift(0.0, ("fl", "fr"), 0.08, 1.0)


def test_settling_time():
    import numpy as np

    t = np.linspace(0.0, 1.0, 11)
    phi = np.array([5, 4, 3, 2, 1, 0.5, 0.1, 0.05, 0.0, 0.0, 0.0])
    assert settling_time(t, phi, 0.0, 0.2) == pytest.approx(0.6)
    assert settling_time(t, phi + 1.0, 0.0, 0.2) == math.inf


# ----------------------------------------------------------------------------- push


def _push(feedback: str, tilt: float, observe_s: float = 2.0, **att) -> dict:
    cfg = _with(
        CFG,
        control={"feedback": feedback},
        gait={"lift_height_m": 0.08},
        attitude=att or {},
    )
    return asyncio.run(run_push_one(cfg, tilt_deg=tilt, observe_s=observe_s))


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
@pytest.mark.parametrize("tilt", [8.0, 10.0])
def test_push_beyond_the_soles_bc_catches_and_settles_level(tilt):
    """Beyond the tilt the soles bring back (about 6.5 deg), the uncontrolled robot rests
    on a lifted leg (test above); bc's catch (attitude.catch_tilt_deg) puts the swing
    soles down, rights the body, re-centres and lifts them again: back within 1 deg for
    good in 0.78 and 0.74 s (8 and 10 deg), no fault. (Within 0.2 deg it takes 1.4 and
    4.8 s: after the lift (b)'s integral keeps a wobble of +-0.35 deg at about 0.6 Hz
    on the soles, a knife edge for that band.)"""
    r = _push("bc", tilt, observe_s=4.0)
    assert not r["fell"] and not r["faults"] and r["swing_contact_ticks"] > 0  # caught
    assert r["settling_time_1deg_s"] < 1.5
    assert abs(r["phi1_final_deg"] - r["phi1_rest_deg"]) < 0.6
    assert r["phi1_peak_deg"] < tilt + 1.0


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_push_beyond_the_soles_bc_without_the_catch_does_not_recover():
    """The catch is what recovers it: the regulators alone do not (paper_scenarios doc)."""
    r = _push("bc", 8.0, observe_s=2.0, catch_tilt_deg=0.0)
    assert not r["recovered"] and r["settling_time_1deg_s"] is None


# ----------------------------------------------------------------------------- walks


def _walk(name: str, feedback: str, **sections) -> dict:
    """Scenario ``name`` at its default duration with ``feedback`` and config overrides
    per section (``gait={...}``, ``sim={...}``), applied as ``--set`` would."""
    overrides = [f"control.feedback={feedback}"]
    overrides += [
        f"{sec}.{k}={json.dumps(v)}" for sec, keys in sections.items() for k, v in keys.items()
    ]
    return run_scenario(scenario_config(name, None, overrides), name, None)


@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize("feedback", ["none", "bc"])
def test_a_sideways_push_while_walking_is_recovered(feedback):
    """walk-push: 100 N for 0.1 s sideways in the flat trot. The soles recover it without
    feedback (phi1 max 2.9 deg), and bc does no harm (3.5 deg): its integral rests while
    the measured offset changes fast (attitude.com_rate_limit_mps; without that rest bc
    fell onto a swing leg)."""
    cfg = scenario_config("walk-push", None, [])
    assert cfg.sim.push_time_s == 6.25 and cfg.sim.push_force_n == (0.0, 100.0, 0.0)
    r = _walk("walk-push", feedback)
    assert r["push"]["force_n"] == [0.0, 100.0, 0.0]
    assert not r["fell"] and not r["faults"] and r["final_state"] == "standing"
    assert r["swing_strikes"] == 0
    assert r["phi1_max_deg"] < 6.0


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_generalized_trot_slow_walk_feedback_does_no_harm():
    """Duty 0.65, cycle 3 s at 0.05 m/s: the feedforward alone walks level (no collapse,
    so the run is not chaotic) and bc changes nothing that matters: no swing contact,
    the tilt within 0.2 deg rms of the feedforward's."""
    none = _walk("generalized-trot", "none", gait={"speed_mps": 0.05})
    bc = _walk("generalized-trot", "bc", gait={"speed_mps": 0.05})
    for r in (none, bc):
        assert not r["fell"] and r["swing_contacts"] == 0
        assert r["phi1_max_deg"] < 2.0
    assert bc["phi1_rms_deg"] <= none["phi1_rms_deg"] + 0.2


@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize("feedback", ["none", "bc"])
def test_generalized_trot_walks_level(feedback):
    """The paper's Fig. 20, 21 setting (duty 0.65, T 3 s, 0.07 m/s) walks with the
    feedforward alone: the sway over the two-leg windows, the shift through the three-leg
    phases (control/trot.py). Measured: phi1 max 0.30 deg without feedback, 0.32 with bc
    (its (b) on the measured centre of mass acts at every tilt), no swing contact,
    distance ratio 0.99, no joint at its peak torque; the bounds are the issue's
    criteria, far from those figures."""
    r = _walk("generalized-trot", feedback)
    assert not r["fell"] and r["swing_contacts"] == 0
    assert r["phi1_max_deg"] < 5.0
    assert 0.9 < r["distance_ratio"] < 1.1
    assert r["saturation_fraction"] < 0.05
    assert abs(r["yaw_drift_deg"]) < 3.0


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sim", [{}, {"step_height_m": 0.04}], ids=["defaults", "height-0.04"])
def test_step_without_feedback_tilts_or_strikes(sim):
    """Fig. 23: without control the body tilts strongly or a swing leg touches the
    ground (measured with the 3D sway: it falls onto a swing leg, tilted 17.5 deg at 3 cm,
    11.1 deg at 4 cm)."""
    r = _walk("step", "none", sim=sim)
    assert r["phi1_max_deg"] > 5.0 or r["swing_contacts"] > 0


@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize("sim", [{}, {"step_height_m": 0.04}], ids=["defaults", "height-0.04"])
def test_step_bc_walks_over_the_step(sim):
    """Fig. 24, bc at its defaults: (b) on the measured centre of mass and swing soles that
    stay where they land (attitude.translation_input = com, attitude.touchdown = contact).
    No sole strikes the ground mid-swing, no fall, no fault, the walk ends standing, phi1
    within the issue's 5 deg where the feedforward alone falls onto its swing leg (17.5 /
    10.1 deg). Measured over noise seeds 0-2: phi1 max 2.5-2.7 deg at 3 cm, 2.4-3.1 deg at
    4 cm, no strike; its 2 (3 cm) to 5 (4 cm) swing contacts are all at the ends of a swing
    (the right front sole landing on the step above its plan, which any controller that
    does not know the step has; at 4 cm also the rear-left landing early as it does, a late
    lift-off), so swing_contacts == 0 is not asserted. With (b)'s tilt LQR and planned
    touchdowns instead it rocked and struck 5-17 times (paper_scenarios doc)."""
    r = _walk("step", "bc", sim=sim)
    assert not r["fell"] and not r["faults"] and r["final_state"] == "standing", r
    assert r["swing_strikes"] == 0, r
    assert r["phi1_max_deg"] < 5.0, r


def test_a_gait_the_actuators_cannot_carry_is_refused_before_the_run(capsys):
    """The daemon's plan-time torque check, in the scenarios too: the generalized trot with
    the sway over the whole half cycle asks a knee for ~20.5 N m of 18."""
    from titan_daemon.cli import main
    from titan_daemon.lockstep.walks import GaitRefused

    cfg = scenario_config("generalized-trot", None, ["gait.sway_window=half"])
    with pytest.raises(GaitRefused, match=r"_knee needs 2\d\.\d N m of feedforward torque"):
        run_scenario(cfg, "generalized-trot")
    assert main(["scenario", "generalized-trot", "--set", "gait.sway_window=half"]) == 2
    assert "peak torque 18 N m" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_the_centre_of_mass_measured_standing_levels_the_walk_with_an_unknown_payload():
    """2 kg on the body's left edge: the controller measures the centre of mass from its
    joint torques while it stands (control.com_estimation) and plans the model's off by
    the difference. Measured (MuJoCo 4.0.1 and 4.1.0 alike): phi1 max 8.9 -> 1.2 deg,
    swing contacts 50 -> 11, sideways drift 0.52 -> -0.08 m."""
    off = _walk("payload", "none", control={"com_estimation": False})
    on = _walk("payload", "none")
    assert off["phi1_max_deg"] > 5.0 and off["lateral_drift_m"] > 0.3
    assert on["phi1_max_deg"] < 3.0 and abs(on["lateral_drift_m"]) < 0.2
    assert on["swing_contacts"] < off["swing_contacts"] / 2


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("feedback", ["none", "bc"])
def test_the_flat_trot_walks_on_with_a_15_percent_model_mass_error(feedback):
    """The plant 15 % heavier, then lighter, than the [robot] masses the controller plans
    with. Measured (noise seeds 0-2 alike to 0.01 deg, MuJoCo 4.1.0), none / bc: heavy phi1
    max 1.08 / 1.26 deg, saturation 1.1 % (the rear hip pitches at their peak torque: at
    the right mass they reach 0.98 of it), distance ratio 0.99; light 1.54 / 1.50 deg, no
    saturation, 0.99. The heavy plant's 22 swing contacts are no strikes: it sags 5.8 mm
    lower on its PD legs, and every front sole lands at 88 % of its swing, 1.2 cm early."""
    r = _walk("mass-error", feedback)
    assert [x["label"] for x in r["runs"]] == ["heavy", "light"]
    for x in r["runs"]:
        assert not x["fell"] and x["faults"] == [] and x["ik_faults"] == 0, x["label"]
        assert x["final_state"] == "standing"
        assert x["swing_strikes"] == 0
        assert x["phi1_max_deg"] < 5.0
        assert x["saturation_fraction"] < 0.05
        assert 0.9 < x["distance_ratio"] < 1.1
