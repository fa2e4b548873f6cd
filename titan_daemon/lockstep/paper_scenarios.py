"""The scenarios of the paper's experiments (Sec. 4): attitude feedback in closed loop.

Run through ``titan-daemon scenario NAME`` (titan_daemon/lockstep/scenario.py dispatches here)
through the daemon's ControlCore on the lockstep rig, in
lockstep sim time through the whole CAN path against the MuJoCo plant, with the
feedback of ``control.feedback`` (``--feedback none|a|b|c|d|bc``).

* ``generalized-trot`` (Fig. 20, 21): the generalized trot with duty factor 0.65 and
  cycle 3 s on flat ground (:data:`GENERALIZED_TROT`), the figures of ``flat-trot``.
* ``step`` (Fig. 23, 24): duty factor 0.5, cycle 10 s, 0.01 m/s, the 3D sway, over an
  unknown leaning step under a right leg (``sim.terrain = step``; its height, position and
  lean are the ``sim.step_*`` keys) (:data:`STEP_TROT`).
* ``push`` (Fig. 15-19): standing on one diagonal pair with the other pair lifted, the
  robot is tilted about the support diagonal and released (or pushed), and phi1's peak
  and settling time are reported per feedback method (:func:`run_push`).
* beyond the paper: ``payload`` (an unknown 2 kg), ``mass-error`` (the plant 15 % heavier
  and lighter than the model) and ``walk-push`` (a sideways push while walking), each the
  flat trot (:data:`PAYLOAD`, :data:`MASS_ERROR`, :data:`WALK_PUSH`).

Each scenario's own settings (:data:`SETTINGS`, the dicts below) are applied as ``--set``
overrides before the user's, which always win
(:func:`titan_daemon.lockstep.scenario.scenario_config`); the runners run the config they
are given as it is.

What does not hold, and why, and what holds instead (measured at the defaults;
tests/closed_loop/test_scenario_paper.py asserts what holds with a margin)
------------------------------------------------------------------------------------------
* push from 8 deg (``titan-daemon scenario push --json``, 5 s observed), at the defaults:
  every method recovers, by the catch (``attitude.catch_tilt_deg`` = 6 deg,
  control/attitude.py ``_catch_step``): beyond the tilt both swing soles go down, the one
  on the falling side bears the robot, pushes it back level at 0.1 m/s, (b) re-centres
  the centre of mass over the diagonal, and the soles lift again after 1 s level. Settling
  (within 0.2 deg) b 1.43 s, bc 1.43 s, a 2.50 s, d 2.52 s, c 2.53 s (a, c, d have no (b)
  to re-centre, so they lift later); none rests on a lifted sole at 14.1 deg (peak 16.7).
  From 4 deg none settles in 2.1 s. So the paper's ranking (Fig. 15-19: a hits the
  ground, b converges, c better than none, d barely helps, bc best) does not show here:
  the catch does the recovery and the regulators rest while caught (their two-leg model
  does not hold on four legs). Without the catch (``--set attitude.catch_tilt_deg=0``)
  no method settles from 8 deg: c rests on its lowered swing sole at 7.1 deg; a, b, d
  and bc end in a knee tracking-error fault (peaks 13.4, 8.6, 9.6, 8.1 deg). Inside the
  soles' range the free-pivot regulators hurt: from 3 and 5 deg none settles (2.0, 2.3 s)
  while a, b, d and bc tip over onto a lifted leg or the catch, and only c settles from
  3 deg (2.6 s); the catch at 6 deg then rescues them. The regulators' band
  (``feedback_band_deg`` 1 deg) sits well inside the soles' elastic range, and (b)'s
  integral on the measured centre of mass, needed for the unknown step, rocks a robot
  that is recovering on its soles. bc without the catch (one run with its trace:
  :func:`run_push_one` with ``trace=True``): (c) drives the falling side's swing sole to
  its 30 deg clamp, onto the ground, while (b) carries the centre of mass back over the
  support line, and phi1 falls from 8 deg to 0 in 0.6 s; but the PI's integral has then
  moved the body 3.7 cm to the far side, and the robot tips over the other way to
  -8 deg, where the rear-left knee's tracking error (0.21 rad over
  control.tracking_error_limit_rad for 0.1 s) damps the daemon; without that check
  (``--set control.tracking_error_limit_rad=3``) it rests on the other lifted sole at
  -16.9 deg. Tried and not kept for it: ``attitude.com_gain_p=0.5`` (peak 10.0 deg, final
  -4.8 deg); (c) never lifting the falling side's sole back while engaged (an oscillation
  of 1.8 s that grows); freezing (b)'s integral while the tilt is beyond the band (b from
  5 deg then tips over slowly on the offset it froze).
* push from 8 deg with (b)'s tilt LQR (``--set attitude.translation_input=tilt``, the
  earlier default): no method settles (bc: peak 9.3 deg, final -4.3 deg, 141 ticks of
  swing contact; b: peak 12.3 deg; none: rests on a lifted leg at 14 deg). 8 deg is about
  1.5 deg beyond the tilt the soles hold (6.5 deg) and 5 deg below the one at which a
  lifted sole (0.347 m from the diagonal, 0.08 m up) lands. (b) is non-minimum-phase:
  shifting the body back over the support line needs an acceleration towards it whose
  reaction first tips the robot further; moved as a position its phi1 response has the
  unstable pole 5.0/s and the zero 6.27/s (attitude.position_input_pole_zero), and the
  best LQR over a grid of weights lets phi1 first grow 3.7 times the initial tilt at
  660 N per degree (limit 100 N): the 1.5 deg excess becomes more than the 5 deg margin.
  (c) acts through the swing legs' reaction torque, which needs the falling side's sole
  lowered (up to 0.069 m x sin 30 deg = 3.5 cm), and at 8 deg that sole is 3 cm above
  the ground. Tried without success: Bryson weights (phi1 20 deg, x 0.01-0.02 m, force
  limit 1000 N: bc then peaks at the initial 8 deg and creeps back to 0.5 deg, still
  with the lowered sole on the ground), the regulators fed only the tilt beyond a dead
  zone of 0.5-3 deg (towards the edge balance as the set point), a 6-state design of (b)
  that includes the legs' PD tracking of the body (28 rad/s, damping 0.14, from
  control.kp/kd through the support legs' Jacobians) with the body offset measured by
  forward kinematics (peak 14.4 deg). Not the cause: the sensed tilt and rate lag the plant by
  4 ms (3 deg of phase at 14 rad/s), rate noise 0.8 deg/s rms; moving the model's pivot
  to the sole edge (35 mm) changes the pole by under 1 %.
* step (the 3D sway, 3 cm and 4 cm): the feedforward alone falls onto its swing leg fl
  (phi1 max 17.5 deg at 3 cm, 10.1 at 4 cm, every noise seed 0-2): the stepping sole fr
  lands 3 cm above its plan on the leaning pad, the plan presses it 3 cm into the step
  through its stance, and the centre of mass drifts off the line the soles stand on at
  about 3/s (from 2 mm to 25 mm in 1 s) while the body's tilt about the planned diagonal
  stays under 1 deg. bc at its defaults walks over it: (b) is an integral on the measured
  centre of mass's offset from the measured support line, less the plan's
  (``attitude.translation_input = com``), and a swing sole the ground stops stays where
  it landed (``attitude.touchdown = contact``). Over seeds 0-2: phi1 max 2.5-2.7 deg at
  3 cm, 2.4-3.1 deg at 4 cm, no strike, no fall, no fault, the walk ends standing
  (tests/closed_loop/test_scenario_paper.py). Its remaining swing contacts are all at the
  ends of a swing: at 3 cm the two landings of fr on the step above its plan (which any
  controller that does not know the step has), at 4 cm up to 5 (those two, the rear-left
  sole landing 1.3 cm early as fr lands, a late lift-off); so ``swing_contacts == 0`` does
  not hold. With the earlier defaults, (b) the tilt LQR and soles that follow the plan
  (``--set attitude.translation_input=tilt --set attitude.touchdown=plan``), bc halved
  the tilt (8.6-9.5 deg) but its body translation rocked the robot at about 2 Hz (phi1
  +-4 deg growing, body +-30 mm) and (c) then lowered the falling side's swing sole onto
  the ground: at 3 cm 5-17 strikes, with seed 0 the rear-left knee folded past its limit
  and the daemon damped; at 4 cm it damped with every seed. Neither option alone does it
  (4 cm, seed 2): com alone folds the knee, the tilt LQR with the touchdown reaches
  10.1 deg with 35 contacts, (c) with the touchdown falls onto rr. The cost on flat
  ground: flat-trot phi1 max 0.76 deg against 0.54 without feedback (which the earlier
  bc matched, staying inside its band), generalized-trot 0.32 against 0.30, no swing
  contact, distance ratio 0.98 / 0.99, no saturation (far inside the issue's 5 deg; not
  traced to its cause).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import sys
import time
from typing import Any

import numpy as np

from titan_daemon.config import LEGS, Config
from titan_daemon.control.attitude import make_feedback
from titan_daemon.control.attitude_model import FEEDBACK_METHODS
from titan_daemon.control.gait import PAIRS
from titan_daemon.control.support import support_line
from titan_daemon.control.two_leg import TwoLegLift
from titan_daemon.lockstep.metrics import phi1_of_truth
from titan_daemon.lockstep.rig import LockstepRig
from titan_daemon.lockstep.sequencer import LockstepDaemon
from titan_daemon.lockstep.walks import READY_TIMEOUT_S, run_walk
from titan_daemon.runtime.statemachine import State

__all__ = [
    "GENERALIZED_TROT",
    "MASS_ERROR",
    "PUSH",
    "PUSH_METHODS",
    "SCENARIO_RUNNERS",
    "SETTINGS",
    "STEP_TROT",
    "run_generalized_trot",
    "run_mass_error",
    "run_payload",
    "run_push",
    "run_push_one",
    "run_step",
    "run_walk_push",
    "settings_overrides",
    "settling_time",
    "tilt_plant",
]

PUSH_METHODS = FEEDBACK_METHODS
"""The methods the push scenario compares (one run each)."""

_LIFT_S = 1.0  # the swing pair is lifted over this long
_SETTLE_S = 1.0  # then held in two-leg support before the disturbance
_SETTLE_BAND_DEG = 0.2  # settling: |phi1 - rest| within max(2 % of the peak, this)


def tilt_plant(plant: Any, support: tuple[str, str], phi1_rad: float) -> None:
    """Turn the whole robot rigidly by phi1 about the line through the two support soles
    (positive: phi1's sense), put it down on its lowest sole point, at rest: Fig. 13's
    and tests/integration/test_sim_sole.py's release from an initial tilt."""
    m, d = plant.model, plant.data
    a = d.site_xpos[m.site(f"{support[0]}_sole").id].copy()
    b = d.site_xpos[m.site(f"{support[1]}_sole").id].copy()
    theta, _ = support_line(a, b)
    e = np.array([-math.sin(theta), math.cos(theta), 0.0])  # phi1's axis
    plant.tilt_rigidly(0.5 * (a + b), e, phi1_rad)


def settling_time(t: np.ndarray, phi: np.ndarray, rest: float, band: float) -> float:
    """The last time (from t[0]) |phi - rest| is outside band; inf if at the end."""
    out = np.nonzero(np.abs(phi - rest) > band)[0]
    if out.size == 0:
        return 0.0
    if out[-1] == len(t) - 1:
        return math.inf
    return float(t[out[-1] + 1] - t[0])


async def run_push_one(
    cfg: Config,
    *,
    tilt_deg: float,
    push_n: float = 0.0,
    push_s: float = 0.1,
    observe_s: float = 3.0,
    lift_m: float | None = None,
    support: tuple[str, str] = PAIRS[1],
    name: str = "push",
    trace: bool = False,
) -> dict[str, Any]:
    """One release (tilt_deg about the support diagonal) or push (push_n along the
    diagonal's normal for push_s) in two-leg support with the config's feedback."""
    t_wall = time.perf_counter()
    fb = make_feedback(cfg)
    lift = cfg.gait.lift_height_m if lift_m is None else lift_m
    ts, phis, diag = [], [], []
    contacts = 0
    fell = False
    t_dist = math.inf
    async with LockstepRig(cfg) as rig:
        d = LockstepDaemon(cfg, rig)
        ctl = None
        done = False
        swing_idx = [k for k, leg in enumerate(LEGS) if leg not in support]
        while True:
            t = rig.now()
            if (
                State.STANDING_UP not in d.t_state
                and not d.stand_when_ready(t)
                and t > READY_TIMEOUT_S
            ):
                raise RuntimeError(f"{name}: the robot is not ready to stand up: {d.faults}")
            t_up = d.t_state.get(State.STANDING_UP)
            if t_up is not None and ctl is None:
                # the daemon's standing controller, with the feedback and the two-leg stand
                t_lift = t_up + cfg.control.stand_up_s + 0.5
                t_dist = t_lift + _LIFT_S + _SETTLE_S
                t_end = t_dist + observe_s
                ctl = d.core.ctl
                ctl.feedback = fb
                ctl.plan_override = TwoLegLift(t_lift, tuple(support), lift, _LIFT_S)
            plan = d.core.plan
            if not done and t >= t_dist and plan is not None and plan.support_diagonal:
                done = True
                if tilt_deg:
                    tilt_plant(rig.sim.plant, support, math.radians(tilt_deg))
                if push_n:
                    th, _, _ = plan.support_diagonal
                    f = push_n * np.array([math.cos(th), math.sin(th), 0.0])
                    rig.sim.push(f, push_s)
            await d.tick()
            truth = rig.sim.truth(forces=False)
            if ctl is not None and t >= t_lift + _LIFT_S:
                ts.append(t)
                phis.append(phi1_of_truth(truth, support)[0])
                if trace:
                    diag.append(fb.diagnostics() if hasattr(fb, "diagnostics") else {})
                if any(bool(truth.foot_contact[k]) for k in swing_idx):
                    contacts += 1
            roll, pitch = (float(v) for v in truth.body_rpy_rad[:2])
            if truth.body_pos_m[2] < 0.5 * cfg.robot.body_height_m or max(
                abs(roll), abs(pitch)
            ) > math.radians(45):
                fell = True
                break
            if ctl is not None and t >= t_end:
                break
    t_arr = np.asarray(ts)
    phi = np.degrees(np.asarray(phis))
    before = phi[t_arr < t_dist]
    rest = float(np.mean(before[-100:])) if before.size else 0.0
    after_t, after = t_arr[t_arr >= t_dist], phi[t_arr >= t_dist]
    peak = float(np.max(np.abs(after - rest))) if after.size else 0.0
    band = max(0.02 * peak, _SETTLE_BAND_DEG)
    # fell onto a swing leg: the lifted sole touched the ground after the disturbance
    landed = any(abs(p - rest) > 8.0 for p in after[-50:].tolist()) if after.size else False
    settle = settling_time(after_t, after, rest, band) if after.size else math.inf
    # the robot back within the feedback's band (1 deg), and the tilt's integral: the
    # settling time above is decided by a wobble of a few tenths of a degree
    settle_1 = settling_time(after_t, after, rest, 1.0) if after.size else math.inf
    dts = np.diff(after_t, prepend=after_t[0]) if after.size else np.zeros(0)
    iae = float(np.sum(np.abs(after - rest) * dts))
    out: dict[str, Any] = {
        "scenario": name,
        "feedback": cfg.control.feedback,
        "tilt_deg": tilt_deg,
        "push_n": push_n,
        "lift_height_m": lift,
        "phi1_rest_deg": rest,
        "phi1_peak_deg": peak,
        "phi1_final_deg": float(after[-1]) if after.size else None,
        "settling_band_deg": band,
        "settling_time_s": settle if math.isfinite(settle) else None,
        "settling_time_1deg_s": settle_1 if math.isfinite(settle_1) else None,
        "phi1_iae_deg_s": iae,
        "recovered": bool(math.isfinite(settle) and not fell and not landed),
        "swing_contact_ticks": contacts,
        "fell": fell,
        "faults": list(d.faults),  # a fault damps the joints: the robot then collapses
        "wall_time_s": time.perf_counter() - t_wall,
    }
    if trace:
        out["trace"] = {"t": t_arr.tolist(), "phi1_deg": phi.tolist(), "diag": diag}
    return out


def settings_overrides(settings: dict[str, dict[str, Any]]) -> list[str]:
    """A scenario's settings {section: {key: value}} as ``--set`` overrides
    (``section.key=value``, the value in TOML)."""
    return [
        f"{section}.{k}={json.dumps(v)}"
        for section, keys in settings.items()
        for k, v in keys.items()
    ]


GENERALIZED_TROT = {
    "gait": {"duty_factor": 0.65, "cycle_s": 3.0, "speed_mps": 0.07, "lift_height_m": 0.08},
}
"""Fig. 20, 21: duty factor 0.65, cycle 3 s. The paper's printed 0.65 m/s cannot be
walked in a 3 s cycle; 0.07 m/s gives a 0.21 m stride (the flat-trot's is 0.2 m). The
lift is 0.08 m so that the swing soles pass attitude.swing_min_height_m (0.05 m) and
the swing-leg methods (c), (d) act (with the default 0.05 m they never would)."""
GENERALIZED_TROT_S = 12.0  # four cycles

STEP_TROT = {
    "gait": {
        "duty_factor": 0.5,
        "cycle_s": 10.0,
        "speed_mps": 0.01,
        "lift_height_m": 0.08,
        "sway": "3d",
    },
    "sim": {"terrain": "step"},
}
"""Fig. 23, 24: duty factor 0.5, cycle 10 s, the 3D sway, onto a leaning step under the
right feet; the step is the sim.step_* keys (height 0.03 m, near edge 0.25 m ahead, lean
5 deg, centred under the right feet); lift 0.08 m as for the generalized trot. Speed
0.01 m/s, not the paper's 0.02: at a 5 s two-leg phase the body all but stands on the
diagonal, so its sideways swing is the stroke's (+-0.09 m at 0.02 m/s), and the support
knees would need 21.4 N m of this model's 18 N m (the torque check refuses it); at
0.01 m/s the swing halves and the peak is 15.7 N m."""
STEP_TROT_S = 20.0  # two cycles: the right front foot lands on the step in the first

PUSH = {"gait": {"lift_height_m": 0.08}}

PAYLOAD = {"sim": {"payload_kg": 2.0, "payload_offset_m": [0.0, 0.15, 0.06]}}
"""Beyond the paper: the flat trot with 2 kg the controller does not know, on the body's
left edge (the whole robot's centre of mass 1.4 cm to the left, 10 % more weight).
Measured (MuJoCo 4.0.1 and 4.1.0 alike), without feedback: with ``control.com_estimation``
(the default: the centre of mass measured from the joint torques while standing, the
model's planned off by the difference) phi1 max 1.2 deg, 11 swing contacts, 0.08 m of
sideways drift over 2.3 m; without it 8.9 deg, 50 contacts, 0.52 m. The attitude
feedback neither helps nor hurts since bc acts on the measured support (the defaults
``attitude.translation_input = com``, ``touchdown = contact``): bc 1.37 deg max, 11
contacts, 0 strikes, 1.3 % of the ticks at a joint's peak torque, against none 1.17 deg,
11, 0, 1.3 % (``scenario payload --json --feedback bc|none``, MuJoCo 4.1.0); with the
tilt LQR input of before it was 12.6 deg, 38 contacts, 11 %."""
PAYLOAD_S = 12.0

WALK_PUSH = {
    "sim": {"push_time_s": 6.25, "push_force_n": [0.0, 100.0, 0.0], "push_duration_s": 0.1}
}
"""Beyond the paper: the flat trot pushed sideways (+y, world) with 100 N for 0.1 s in
its third cycle (10 N s: 0.5 m/s on the 19 kg robot), where the uncontrolled robot
still recovers on its soles. Measured (MuJoCo 4.1.0, ``scenario walk-push --json
--feedback none|bc``): none phi1 max 2.93 deg, 2 swing contacts, 0 strikes; bc 3.49 deg,
2, 0. With (b)'s integral acting through the push (``--set
attitude.com_rate_limit_mps=0``) bc fell onto a swing leg at 10.5 deg, as b alone; c
alone 3.09 deg. Pushed the other way (-100 N): none 4.20 deg, bc 3.98 deg, one strike
each. From 150 N both end in a knee tracking-error fault."""
WALK_PUSH_S = 8.0

MASS_ERROR = {"heavy": 1.15, "light": 0.85}
"""Beyond the paper: the flat trot (the defaults, 12 s) once per plant, its every link mass
and inertia this multiple of the [robot] masses the controller plans with
(``sim.mass_scale``; a run's value replaces the config's): the model 15 % too light, then
15 % too heavy, the centre of mass where the model has it. One JSON object, a ``runs``
list labelled by these keys (``--mcap``: one file per run). Measured (noise seeds 0-2
alike, MuJoCo 4.1.0), none / bc: heavy phi1 max 1.08 / 1.26 deg, 22 swing contacts, 0
strikes, 1.1 % of the ticks at a joint's peak torque (the rear hip pitches, at 0.98 of it
with the right mass), distance ratio 0.99; light 1.54 / 1.50 deg, 0 contacts, no
saturation, 0.99; no fall, no fault. The heavy plant sags 5.8 mm lower on its PD legs
(body 0.240 m against 0.246 m with the right mass) and every front sole lands at 88 % of
its swing, 1.2 cm early: all 22 contacts, none in mid-swing."""
MASS_ERROR_S = 12.0

SETTINGS = {
    "walk-push": WALK_PUSH,
    "generalized-trot": GENERALIZED_TROT,
    "step": STEP_TROT,
    "push": PUSH,
    "payload": PAYLOAD,
}
"""Each paper scenario's own settings, applied before the user's ``--set``
(:func:`titan_daemon.lockstep.scenario.scenario_config`)."""
PUSH_TILT_DEG = 8.0  # beyond what the soles recover by themselves (about 6.5 deg here)
PUSH_SMALL_TILT_DEG = 4.0  # within it
PUSH_OBSERVE_S = 5.0  # a catch, its hold and the lift back take about 2.5 s


def _walk(
    c: Config,
    walk_s: float,
    name: str,
    progress: bool,
    observer_for: Any = None,
    label: str = "",
) -> dict[str, Any]:
    observer = None if observer_for is None else observer_for(label, c, name)
    out = asyncio.run(run_walk(c, walk_s=walk_s, name=name, progress=progress, observer=observer))
    g = c.gait
    out.update(
        duty_factor=g.duty_factor,
        cycle_s=g.cycle_s,
        lift_height_m=g.lift_height_m,
    )
    if c.sim.terrain == "step":
        s = c.sim
        out["step"] = {
            "height_m": s.step_height_m,
            "x_m": s.step_x_m,
            "y_m": s.step_y_m,
            "lean_deg": s.step_lean_deg,
            "length_m": s.step_length_m,
            "width_m": s.step_width_m,
        }
    return out


def run_generalized_trot(
    cfg: Config,
    duration_s: float | None = None,
    progress: bool = False,
    observer_for: Any = None,
) -> dict[str, Any]:
    """Fig. 20, 21 (:data:`GENERALIZED_TROT`): flat-trot's figures. ``observer_for``: as
    :func:`titan_daemon.lockstep.scenario.run_scenario`'s (one run, label "")."""
    walk = GENERALIZED_TROT_S if duration_s is None else duration_s
    return _walk(cfg, walk, "generalized-trot", progress, observer_for)


def run_payload(
    cfg: Config, duration_s: float | None = None, progress: bool = False, observer_for: Any = None
) -> dict:
    """:data:`PAYLOAD`: flat-trot's figures with a mass the controller does not know."""
    walk = PAYLOAD_S if duration_s is None else duration_s
    out = _walk(cfg, walk, "payload", progress, observer_for)
    out["payload"] = {"kg": cfg.sim.payload_kg, "offset_m": list(cfg.sim.payload_offset_m)}
    return out


def run_mass_error(
    cfg: Config, duration_s: float | None = None, progress: bool = False, observer_for: Any = None
) -> dict[str, Any]:
    """:data:`MASS_ERROR`: flat-trot's figures of each run, with its label and mass_scale;
    ``observer_for`` is called with each run's label."""
    walk = MASS_ERROR_S if duration_s is None else duration_s
    runs = []
    for label, scale in MASS_ERROR.items():
        c = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, mass_scale=scale))
        _print(f"mass-error: {label}, sim.mass_scale {scale}", progress)
        out = _walk(c, walk, f"mass-error/{label}", progress, observer_for, label)
        out.update(label=label, mass_scale=scale)
        runs.append(out)
    return {"scenario": "mass-error", "feedback": cfg.control.feedback, "runs": runs}


