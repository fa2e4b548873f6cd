"""Adaptive attitude control in two-leg support at run time (Sec. 3, 4 of the paper): the
feedback that plugs into :class:`titan_daemon.control.trot.TrotController` as its
``Feedback``, built on the regulators of :mod:`titan_daemon.control.attitude_model`
(:func:`make_feedback`; designs cached per config). How each method acts, the feedback
band and the swing-leg gate are in :class:`AttitudeFeedback`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from titan_daemon.config import LEGS, Config
from titan_daemon.control.kinematics import LegKinematics
from titan_daemon.control.mass import MassModel
from titan_daemon.control.support import (
    line_distance,
    phi1_rate,
    rotation_rpy,
    support_line,
    tilt_about_diagonal,
)
from titan_daemon.control.swing import smoothstep5

if TYPE_CHECKING:  # pragma: no cover - types only (trot.py may import this module)
    from titan_daemon.control.plan import Plan, RobotState

from titan_daemon.control.attitude_model import (
    FEEDBACK_METHODS,
    METHODS,
    Regulator,
    control_max,
    design_all,
)

# ----------------------------------------------------------------------------- runtime

_DESIGNS: dict[tuple, dict[str, Regulator]] = {}


def cached_designs(cfg: Config) -> dict[str, Regulator]:
    """:func:`design_all` memoised on the config sections it reads (deterministic)."""
    key = (cfg.robot, cfg.gait, cfg.joints, cfg.attitude)
    hit = _DESIGNS.get(key)
    if hit is None:
        hit = design_all(cfg)
        if len(_DESIGNS) >= 8:
            _DESIGNS.clear()
        _DESIGNS[key] = hit
    return hit


_MAX_DT_S = 0.05  # longer gaps between ticks are integrated as this (a paused loop)
_SUBSTEP_S = 0.005  # the regulators' internal model is integrated in steps of at most this
_TOUCHDOWN_PRELOAD_M = 0.002  # a sole held where it landed is commanded this far down
_COM_RATE_FILTER_S = 0.02  # (b): the measured offset's rate is low-passed over this
_CATCH_PRELOAD_M = 0.002  # a caught sole is commanded this far below the planned ground
_CATCH_LEVEL_RAD = math.radians(1.0)  # caught, the body counts as level within this tilt
_CATCH_COM_M = 0.003  # with (b): lifts only once the centre of mass is this near the diagonal
_CATCH_RIGHTING_MPS = 0.1  # once it bears load, it pushes the body back level this slowly


def _decay(c: float, cd: float, w: float, dt: float) -> tuple[float, float]:
    """Exact step of the critically damped return c'' = -w^2 c - 2 w c' (any dt)."""
    e = math.exp(-w * dt)
    k = cd + w * c
    return (c + k * dt) * e, (cd - w * k * dt) * e


@dataclass
class _Channel:
    """One method's regulator and its internal state (see AttitudeFeedback)."""

    method: str
    k: tuple[float, float, float, float]
    row: tuple[float, float, float, float]  # cdd = row . (phi1, phi1d, c, cd) + b u
    b: float
    u_max: float
    c_max: float
    lever_m: float
    # state: the control variable along the current diagonal frame. For (a) and (b) it
    # is kept as a horizontal world vector (rotation vector / offset) so that a change
    # of diagonal re-projects it instead of making it jump.
    vec: list[float] = field(default_factory=lambda: [0.0, 0.0])
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0])
    u: float = 0.0
    active: bool = False
    c: float = 0.0  # the control variable along the last diagonal frame (signed)
    cd: float = 0.0
    axis: tuple[float, float] = (0.0, 1.0)  # (a), (b): the last regulated direction

    def reset(self) -> None:
        self.vec[:] = [0.0, 0.0]
        self.vel[:] = [0.0, 0.0]
        self.u, self.active, self.c, self.cd = 0.0, False, 0.0, 0.0

    def regulate(self, c: float, cd: float, phi1: float, phi1d: float, dt: float):
        """Advance the control variable by dt under the LQR (input limited, c clamped)."""
        k, row, b, umax = self.k, self.row, self.b, self.u_max
        steps = max(1, math.ceil(dt / _SUBSTEP_S - 1e-9))
        h = dt / steps
        u = 0.0
        for _ in range(steps):
            u = -(k[0] * phi1 + k[1] * phi1d + k[2] * c + k[3] * cd)
            u = umax if u > umax else (-umax if u < -umax else u)
            acc = row[0] * phi1 + row[1] * phi1d + row[2] * c + row[3] * cd + b * u
            cd += acc * h
            c += cd * h
            if c > self.c_max:
                c, cd = self.c_max, min(cd, 0.0)
            elif c < -self.c_max:
                c, cd = -self.c_max, max(cd, 0.0)
        self.u = u
        return c, cd


