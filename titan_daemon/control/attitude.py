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
from titan_daemon.control.support import phi1_rate, tilt_about_diagonal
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
        self._t: float | None = None
        self.phi1_rad = 0.0
        self.phi1_rate_radps = 0.0
        self.active = False

    def reset(self) -> None:
        """Forget the internal state (all corrections back to zero)."""
        for ch in self.channels.values():
            ch.reset()
        self._t = None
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
        if valid:
            # The support legs' tilt (for (a) the body's own rotation taken out) against
            # the soles' band, with hysteresis (class doc).
            leg_tilt = abs(tilt - (self.channels["a"].c if "a" in self.channels else 0.0))
            if leg_tilt > self.band_on_rad:
                self.engaged = True
            elif leg_tilt < self.band_off_rad:
                self.engaged = False
        else:
            self.engaged = False
        self.active = valid
        valid = valid and self.engaged
        body_off = np.zeros(3)
        feet_off = np.zeros((4, 3))
        swing = [i for i, leg in enumerate(LEGS) if leg not in support_legs] if two_leg else []
        gates = [
            _gate(float(plan.swing_height_m[i]), self.swing_min_height_m, self.gate_blend_m)
            for i in swing
        ]
        w = self.decay_w
        self.phi1_rad, self.phi1_rate_radps = tilt, rate
        for m, ch in self.channels.items():
            if m in ("a", "b"):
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
        return body_off, feet_off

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