def run_walk_push(
    cfg: Config, duration_s: float | None = None, progress: bool = False, observer_for: Any = None
) -> dict:
    """:data:`WALK_PUSH`: flat-trot's figures with a sideways push while walking."""
    walk = WALK_PUSH_S if duration_s is None else duration_s
    out = _walk(cfg, walk, "walk-push", progress, observer_for)
    s = cfg.sim
    out["push"] = {
        "time_s": s.push_time_s,
        "force_n": list(s.push_force_n),
        "duration_s": s.push_duration_s,
    }
    return out


def run_step(
    cfg: Config, duration_s: float | None = None, progress: bool = False, observer_for: Any = None
) -> dict:
    """Fig. 23, 24 (:data:`STEP_TROT`): flat-trot's figures over the unknown step."""
    walk = STEP_TROT_S if duration_s is None else duration_s
    return _walk(cfg, walk, "step", progress, observer_for)


def run_push(
    cfg: Config,
    duration_s: float | None = None,
    progress: bool = False,
    methods: tuple[str, ...] = PUSH_METHODS,
    tilt_deg: float = PUSH_TILT_DEG,
    small_tilt_deg: float = PUSH_SMALL_TILT_DEG,
) -> dict[str, Any]:
    """Fig. 15-19: release from ``tilt_deg`` about the support diagonal (fr-rl, fl and rr
    lifted) with each feedback method, and without feedback from ``small_tilt_deg``
    too; duration_s is the observation time after the release (default 3 s). JSON: the
    runs, the self-recovery of the uncontrolled robot, and the methods ranked by
    settling time (unrecovered last, by their final tilt)."""
    c0 = cfg
    obs = PUSH_OBSERVE_S if duration_s is None else duration_s
    runs = []
    for m in methods:
        c = dataclasses.replace(c0, control=dataclasses.replace(c0.control, feedback=m))
        _print(f"push: feedback {m}, tilt {tilt_deg} deg", progress)
        runs.append(asyncio.run(run_push_one(c, tilt_deg=tilt_deg, observe_s=obs)))
    none = dataclasses.replace(c0, control=dataclasses.replace(c0.control, feedback="none"))
    _print(f"push: feedback none, tilt {small_tilt_deg} deg", progress)
    small = asyncio.run(run_push_one(none, tilt_deg=small_tilt_deg, observe_s=obs))

    def key(r: dict[str, Any]) -> tuple[float, float]:
        st = r["settling_time_s"]
        if r["recovered"] and st is not None:
            return (0.0, st)
        return (1.0, abs(r["phi1_final_deg"] or 0.0) + (1e3 if r["fell"] else 0.0))

    ranking = [r["feedback"] for r in sorted(runs, key=key)]
    return {
        "scenario": "push",
        "feedback": "all",
        "tilt_deg": tilt_deg,
        "lift_height_m": c0.gait.lift_height_m,
        "runs": runs,
        "self_recovery": {
            "small": small,
            "large": next((r for r in runs if r["feedback"] == "none"), None),
        },
        "ranking": ranking,
    }


SCENARIO_RUNNERS = {
    "generalized-trot": run_generalized_trot,
    "payload": run_payload,
    "mass-error": run_mass_error,
    "step": run_step,
    "push": run_push,
    "walk-push": run_walk_push,
}


def _print(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)