def measured_com_offset(
    kin: LegKinematics,
    mass: MassModel,
    q_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    support: tuple[int, int],
) -> tuple[float, float]:
    """(theta, e): the line through the two ``support`` soles and the signed horizontal
    distance e [m] of the whole robot's centre of mass from it (positive along
    (cos theta, sin theta)), both as the robot has them: the soles and the centre of mass
    relative to the body from the joint angles (forward kinematics, the mass model),
    turned by the measured attitude. Unlike the body's tilt about the planned diagonal,
    this sees what makes a robot on unknown ground fall: a sole that landed elsewhere or
    higher than planned, or slid, moves the support line under the centre of mass."""
    r = rotation_rpy(roll_rad, pitch_rad, yaw_rad)
    feet = kin.fk(np.asarray(q_rad, dtype=float))
    a = r @ feet[support[0]]
    b = r @ feet[support[1]]
    com = r @ mass.com_offset(np.asarray(q_rad, dtype=float))
    theta, d = support_line(a, b)
    return theta, line_distance(com, theta, d)


def sole_vertical_force(
    kin: LegKinematics, mass: MassModel, q_rad: np.ndarray, tau_nm: np.ndarray
) -> np.ndarray:
    """(4,): per leg the upward force [N] of the ground on the sole (body z) that the
    measured joint torques carry beyond the legs' own weight: f = J^-T (tau - tau_g), the
    statics of :meth:`LegKinematics.joint_torques` inverted (tau = J^T f for the force f
    the sole exerts; the ground's is -f)."""
    jac = kin.jacobian(q_rad)
    tg = mass.gravity_torques(q_rad)
    out = np.zeros(4)
    for i in range(4):
        try:
            f = np.linalg.solve(jac[i].T, np.asarray(tau_nm[i], dtype=float) - tg[i])
        except np.linalg.LinAlgError:  # a straight leg: no estimate
            continue
        out[i] = -float(f[2])
    return out


def _gate(height_m: float, h_min: float, blend: float) -> float:
    if height_m <= h_min:
        return 0.0
    if blend <= 0.0:
        return 1.0
    return smoothstep5((height_m - h_min) / blend)


class AttitudeFeedback:
    """Runtime attitude feedback for :class:`~titan_daemon.control.trot.TrotController`
    (its ``Feedback`` protocol): ``correct(state, plan) -> (body offset (3,), foot offsets
    (4, 3))``, world frame, metres.

    Each method keeps its control variable c (and cdot) as internal state. In two-leg
    support (plan.mode "walk", two support legs, plan.support_diagonal set) with a valid
    attitude, phi1 and its rate are the body's tilt about the current diagonal and the
    gyro rates projected on it (:func:`tilt_about_diagonal`; for (a) the body's own
    rotation phi2 is subtracted: the sensor is on the body). The regulator's input
    u = -K (phi1, phi1dot, c, cdot), limited to the actuator limit, drives c through the
    model's own equation cdd = A[3] x + B[3] u (the commanded motion a position-controlled
    robot follows), c clamped to its acceptable range. Otherwise (four-leg support,
    stale or non-finite attitude, no state; for (c), (d) also both swing soles at or below
    swing_min_height_m) c returns to zero smoothly (critically damped, time constant
    ``decay_s``): nothing jumps.

    Outputs: (a) the feet turned about the axis through the body centre along the
    diagonal by -phi2 (the body-frame targets of a body turned by +phi2; the hook has no
    rotation output, so the rotation is realised through the foot targets of all four
    legs); (b) the body offset x n; (c) each swing sole raised by -side * lever * sin(phi2)
    (side = +1 on the +n side of the diagonal: one sole up, the other down); (d) each swing
    sole moved by -lever * sin(phi2) n. The swing offsets fade in over
    ``swing_gate_blend_m`` above ``swing_min_height_m`` (Fig. 22). "bc" superimposes (b) and
    (c), each with its own regulator (Sec. 4.1).

    The band (``attitude.feedback_band_deg``). The regulators are designed on the free
    pivot of Eq. 33-44, but a robot on its soles is not that plant while the tilt is
    inside the soles' elastic range: the soles hold it (a stiff rotational spring), and
    the free-pivot gains make that plant unstable (every method; the first closed-loop
    run tipped the robot over from rest, (d) to 20 deg). So the regulators engage only
    when the support legs tilt beyond the band and let go below half of it (hysteresis);
    in between and outside two-leg support c returns to zero as when inactive.

    Two options for walking over unknown ground, both on by default (off: (b) is the tilt
    LQR above and the swing soles follow the plan, which rocks and strikes over an unknown
    step, lockstep/paper_scenarios.py). ``attitude.translation_input = com``: (b) does not
    regulate the body's tilt but the quantity that makes a robot on its soles fall, the
    centre of mass's horizontal offset from the line through the two support soles, both
    as measured (forward kinematics of
    the joint angles and the mass model, turned by the IMU: :func:`measured_com_offset`)
    less the plan's own offset, beyond ``com_band_m``, by a slow PI (``com_gain_p``,
    ``com_gain_i_per_s``); over the unknown step the tilt LQR rocks the robot at about
    2 Hz while the feedforward alone drifts off the line at about 3/s.
    ``attitude.touchdown = contact``: a swing sole that meets ground in the second half of
    its swing stays where it landed (:meth:`_touchdown`).

    Deterministic and clock-free: time is ``plan.t``; a gap longer than 50 ms is
    integrated as 50 ms, a step back in time resets the state.
    """

    def __init__(self, cfg: Config, methods: Sequence[str], regulators: dict | None = None):
        methods = tuple(methods)
        if (
            not methods
            or any(m not in METHODS for m in methods)
            or len(set(methods)) != len(methods)
        ):
            raise ValueError(
                f"methods must be distinct ones of {', '.join(METHODS)}, got {methods}"
            )
        regs = cached_designs(cfg) if regulators is None else regulators
        att = cfg.attitude
        self.name = "".join(methods)
        self.methods = methods
        self.swing_min_height_m = att.swing_min_height_m
        self.gate_blend_m = att.swing_gate_blend_m
        self.decay_w = 1.0 / att.decay_s
        self.band_on_rad = math.radians(att.feedback_band_deg)
        self.band_off_rad = 0.5 * self.band_on_rad
        self.engaged = False
        self.channels: dict[str, _Channel] = {}
        for m in methods:
            reg = regs[m]
            self.channels[m] = _Channel(
                method=m,
                k=tuple(float(v) for v in reg.K),
                row=tuple(float(v) for v in reg.A[3]),
                b=float(reg.B[3, 0]),
                u_max=reg.model.u_max,
                c_max=control_max(cfg, m),
                lever_m=reg.model.sole_lever_m,
            )
        self.regulators = {m: regs[m] for m in methods}
        # (b) from the measured centre of mass (attitude.translation_input = com)
        self.com_input = "b" in methods and att.translation_input == "com"
        self.com_ki = att.com_gain_i_per_s
        self.com_kp = att.com_gain_p
        self.com_band_m = att.com_band_m
        self.com_rate_limit_mps = att.com_rate_limit_mps
        self.com_rate_mps = 0.0
        self._kin = LegKinematics.from_config(cfg) if self.com_input else None
        self._mass = MassModel(cfg.robot) if self.com_input else None
        self._com_err: tuple[tuple[str, ...], float] | None = None  # (support legs, e)
        self.com_error_m = 0.0
        # attitude.touchdown = contact: per leg the height the sole landed at (plan
        # coordinates) and whether it is held (landed) or fading (its next swing)
        self.contact_touchdown = att.touchdown == "contact"
        self.touchdown_force_n = att.touchdown_force_n
        self.touchdown_min_m = att.touchdown_min_height_m
        self.touchdown_stop_m = att.touchdown_stop_m
        # the touchdown and the catch read the soles' loads (joint torques, kinematics)
        self._reads_soles = self.contact_touchdown or att.catch_tilt_deg > 0.0
        if self._reads_soles and self._kin is None:
            self._kin = LegKinematics.from_config(cfg)
        if self._reads_soles and self._mass is None:
            self._mass = MassModel(cfg.robot)
        self._hold_z = [0.0] * 4
        self._fade_m = [0.0] * 4  # the offset a held sole stood on, faded in its next swing
        self._hold = [""] * 4  # "", "held" or "fading"
        self._td_since: list[float | None] = [None] * 4  # since when a sole reads landed
        self.touchdown_confirm_s = att.touchdown_confirm_s
        # attitude.catch_tilt_deg: per leg "", "caught", "lifting", "stance" or
        # "rejoining"; the offset (4, 3) the catch adds; where a caught sole is held;
        # whether it bears load; the offset a lifting or rejoining sole started from, and
        # when a lift started (_catch_step)
        self.catch_rad = math.radians(att.catch_tilt_deg)
        self.catch_hold_s = att.catch_hold_s
        self.catch_speed_mps = att.catch_speed_mps
        self._catch = [""] * 4
        self._catch_off = np.zeros((4, 3))
        self._catch_xy = np.zeros((4, 2))
        self._catch_landed = [False] * 4
        self._catch_from = np.zeros((4, 3))
        self._catch_t = [0.0] * 4
        self._calm_s = 0.0
        self._t: float | None = None
        self.phi1_rad = 0.0
        self.phi1_rate_radps = 0.0
        self.active = False

    def reset(self) -> None:
        """Forget the internal state (all corrections back to zero)."""
        for ch in self.channels.values():
            ch.reset()
        self._t = None
        self._com_err = None
        self.com_error_m = 0.0
        self.com_rate_mps = 0.0
        self._hold_z = [0.0] * 4
        self._fade_m = [0.0] * 4
        self._hold = [""] * 4
        self._td_since = [None] * 4
        self._catch = [""] * 4
        self._catch_off[:] = 0.0
        self._catch_landed = [False] * 4
        self._calm_s = 0.0
        self.phi1_rad = self.phi1_rate_radps = 0.0
        self.active = self.engaged = False

    def diagnostics(self) -> dict[str, float | bool | str]:
        """The last tick: whether the feedback acted, phi1 and its rate, and per method
        the control variable c (rad or m), its rate and the regulator's input u."""
        out: dict[str, float | bool | str] = {
            "feedback": self.name,
            "active": self.active,
            "engaged": self.engaged,
            "phi1_rad": self.phi1_rad,
            "phi1_rate_radps": self.phi1_rate_radps,
        }
        if self.com_input:
            out["com_error_m"] = self.com_error_m
            out["com_rate_mps"] = self.com_rate_mps
        if self.catch_rad > 0.0:
            out["catch"] = ",".join(
                f"{leg}:{h}" for leg, h in zip(LEGS, self._catch, strict=True) if h
            )
        if self.contact_touchdown:  # the legs standing where they landed, or fading
            out["touchdown"] = ",".join(
                f"{leg}:{h}" for leg, h in zip(LEGS, self._hold, strict=True) if h
            )
        for m, ch in self.channels.items():
            out[f"{m}_active"] = ch.active
            out[f"{m}_c"] = ch.c
            out[f"{m}_cdot"] = ch.cd
            out[f"{m}_u"] = ch.u
        return out

    # ---------------------------------------------------------------- one tick

    def correct(self, state: RobotState | None, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
        t = float(plan.t)
        if self._t is not None and t < self._t:
            self.reset()
        dt = 0.0 if self._t is None else min(t - self._t, _MAX_DT_S)
        self._t = t
        diag = plan.support_diagonal
        two_leg = plan.mode == "walk" and diag is not None and sum(plan.support) == 2
        valid = two_leg and state is not None and bool(state.attitude_valid)
        if diag is not None:
            theta, d_line, support_legs = diag
            cth, sth = math.cos(theta), math.sin(theta)
        else:
            theta = d_line = cth = sth = 0.0
            support_legs = ()
        tilt = rate = 0.0
        if valid:
            # roll and pitch are about the body's heading: the diagonal relative to it
            theta_b = theta - plan.yaw_rad
            tilt = tilt_about_diagonal(state.roll_rad, state.pitch_rad, theta_b)
            rate = phi1_rate(state.roll_rate_radps, state.pitch_rate_radps, theta_b)
            if not (math.isfinite(tilt) and math.isfinite(rate)):  # treat as stale
                valid, tilt, rate = False, 0.0, 0.0
        leg_tilt_signed = 0.0
        if valid:
            # The support legs' tilt (for (a) the body's own rotation taken out) against
            # the soles' band, with hysteresis (class doc).
            leg_tilt_signed = tilt - (self.channels["a"].c if "a" in self.channels else 0.0)
            leg_tilt = abs(leg_tilt_signed)
            if leg_tilt > self.band_on_rad:
                self.engaged = True
            elif leg_tilt < self.band_off_rad:
                self.engaged = False
        else:
            self.engaged = False
        self.active = valid
        # a caught robot stands on its four legs: the two-leg regulators' model does not
        # hold, they return to zero (_catch_step)
        caught = any(c == "caught" for c in self._catch)
        valid = valid and self.engaged and not caught
        body_off = np.zeros(3)
        feet_off = np.zeros((4, 3))
        swing = [i for i, leg in enumerate(LEGS) if leg not in support_legs] if two_leg else []
        gates = [
            _gate(float(plan.swing_height_m[i]), self.swing_min_height_m, self.gate_blend_m)
            for i in swing
        ]
        w = self.decay_w
        self.phi1_rad, self.phi1_rate_radps = tilt, rate
        com_err = None
        if self.com_input:
            # caught: (b) re-centres the centre of mass on the diagonal once the body is
            # back level (before, the offset is the tilt's, which the catch rights)
            use = self.active and (not caught or abs(leg_tilt_signed) < _CATCH_LEVEL_RAD)
            com_err = self._com_error(state, plan, support_legs) if use else None
            self.com_error_m = 0.0 if com_err is None else com_err
        for m, ch in self.channels.items():
            if m == "b" and self.com_input:
                self._step_com(ch, com_err, support_legs, cth, sth, dt, w)
            elif m in ("a", "b"):
                self._step_vector(ch, valid, tilt, rate, cth, sth, dt, w)
            else:
                on = valid and any(g > 0.0 for g in gates)
                ch.active = on
                c, cd = ch.vec[0], ch.vel[0]
                if on and dt > 0.0:
                    c, cd = ch.regulate(c, cd, tilt, rate, dt)
                elif dt > 0.0:
                    c, cd = _decay(c, cd, w, dt)
                    ch.u = 0.0
                ch.vec[0], ch.vel[0] = c, cd
                ch.c, ch.cd = c, cd
        # outputs
        if "b" in self.channels:
            ch = self.channels["b"]
            body_off[0], body_off[1] = ch.vec
        if "a" in self.channels:
            self._rotate_feet(self.channels["a"].vec, plan, body_off, feet_off)
        for m in ("c", "d"):
            ch = self.channels.get(m)
            if ch is None or not swing:
                continue
            s2 = math.sin(ch.vec[0]) * ch.lever_m
            if s2 == 0.0:
                continue
            for i, g in zip(swing, gates, strict=True):
                if g <= 0.0:
                    continue
                if m == "c":
                    fx, fy = float(plan.feet_m[i, 0]), float(plan.feet_m[i, 1])
                    side = 1.0 if cth * fx + sth * fy - d_line >= 0.0 else -1.0
                    feet_off[i, 2] += -side * s2 * g
                else:
                    feet_off[i, 0] += -s2 * g * cth
                    feet_off[i, 1] += -s2 * g * sth
        soles = self._sole_readings(state) if self._reads_soles and plan.mode == "walk" else None
        if self.catch_rad > 0.0:
            loaded = self._loaded_soles(soles, plan, body_off)
            self._catch_step(plan, self.active, leg_tilt_signed, swing, dt, loaded)
            for i in range(4):
                if self._catch[i] == "caught":  # the catch alone places a caught sole
                    feet_off[i] = self._catch_off[i]
                elif self._catch[i]:
                    feet_off[i] += self._catch_off[i]
        if self.contact_touchdown:
            self._touchdown(state, plan, body_off, feet_off, soles)
        return body_off, feet_off

    def _sole_readings(self, state) -> tuple[np.ndarray, np.ndarray] | None:
        """(the ground's upward force on each sole (4,) N, :func:`sole_vertical_force`;
        the soles relative to the body (4, 3) m, forward kinematics) from the measured
        joint angles and torques; None without finite ones. Once per tick, for the
        touchdown and the catch."""
        if state is None or state.tau_nm is None:
            return None
        q = np.asarray(state.q_rad, dtype=float)
        tau = np.asarray(state.tau_nm, dtype=float)
        if not (q.shape == tau.shape == (4, 3) and np.all(np.isfinite(q) & np.isfinite(tau))):
            return None
        return sole_vertical_force(self._kin, self._mass, q, tau), self._kin.fk(q)

    def _loaded_soles(self, soles, plan, body_off) -> list[float | None]:
        """Per leg: None, or for a sole the ground presses up by more than
        touchdown_force_n its offset from the plan's height as measured (plan
        coordinates); ``soles``: :meth:`_sole_readings`."""
        out: list[float | None] = [None] * 4
        if soles is None:
            return out
        force, feet_b = soles
        body_z = float(plan.body_m[2] + body_off[2])
        for i in range(4):
            if force[i] > self.touchdown_force_n:
                out[i] = body_z + float(feet_b[i, 2]) - float(plan.feet_m[i, 2])
        return out

    def _catch_step(self, plan, valid, leg_tilt, swing, dt, loaded) -> None:
        """attitude.catch_tilt_deg: an early touchdown of the swing legs. Beyond the tilt
        the soles bring back by themselves (about 6.5 deg here) no regulator within the
        actuators' limits recovers (lockstep/paper_scenarios.py, the push). So both swing
        soles go down at catch_speed_mps towards the planned ground (less a 2 mm preload),
        each held where it is horizontally (a sole dragged along its swing path would
        slide). A sole that bears load (:meth:`_loaded_soles`) goes on down from where it
        stands at 0.1 m/s only, righting the body gently: driven at the fast speed the
        stiff legs threw the robot over onto the other side. Both, not only the falling
        side's: on three legs the centre of mass sits on the triangle's edge (the
        diagonal) and the robot tipped the other way. Caught, the two-leg regulators
        rest (their model does not hold) and (b) carries the centre of mass back over the
        diagonal once the body is level (within 1 deg). When the tilt has stayed there
        (and the centre of mass within 3 mm of the diagonal) for catch_hold_s, the soles
        lift back to the plan over catch_hold_s. If the plan ends the swing first (a
        trot's touchdown), the leg stands where it was caught ("stance") and comes back
        onto its planned path over the first half of its next swing ("rejoining")."""
        walk = plan.mode == "walk"
        calm = valid and abs(leg_tilt) < _CATCH_LEVEL_RAD
        if self.com_input:  # and (b) has carried the centre of mass back over the diagonal
            calm = calm and abs(self.com_error_m) < _CATCH_COM_M
        self._calm_s = self._calm_s + dt if calm else 0.0
        t = float(plan.t)
        for i in range(4):
            s = plan.swing[i]
            st = self._catch[i]
            if not walk:
                self._catch[i] = ""
                self._catch_off[i] = 0.0
                continue
            if st == "" and valid and i in swing and abs(leg_tilt) > self.catch_rad:
                st = self._catch[i] = "caught"
                self._catch_off[i] = 0.0
                self._catch_landed[i] = False
                self._catch_xy[i] = plan.feet_m[i, :2]
            if st == "caught":
                if s is None:  # the plan has it land: stand where caught, fade later
                    self._catch[i] = "stance"
                    self._catch_off[i, 2] = 0.0
                    continue
                # held where it was when caught: the offset cancels the plan's motion
                self._catch_off[i, :2] = self._catch_xy[i] - plan.feet_m[i, :2]
                target = -float(plan.swing_height_m[i]) - _CATCH_PRELOAD_M
                z = float(self._catch_off[i, 2])
                if not self._catch_landed[i] and loaded[i] is not None:
                    # it bears load: from where it stands, right the body slowly (the
                    # stiff legs would otherwise throw it over to the other side)
                    self._catch_landed[i] = True
                    z = max(z, min(0.0, loaded[i]))
                speed = _CATCH_RIGHTING_MPS if self._catch_landed[i] else self.catch_speed_mps
                self._catch_off[i, 2] = max(target, z - speed * dt) if z > target else target
                if self._calm_s >= self.catch_hold_s:
                    self._catch[i] = "lifting"
                    self._catch_from[i] = self._catch_off[i]
                    self._catch_t[i] = t
            elif st == "lifting":
                if s is None:  # the plan landed it first: it stands where it is
                    self._catch[i] = "stance"
                    self._catch_xy[i] = plan.feet_m[i, :2] + self._catch_off[i, :2]
                    self._catch_off[i, 2] = 0.0
                    continue
                k = (t - self._catch_t[i]) / self.catch_hold_s
                if k >= 1.0:
                    self._catch[i] = ""
                    self._catch_off[i] = 0.0
                else:
                    self._catch_off[i] = self._catch_from[i] * (1.0 - smoothstep5(k))
            elif st == "stance" and s is None:  # standing where it was caught
                self._catch_off[i, :2] = self._catch_xy[i] - plan.feet_m[i, :2]
            elif st == "stance":  # its next swing begins: rejoin from where it stood
                st = self._catch[i] = "rejoining"
                self._catch_from[i] = self._catch_off[i]
            if st == "rejoining":
                # back onto the planned path over the swing's first half, as a held
                # touchdown's offset (a time-based fade could outlast the swing and move
                # the sole on the ground)
                if s is not None and s < 0.5:
                    self._catch_off[i] = self._catch_from[i] * (1.0 - smoothstep5(2.0 * s))
                else:
                    self._catch[i] = ""
                    self._catch_off[i] = 0.0

    def _touchdown(self, state, plan, body_off, feet_off, soles) -> None:
        """attitude.touchdown = contact. A swing sole commanded down onto ground that is
        not where the plan has it (an unknown step) stops there: the planned path would
        press it into the step by the step's height through the whole stance, lifting and
        tilting the body (by 2-3 deg over 3-4 cm, enough for the other swing sole to touch
        early and, with (b), for the rear support knee to fold past its limit) and lifting
        the sole late. The landing shows in the sole's vertical force from the joint
        torques (:func:`sole_vertical_force`) together with the sole standing above its
        command relative to the support soles (forward kinematics turned by the IMU);
        neither alone (the fast swing of the flat trot reads 16 N in the air and lags its
        command by 7 mm, the leg's own tracking error stays small: the leg lifts the body
        rather than yield). Only below ``swing_min_height_m`` of planned height,
        where (c), (d) do not move the sole (their motion's inertia reads as a force), and
        above ``touchdown_min_height_m`` (lower, it is the planned landing); and both for
        ``touchdown_confirm_s``: in the sweep's faster gaits (cycle 1 s) a decelerating
        sole read as landed in the air at 4.9 cm, was held there and stood in the air
        through its stance, and the other swing sole struck (0.2 m/s, duty 0.5)."""
        walk = plan.mode == "walk"
        force = meas_z = up = None
        sup = [i for i in range(4) if plan.support[i]]
        if walk and soles is not None:  # (soles: :meth:`_sole_readings`, walking only)
            force, feet_b = soles
            meas_z = feet_b[:, 2]
            if state.attitude_valid and sup:
                # each sole's height above the support soles, measured (turned by the
                # IMU) less commanded: a sole stopped by ground the plan does not know
                # stays up while its command goes on down
                r = rotation_rpy(state.roll_rad, state.pitch_rad, 0.0)
                zw = feet_b @ r[2]
                cmd = plan.feet_m[:, 2] + feet_off[:, 2]
                up = (zw - zw[sup].mean()) - (cmd - cmd[sup].mean())
        body_z = float(plan.body_m[2] + body_off[2])
        for i in range(4):
            s = plan.swing[i]
            zp = float(plan.feet_m[i, 2])
            if not walk:
                self._hold[i] = ""
            elif s is None:  # stance: a held sole stays held
                if self._hold[i] == "held":
                    self._fade_m[i] = max(0.0, self._hold_z[i] - zp)
            elif s < 0.5:
                if self._hold[i] == "held":  # lift-off: fade from the offset it stood on
                    self._hold[i] = "fading"
            else:
                if self._hold[i] == "fading":
                    self._hold[i] = ""
                h = float(plan.swing_height_m[i])
                low = self.touchdown_min_m < h < self.swing_min_height_m
                pressed = (
                    self._hold[i] == ""
                    and low
                    and up is not None
                    and force[i] > self.touchdown_force_n
                    and up[i] > self.touchdown_stop_m
                )
                if not pressed:
                    self._td_since[i] = None
                elif self._td_since[i] is None:
                    self._td_since[i] = float(plan.t)
                # for touchdown_confirm_s: a fast swing's sole reads as landed for a few
                # ms in the air as it decelerates (its inertia a force, its lag a stop)
                held_s = float(plan.t) - self._td_since[i] if pressed else -1.0
                if pressed and held_s >= self.touchdown_confirm_s - 1e-9:
                    self._hold[i] = "held"
                    self._hold_z[i] = zp + float(feet_off[i, 2])
            if self._hold[i] == "held" and s is not None and meas_z is not None:
                # Landed early, still a swing leg in the plan: command the sole where it
                # is (a small preload), so that the leg neither presses the body up (the
                # plan raises the body as the swing legs come down) nor lets go; it
                # stands at the last such height once the plan has it support.
                self._hold_z[i] = body_z + float(meas_z[i]) - _TOUCHDOWN_PRELOAD_M
            if self._hold[i] == "held":
                feet_off[i, 2] = max(float(feet_off[i, 2]), self._hold_z[i] - zp)
            elif self._hold[i] == "fading":
                feet_off[i, 2] += self._fade_m[i] * (1.0 - smoothstep5(2.0 * s))

    def _com_error(self, state: RobotState, plan: Plan, support_legs) -> float | None:
        """The measured centre of mass's offset from the measured support line less the
        plan's from its own (m, along the plan diagonal's normal); None without joint
        angles."""
        q = np.asarray(state.q_rad, dtype=float)
        if q.shape != (4, 3) or not np.all(np.isfinite(q)):
            return None
        i, j = (LEGS.index(leg) for leg in support_legs)
        th_m, e_m = measured_com_offset(
            self._kin, self._mass, q, state.roll_rad, state.pitch_rad, plan.yaw_rad, (i, j)
        )
        th_p, d_p = support_line(plan.feet_m[i], plan.feet_m[j])
        com = plan.com_m if plan.com_m is not None else plan.body_m
        e_p = line_distance(com, th_p, d_p)
        if math.cos(th_m - th_p) < 0.0:  # the two lines folded to opposite normals
            e_m = -e_m
        return e_m - e_p

    def _step_com(self, ch, err, support_legs, cth, sth, dt, w) -> None:
        """(b) from the measured centre of mass: x = -(kp e + ki int e) along the diagonal's
        normal, in incremental form (dx = -kp de - ki e dt), clamped to (b)'s range. Slow
        on purpose: the tilt LQR's fast body motion (non-minimum phase, class doc) rocks a
        robot on its soles at about 2 Hz; this one only carries the centre of mass back
        over the line the soles actually stand on, and only the offset beyond
        ``com_band_m`` (a faster or band-less PI rocks the flat trot the same way). The
        proportional part restarts at each support change (e jumps to the new
        diagonal's); elsewhere x decays as (b)'s does."""
        if err is None:
            self._com_err = None
            self._step_vector(ch, False, 0.0, 0.0, cth, sth, dt, w)
            return
        # the band: within it the soles hold the centre of mass (the flat trot's offset
        # swings by +-3 mm within each phase, at the 2 Hz the body's motion rocks)
        band = self.com_band_m
        err = math.copysign(max(0.0, abs(err) - band), err)
        ch.active = True
        ax, ay, px, py = cth, sth, -sth, cth
        ch.axis = (ax, ay)
        vx, vy = ch.vec
        wx, wy = ch.vel
        c, o = vx * ax + vy * ay, vx * px + vy * py
        od = wx * px + wy * py
        prev = self._com_err
        de = err - prev[1] if prev is not None and prev[0] == tuple(support_legs) else 0.0
        self._com_err = (tuple(support_legs), err)
        if dt > 0.0:  # the offset's rate, low-passed over 20 ms (the sensors' noise)
            k = min(1.0, dt / _COM_RATE_FILTER_S)
            self.com_rate_mps += k * (de / dt - self.com_rate_mps)
        # the integral rests while the offset changes fast: a push or the rocking of a
        # robot on its soles, where moving the body tips it further (class doc)
        limit = self.com_rate_limit_mps
        ki = 0.0 if limit > 0.0 and abs(self.com_rate_mps) > limit else self.com_ki
        c_new = c - self.com_kp * de - ki * err * dt
        c_new = max(-ch.c_max, min(ch.c_max, c_new))
        cd = (c_new - c) / dt if dt > 0.0 else 0.0
        if dt > 0.0:
            o, od = _decay(o, od, w, dt)
        ch.u = 0.0
        ch.vec[:] = [c_new * ax + o * px, c_new * ay + o * py]
        ch.vel[:] = [cd * ax + od * px, cd * ay + od * py]
        ch.c, ch.cd = c_new, cd

    def _step_vector(self, ch, valid, tilt, rate, cth, sth, dt, w) -> None:
        """(a), (b): regulate the component along the diagonal frame's axis (the rotation
        about e for (a), the offset along n for (b)); the other component decays."""
        ch.active = valid
        vx, vy = ch.vec
        wx, wy = ch.vel
        if not valid:
            if dt > 0.0:
                vx, wx = _decay(vx, wx, w, dt)
                vy, wy = _decay(vy, wy, w, dt)
                ch.u = 0.0
            ch.vec[:] = [vx, vy]
            ch.vel[:] = [wx, wy]
            ax, ay = ch.axis
            ch.c, ch.cd = vx * ax + vy * ay, wx * ax + wy * ay
            return
        # (ax, ay): the regulated direction; (px, py): the other horizontal direction
        if ch.method == "a":
            ax, ay, px, py = -sth, cth, cth, sth
        else:
            ax, ay, px, py = cth, sth, -sth, cth
        ch.axis = (ax, ay)
        c, cd = vx * ax + vy * ay, wx * ax + wy * ay
        o, od = vx * px + vy * py, wx * px + wy * py
        if dt > 0.0:
            phi1, phi1d = (tilt - c, rate - cd) if ch.method == "a" else (tilt, rate)
            c, cd = ch.regulate(c, cd, phi1, phi1d, dt)
            o, od = _decay(o, od, w, dt)
        ch.vec[:] = [c * ax + o * px, c * ay + o * py]
        ch.vel[:] = [cd * ax + od * px, cd * ay + od * py]
        ch.c, ch.cd = c, cd

    @staticmethod
    def _rotate_feet(rot: list[float], plan: Plan, body_off: np.ndarray, feet_off: np.ndarray):
        """Foot offsets that turn the body-frame foot targets as if the body were turned by
        the horizontal rotation vector ``rot`` about its centre."""
        rx, ry = rot
        ang = math.hypot(rx, ry)
        if ang == 0.0:
            return
        kx, ky = -rx / ang, -ry / ang  # turn the feet the other way
        ca, sa = math.cos(ang), math.sin(ang)
        cx = float(plan.body_m[0] + body_off[0])
        cy = float(plan.body_m[1] + body_off[1])
        cz = float(plan.body_m[2] + body_off[2])
        feet = plan.feet_m
        for i in range(4):
            px = float(feet[i, 0]) - cx
            py = float(feet[i, 1]) - cy
            pz = float(feet[i, 2]) - cz
            kp = kx * px + ky * py
            # Rodrigues with k = (kx, ky, 0): p cos + (k x p) sin + k (k.p)(1 - cos)
            qx = px * ca + (ky * pz) * sa + kx * kp * (1.0 - ca)
            qy = py * ca + (-kx * pz) * sa + ky * kp * (1.0 - ca)
            qz = pz * ca + (kx * py - ky * px) * sa
            feet_off[i, 0] += qx - px
            feet_off[i, 1] += qy - py
            feet_off[i, 2] += qz - pz


def make_feedback(cfg: Config, method: str | None = None):
    """The feedback for ``method`` (none, a, b, c, d or bc; default
    ``cfg.control.feedback``): :class:`AttitudeFeedback`, or the controller's
    ``NoFeedback`` for "none". Raises ValueError for anything else."""
    method = cfg.control.feedback if method is None else method
    if method not in FEEDBACK_METHODS:
        raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_METHODS)}, got {method!r}")
    if method == "none":
        from titan_daemon.control.trot import NoFeedback  # late: trot may import us

        return NoFeedback()
    return AttitudeFeedback(cfg, tuple(method))
