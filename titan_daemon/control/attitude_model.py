"""Adaptive attitude control in two-leg support (Sec. 3 and Appendix A of the paper).

In two-leg support the robot is an inverted pendulum about the support diagonal. The
paper reduces each of its four stabilisation methods to a planar three-link model in
the vertical plane perpendicular to the diagonal (Fig. 12), linearises it and designs
an optimum regulator (LQR) on the state (phi1, phi1dot, c, cdot), where phi1 is the tilt
of the support legs about the diagonal and c the control variable:

(a) rotation of the body about the diagonal            c = phi2 [rad], input M [N m]
(b) translation of the body perpendicular to it        c = x [m],      input F [N]
(c) vertical swing motion of the recovering legs       c = phi2 [rad], input M [N m]
(d) horizontal swing motion of the recovering legs     c = phi2 [rad], input M [N m]

This module builds those models from the robot's parameters in config, designs the
regulators with ``control.lqr`` and simulates them (linear and nonlinear); the runtime
feedback that plugs into :class:`titan_daemon.control.trot.TrotController` is
:mod:`titan_daemon.control.attitude`.

The plane and the coordinates
-----------------------------
The support diagonal is the line cos(theta) x + sin(theta) y = d through the two support
soles (control/support.py). The model plane has the horizontal coordinate
n = cos(theta) x + sin(theta) y - d (distance from the diagonal, positive on the side its
normal (cos theta, sin theta) points to) and the height z above the ground. Every angle
is positive when it tips the upper end towards +n, which is a right-handed rotation about
the diagonal direction e = (-sin theta, cos theta, 0); the tilt phi1 read from the
attitude sensor is that rotation.

Modelling choices (the paper gives the equations' structure, not TITAN-VIII's numbers)
-------------------------------------------------------------------------------------
* Pose. The nominal stance of ``robot`` (soles at (+-foot_x, +-foot_y), body centre at
  body_height_m), supported by fr + rl (the fl-rr diagonal is its mirror image and gives
  the same model). The swing legs fl, rr are at mid-swing: sole over its nominal point,
  raised by ``gait.lift_height_m`` and stretched outward by ``gait.stretch_m``
  (Fig. 16(b)); joint angles from the controller's IK.
* Mass properties. Every leg link (coxa j1->j2, thigh j2->j3, shank j3->sole) is a
  uniform thin rod of its config mass between its joints; the body is a uniform box
  (body_length/width/thickness, body_mass_kg). Each is projected into the plane: a rod
  of mass m whose in-plane extent is v has the inertia m |v|^2 / 12 about its centre;
  the box's inertia about the diagonal is Ixx sin^2(theta) + Iyy cos^2(theta).
* Link 1 (support legs, all joints held) turns about the diagonal on the ground (a
  frictionless line pivot; the soles do not slip or lift). Link 1 ends at the body
  centre, where link 2 (the body) is attached.
* (a) The body with both swing legs held in their pose turns relative to link 1 about
  the axis through the body centre parallel to the diagonal (angle phi2, torque M
  between link 1 and the body). Eq. 33, 34 are this model with the masses lumped at the
  link ends.
* (b) The body with both swing legs slides along link 1's n axis through the body
  centre (displacement x, force F); the body does not turn relative to link 1.
* (c), (d) The body is rigid with link 1; each swing leg's thigh and shank turn about
  its hip pitch joint j2 by the same angle phi2 (two actuators with torque M each, the
  paper's 2M). The paper's links are idealised and so are ours: for (c) the leg lies
  horizontally outward (only the n offsets of its parts from j2 are kept), so turning
  it moves the sole vertically: one sole up, the other down, the legs' common centre of
  mass stays put. For (d) the leg hangs below j2 (only the z offsets are kept), so
  turning it moves both soles horizontally across the diagonal in the same direction
  and shifts the centre of mass (the gravity term of Eq. 43). The coxas stay with the
  body. The lever ``sole_lever_m`` (j2 to sole in the kept direction) converts phi2
  into the sole displacement the runtime commands.
* Optional sole moment (``attitude.sole_moment``, off by default: Eq. 33-44 have none).
  The ankles keep the soles parallel to the body, so the soles resist the tilt until the
  centre of mass passes the sole edge: about 8 deg on TITAN-VIII (Sec. 4.1). Modelled as
  a saturating rotational spring at the pivot, -sat(k_s phi1, M_s), with
  M_s = G sin(sole_recovery_deg) (G = g * sum m_i z_i, the gravity stiffness) and
  k_s = M_s / sole_elastic_deg. Linearised it is the spring k_s.

Dynamics. Lagrange's equations of the 2-DOF chain, M(q) qdd + C(q, qd) + dV/dq = Q u,
in closed form (see :meth:`ThreeLinkModel.accel`); internal actuator force or torque on
the relative coordinate only (Q = (0, number of actuators)). The state-space model is
the central-difference linearisation of the nonlinear state derivative at the upright
equilibrium. The tests check the nonlinear accelerations against MuJoCo models of the
same links and energy conservation, and the linearisation against closed forms and
nonlinear simulations.

Regulator. Bryson's rule: R = 1 / u_max^2 with the actuator limits of Appendix A
(``torque_limit_nm`` = 10 N m, ``force_limit_n`` = 100 N) and Q = diag(1 / phi1_max^2,
0, 1 / c_max^2, 0) with the acceptable tilt ``phi1_max_deg`` and the acceptable range of
the control variable (``body_rotation_max_deg``, ``body_translation_max_m``,
``swing_angle_max_deg``). Gains u = -K x (:func:`paper_form`: the paper's u = +k x).
On these unstable plants Bryson's weights ask for several times the limit, while the
paper's gains put the input at the limit for Fig. 13's start (Eq. 35: 118 N m/rad x
5 deg = 10.3 N m). So by default (``limit_effort``) Q is scaled by the largest s <= 1
for which the linear response to ``design_tilt_deg`` (5 deg) needs at most u_max
(:func:`design_limited`). When no s does, plain Bryson is kept and the actuator
saturates: with the default robot, model (b) needs 100.6 N even under a near
minimum-energy regulator.

Reading Appendix A (OCR). Eq. 33, 34 are model (a) with m1 at l1/2, the body and both
swing legs (m2 + 2 m3) at l1 and the distal centre of mass on the joint:
phi1dd = -(M - G phi1) / (I1 + m1 l1^2/4 + (m2 + 2 m3) l1^2),
(I2 + 2 I3 + 2 m3 ((l2 + l3)/2)^2)(phi1dd + phi2dd) = M (checked in the tests). Eq. 36,
37 are garbled (phi for phi1, l for l1, a bare 1/m); their "- m2 g x" makes the paper's x
point away from the tilt, opposite to ours. Eq. 39, 42 carry 2M (two swing-leg
actuators; "m3 l2^2 / 2" reads as 2 m3 l2^2); Eq. 40's denominator (l3/4) disagrees with
its numerator (l3/2); Eq. 43's -cos(phi2) coupling and gravity term m3 g l3/2
sin(phi1 + phi2) are those of a link hanging below the body. We derive our own
equations rather than transcribe these.

Settling time: the last time |phi1| is outside the band max(2 % of |phi1(0)|, 0.1 deg)
(the two coincide for the 5 deg start of Fig. 13).

Runtime feedback: see :class:`AttitudeFeedback` and :func:`make_feedback`.

Pure: no I/O, no clock; the feedback's only state is its own integrator, advanced by the
plan's time.

Why one module: the four methods' models, their regulator designs and their simulation
(Fig. 13) are one derivation on shared types (DiagonalGeometry, ThreeLinkModel,
Regulator); about a tenth of the file is that derivation, written out above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from titan_daemon.config import LEGS, Config
from titan_daemon.control.gravity import G
from titan_daemon.control.kinematics import SIDE_Y, LegKinematics
from titan_daemon.control.support import support_line

if TYPE_CHECKING:  # pragma: no cover - types only (trot.py may import this module)
    pass


METHODS = ("a", "b", "c", "d")
"""The four methods of Sec. 3 (Fig. 11)."""

FEEDBACK_METHODS = ("none", "a", "b", "c", "d", "bc")
"""Runtime choices: no feedback, one method, or (b) + (c) superimposed (Sec. 4.1)."""

CONTROL_NAMES = {
    "a": "body rotation phi2",
    "b": "body translation x",
    "c": "swing angle phi2",
    "d": "swing angle phi2",
}
METHOD_TITLES = {
    "a": "(a) rotation of the body about the diagonal",
    "b": "(b) translation of the body perpendicular to the diagonal",
    "c": "(c) vertical swing motion of the swing legs",
    "d": "(d) horizontal swing motion of the swing legs",
}


# ----------------------------------------------------------------------------- paper


@dataclass(frozen=True)
class PaperRegulator:
    """A regulator as printed in Appendix A: input = sum(gains * (phi1, phi1dot, c, cdot))."""

    method: str
    equation: str
    gains: tuple[float, float, float, float]
    input_name: str
    input_unit: str


PAPER_REGULATORS = {
    "a": PaperRegulator("a", "Eq. 35", (118.0, 20.0, 1.0, 1.87), "M", "N m"),
    "b": PaperRegulator("b", "Eq. 38", (1543.8, 275.7, -5006.5, -883.3), "F", "N"),
    "c": PaperRegulator("c", "Eq. 41", (140.9, 27.6, 1.0, 1.49), "M", "N m"),
    "d": PaperRegulator("d", "Eq. 44", (122.7, 22.2, -8.9, -0.56), "M", "N m"),
}
"""Appendix A's optimum regulators for TITAN-VIII (whose masses and lengths the paper
does not give): a plausibility reference for ours, not a target."""


# ----------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class PlanarBody:
    """A rigid body in the model plane: mass [kg], centre of mass (n, z) [m] in the frame
    it is given in, and moment of inertia about its centre of mass around the diagonal
    direction [kg m^2]."""

    mass_kg: float
    com_m: tuple[float, float]
    inertia_kgm2: float

    @staticmethod
    def rod(mass_kg: float, a: Sequence[float], b: Sequence[float]) -> PlanarBody:
        """A uniform thin rod between the in-plane points a and b."""
        dn, dz = float(b[0]) - float(a[0]), float(b[1]) - float(a[1])
        com = (0.5 * (float(a[0]) + float(b[0])), 0.5 * (float(a[1]) + float(b[1])))
        return PlanarBody(float(mass_kg), com, float(mass_kg) * (dn * dn + dz * dz) / 12.0)

    @staticmethod
    def combine(parts: Sequence[PlanarBody]) -> PlanarBody:
        """The rigid union of parts given in one frame (parallel-axis theorem)."""
        m = sum(p.mass_kg for p in parts)
        if m <= 0.0:
            return PlanarBody(0.0, (0.0, 0.0), 0.0)
        cn = sum(p.mass_kg * p.com_m[0] for p in parts) / m
        cz = sum(p.mass_kg * p.com_m[1] for p in parts) / m
        inertia = sum(
            p.inertia_kgm2 + p.mass_kg * ((p.com_m[0] - cn) ** 2 + (p.com_m[1] - cz) ** 2)
            for p in parts
        )
        return PlanarBody(m, (cn, cz), inertia)

    def relative_to(self, origin: Sequence[float]) -> PlanarBody:
        """The same body with its centre of mass given relative to ``origin``."""
        return replace(
            self, com_m=(self.com_m[0] - float(origin[0]), self.com_m[1] - float(origin[1]))
        )


@dataclass(frozen=True)
class DiagonalGeometry:
    """The robot at the model pose, projected into the plane perpendicular to the support
    diagonal (coordinates (n, z), see the module doc). Built by :func:`diagonal_geometry`.

    support: both support legs as rods (all three links each); body: the box; coxa: the
    coxa rod of each swing leg; swing_parts: per swing leg its (thigh, shank) rods;
    swing_pivot_m / swing_sole_m: each swing leg's j2 point and sole; swing_q_rad: the
    swing legs' joint angles (hip yaw, hip pitch, knee) at the pose.
    """

    theta_rad: float
    d_m: float
    support_legs: tuple[str, str]
    swing_legs: tuple[str, str]
    body_centre_m: tuple[float, float]
    support: tuple[PlanarBody, ...]
    body: PlanarBody
    coxa: tuple[PlanarBody, PlanarBody]
    swing_parts: tuple[tuple[PlanarBody, PlanarBody], tuple[PlanarBody, PlanarBody]]
    swing_rods_m: tuple[tuple[tuple[tuple[float, float], tuple[float, float]], ...], ...]
    swing_pivot_m: tuple[tuple[float, float], tuple[float, float]]
    swing_sole_m: tuple[tuple[float, float], tuple[float, float]]
    swing_q_rad: tuple[tuple[float, float, float], tuple[float, float, float]]

    @property
    def total_mass_kg(self) -> float:
        parts = [
            *self.support,
            self.body,
            *self.coxa,
            *(p for leg in self.swing_parts for p in leg),
        ]
        return sum(p.mass_kg for p in parts)


def _body_box_inertia(cfg: Config, theta: float) -> float:
    r = cfg.robot
    m, lx, ly, lz = r.body_mass_kg, r.body_length_m, r.body_width_m, r.body_thickness_m
    ixx = m * (ly * ly + lz * lz) / 12.0
    iyy = m * (lx * lx + lz * lz) / 12.0
    return ixx * math.sin(theta) ** 2 + iyy * math.cos(theta) ** 2


def diagonal_geometry(
    cfg: Config, support_legs: tuple[str, str] = ("fr", "rl")
) -> DiagonalGeometry:
    """Project the robot at the model pose (module doc) into the plane of the support
    diagonal through ``support_legs`` (a diagonal pair). Raises ValueError when the pair
    is not diagonal or the swing pose is out of the legs' reach or joint limits."""
    pairs = {("fl", "rr"), ("rr", "fl"), ("fr", "rl"), ("rl", "fr")}
    if tuple(support_legs) not in pairs:
        raise ValueError(
            f"support_legs must be a diagonal pair (fl, rr) or (fr, rl), got {support_legs!r}"
        )
    r = cfg.robot
    kin = LegKinematics.from_config(cfg)
    H = r.body_height_m
    feet = kin.nominal_feet()  # body frame
    swing_legs = tuple(leg for leg in LEGS if leg not in support_legs)
    sy = SIDE_Y
    for leg in swing_legs:
        i = LEGS.index(leg)
        feet[i, 1] += sy[i] * cfg.gait.stretch_m
        feet[i, 2] += cfg.gait.lift_height_m
    ik = kin.ik(feet)
    if not ik.ok:
        raise ValueError("model pose not reachable: " + "; ".join(ik.faults()))
    joints = kin.joint_positions(ik.q_rad)  # (4, 4, 3): j1, j2, j3, sole; body frame
    i, j = (LEGS.index(leg) for leg in support_legs)
    theta, d = support_line(feet[i, :2], feet[j, :2])
    c, s = math.cos(theta), math.sin(theta)

    def plane(p: np.ndarray) -> tuple[float, float]:
        return (c * float(p[0]) + s * float(p[1]) - d, float(p[2]) + H)

    masses = (r.hip_yaw_mass_kg, r.thigh_mass_kg, r.shank_mass_kg)

    def rods(leg: str) -> list[PlanarBody]:
        pts = [plane(p) for p in joints[LEGS.index(leg)]]
        return [PlanarBody.rod(masses[k], pts[k], pts[k + 1]) for k in range(3)]

    support = tuple(p for leg in support_legs for p in rods(leg))
    body = PlanarBody(r.body_mass_kg, plane(np.zeros(3)), _body_box_inertia(cfg, theta))
    coxa, parts, rod_ends, pivots, soles, qs = [], [], [], [], [], []
    for leg in swing_legs:
        k = LEGS.index(leg)
        pts = [plane(p) for p in joints[k]]
        legs_rods = rods(leg)
        coxa.append(legs_rods[0])
        parts.append((legs_rods[1], legs_rods[2]))
        rod_ends.append(((pts[1], pts[2]), (pts[2], pts[3])))
        pivots.append(pts[1])
        soles.append(pts[3])
        qs.append(tuple(float(v) for v in ik.q_rad[k]))
    return DiagonalGeometry(
        theta_rad=theta,
        d_m=d,
        support_legs=tuple(support_legs),
        swing_legs=swing_legs,
        body_centre_m=plane(np.zeros(3)),
        support=support,
        body=body,
        coxa=(coxa[0], coxa[1]),
        swing_parts=(parts[0], parts[1]),
        swing_rods_m=tuple(rod_ends),
        swing_pivot_m=(pivots[0], pivots[1]),
        swing_sole_m=(soles[0], soles[1]),
        swing_q_rad=(qs[0], qs[1]),
    )


# ----------------------------------------------------------------------------- model


@dataclass(frozen=True)
class DistalGroup:
    """Bodies moved by the model's second coordinate: ``pivot_m`` is the joint in link 1's
    frame (pivot on the ground at the origin, upright at phi1 = 0), ``body`` the group's
    mass properties with its centre of mass relative to the pivot (at q2 = 0)."""

    pivot_m: tuple[float, float]
    body: PlanarBody


def _rot(phi: float, a: float, b: float) -> tuple[float, float]:
    """Turn the in-plane vector (a, b) by phi in the model's sense (towards +n)."""
    c, s = math.cos(phi), math.sin(phi)
    return a * c + b * s, -a * s + b * c


@dataclass(frozen=True)
class ThreeLinkModel:
    """One of the four planar models (module doc), q = (phi1, q2), x = (q, qdot).

    joint: "revolute" (q2 = phi2 [rad], input a torque [N m]) or "prismatic" (q2 = x [m]
    along link 1's n axis, input a force [N]). Each distal group gets the input u (two
    groups: the two swing legs' actuators). Positive u drives q2 positively.
    """

    method: str
    joint: str
    link1: PlanarBody
    groups: tuple[DistalGroup, ...]
    u_max: float
    g: float = G
    sole_stiffness_nm_per_rad: float = 0.0
    sole_moment_limit_nm: float = math.inf
    sole_lever_m: float = 0.0
    description: str = ""

    @property
    def n_actuators(self) -> int:
        return len(self.groups)

    @property
    def control_unit(self) -> str:
        return "m" if self.joint == "prismatic" else "rad"

    @property
    def input_unit(self) -> str:
        return "N" if self.joint == "prismatic" else "N m"

    @property
    def input_name(self) -> str:
        return "F" if self.joint == "prismatic" else "M"

    @property
    def gravity_stiffness_nm_per_rad(self) -> float:
        """G = g * sum(m_i z_i) at the upright pose: the toppling moment per radian."""
        mz = self.link1.mass_kg * self.link1.com_m[1]
        for grp in self.groups:
            mz += grp.body.mass_kg * (grp.pivot_m[1] + grp.body.com_m[1])
        return self.g * mz

    # ---------------------------------------------------------------- Lagrange terms

    def mass_matrix(self, q2: float) -> np.ndarray:
        """M(q) (2, 2); it depends on q2 only."""
        l1 = self.link1
        m11 = l1.inertia_kgm2 + l1.mass_kg * (l1.com_m[0] ** 2 + l1.com_m[1] ** 2)
        m12 = m22 = 0.0
        for grp in self.groups:
            m, (a, b), inertia = grp.body.mass_kg, grp.body.com_m, grp.body.inertia_kgm2
            p, h = grp.pivot_m
            if self.joint == "revolute":
                jk = inertia + m * (a * a + b * b)
                ck = math.cos(q2) * (p * a + h * b) + math.sin(q2) * (p * b - h * a)
                m11 += m * (p * p + h * h) + jk + 2.0 * m * ck
                m12 += jk + m * ck
                m22 += jk
            else:
                sa, sb = p + q2 + a, h + b
                m11 += inertia + m * (sa * sa + sb * sb)
                m12 += m * sb
                m22 += m
        return np.array([[m11, m12], [m12, m22]])

    def _dmass(self, q2: float) -> tuple[float, float]:
        """(dM11/dq2, dM12/dq2); dM22/dq2 = 0."""
        d11 = d12 = 0.0
        for grp in self.groups:
            m, (a, b) = grp.body.mass_kg, grp.body.com_m
            p, h = grp.pivot_m
            if self.joint == "revolute":
                dck = -math.sin(q2) * (p * a + h * b) + math.cos(q2) * (p * b - h * a)
                d11 += 2.0 * m * dck
                d12 += m * dck
            else:
                d11 += 2.0 * m * (p + q2 + a)
        return d11, d12

    def potential(self, q: Sequence[float]) -> float:
        """Gravity potential [J] (zero at the pivot height) plus the linear sole spring's
        energy where it does not saturate."""
        phi, q2 = float(q[0]), float(q[1])
        l1 = self.link1
        v = l1.mass_kg * _rot(phi, *l1.com_m)[1]
        for grp in self.groups:
            m, (a, b) = grp.body.mass_kg, grp.body.com_m
            p, h = grp.pivot_m
            if self.joint == "revolute":
                v += m * (_rot(phi, p, h)[1] + _rot(phi + q2, a, b)[1])
            else:
                v += m * _rot(phi, p + q2 + a, h + b)[1]
        return self.g * v + self._sole_energy(phi)

    def _sole_energy(self, phi: float) -> float:
        k, lim = self.sole_stiffness_nm_per_rad, self.sole_moment_limit_nm
        if k <= 0.0:
            return 0.0
        knee = lim / k
        if abs(phi) <= knee:
            return 0.5 * k * phi * phi
        return 0.5 * k * knee * knee + lim * (abs(phi) - knee)

    def sole_moment(self, phi1: float) -> float:
        """Restoring moment of the soles on link 1 [N m] (0 when the option is off)."""
        k = self.sole_stiffness_nm_per_rad
        if k <= 0.0:
            return 0.0
        return -max(-self.sole_moment_limit_nm, min(self.sole_moment_limit_nm, k * phi1))

    def gravity(self, q: Sequence[float]) -> tuple[float, float]:
        """dV/dq of gravity alone (the generalized gravity forces are its negative)."""
        phi, q2 = float(q[0]), float(q[1])
        cp, sp = math.cos(phi), math.sin(phi)
        l1 = self.link1
        a1, b1 = l1.com_m
        g1 = l1.mass_kg * (-a1 * cp - b1 * sp)
        g2 = 0.0
        for grp in self.groups:
            m, (a, b) = grp.body.mass_kg, grp.body.com_m
            p, h = grp.pivot_m
            if self.joint == "revolute":
                cs, ss = math.cos(phi + q2), math.sin(phi + q2)
                dk = -a * cs - b * ss
                g1 += m * ((-p * cp - h * sp) + dk)
                g2 += m * dk
            else:
                g1 += m * (-(p + q2 + a) * cp - (h + b) * sp)
                g2 += m * (-sp)
        return self.g * g1, self.g * g2

    def accel(self, x: Sequence[float], u: float) -> tuple[float, float]:
        """(phi1dd, q2dd) of the nonlinear model at state x for input u.

        M(q2) qdd = Q u - C - dV/dq + (sole moment, 0), with the Coriolis/centrifugal
        terms of a mass matrix that depends on q2 only:
        C1 = (M11' phi1d + M12' q2d) q2d, C2 = -M11' phi1d^2 / 2.
        """
        phi, q2, phid, q2d = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        mm = self.mass_matrix(q2)
        d11, d12 = self._dmass(q2)
        g1, g2 = self.gravity((phi, q2))
        r1 = -(d11 * phid + d12 * q2d) * q2d - g1 + self.sole_moment(phi)
        r2 = self.n_actuators * u + 0.5 * d11 * phid * phid - g2
        det = mm[0, 0] * mm[1, 1] - mm[0, 1] * mm[1, 0]
        return (
            (mm[1, 1] * r1 - mm[0, 1] * r2) / det,
            (mm[0, 0] * r2 - mm[1, 0] * r1) / det,
        )

    def energy(self, x: Sequence[float]) -> float:
        """Kinetic plus potential energy [J] of state x."""
        qd = np.array([float(x[2]), float(x[3])])
        return 0.5 * float(qd @ self.mass_matrix(float(x[1])) @ qd) + self.potential(x[:2])

    def derivative(self, x: Sequence[float], u: float) -> np.ndarray:
        """State derivative of x = (phi1, q2, phi1dot, q2dot) (the integrator's order)."""
        a1, a2 = self.accel(x, u)
        return np.array([x[2], x[3], a1, a2])

    # ---------------------------------------------------------------- linear model

    def linearise(self, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """(A (4, 4), B (4, 1)) of the state (phi1, phi1dot, q2, q2dot) at the upright
        equilibrium, by central differences of the nonlinear state derivative."""
        perm = (0, 2, 1, 3)  # paper order -> integrator order (phi1, q2, phi1d, q2d)

        def f(xp: np.ndarray, u: float) -> np.ndarray:
            xi = xp[list(perm)]
            d = self.derivative(xi, u)
            return d[list(perm)]

        A = np.zeros((4, 4))
        for k in range(4):
            e = np.zeros(4)
            e[k] = eps
            A[:, k] = (f(e, 0.0) - f(-e, 0.0)) / (2.0 * eps)
        B = ((f(np.zeros(4), eps) - f(np.zeros(4), -eps)) / (2.0 * eps)).reshape(4, 1)
        return A, B


def _swing_group(geo: DiagonalGeometry, leg: int, kind: str) -> tuple[DistalGroup, float]:
    """The idealised swing leg of (c) (kind "vertical": horizontal link) or (d) ("horizontal":
    hanging link); returns the group and the sole's lever from the pivot [m]."""
    pn, pz = geo.swing_pivot_m[leg]
    rods = []
    for (a, b), part in zip(geo.swing_rods_m[leg], geo.swing_parts[leg], strict=True):
        if kind == "vertical":
            ia, ib = (a[0] - pn, 0.0), (b[0] - pn, 0.0)
        else:
            ia, ib = (0.0, a[1] - pz), (0.0, b[1] - pz)
        rods.append(PlanarBody.rod(part.mass_kg, ia, ib))
    sn, sz = geo.swing_sole_m[leg]
    lever = abs(sn - pn) if kind == "vertical" else abs(sz - pz)
    return DistalGroup((pn, pz), PlanarBody.combine(rods)), lever


def build_model(
    cfg: Config, method: str, geometry: DiagonalGeometry | None = None
) -> ThreeLinkModel:
    """The planar model of ``method`` (a, b, c or d) from the robot in ``cfg`` (module doc).
    Raises ValueError for an unknown method."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    geo = diagonal_geometry(cfg) if geometry is None else geometry
    att = cfg.attitude
    support = PlanarBody.combine(geo.support)
    swing_all = [*geo.coxa, *(p for leg in geo.swing_parts for p in leg)]
    centre = geo.body_centre_m
    lever = 0.0
    if method in ("a", "b"):
        link1 = support
        distal = PlanarBody.combine([geo.body, *swing_all]).relative_to(centre)
        groups = (DistalGroup(centre, distal),)
        joint = "revolute" if method == "a" else "prismatic"
        u_max = att.torque_limit_nm if method == "a" else att.force_limit_n
    else:
        link1 = PlanarBody.combine([*geo.support, geo.body, *geo.coxa])
        kind = "vertical" if method == "c" else "horizontal"
        built = [_swing_group(geo, k, kind) for k in range(2)]
        groups = tuple(g for g, _ in built)
        lever = built[0][1]
        joint = "revolute"
        u_max = att.torque_limit_nm
    model = ThreeLinkModel(
        method=method,
        joint=joint,
        link1=link1,
        groups=groups,
        u_max=u_max,
        sole_lever_m=lever,
        description=METHOD_TITLES[method],
    )
    if att.sole_moment:
        limit = model.gravity_stiffness_nm_per_rad * math.sin(math.radians(att.sole_recovery_deg))
        model = replace(
            model,
            sole_stiffness_nm_per_rad=limit / math.radians(att.sole_elastic_deg),
            sole_moment_limit_nm=limit,
        )
    return model


# ----------------------------------------------------------------------------- regulator


def control_max(cfg: Config, method: str) -> float:
    """The acceptable range of the control variable of ``method`` [rad or m]: the Bryson
    weight of c and the runtime clamp."""
    att = cfg.attitude
    if method == "a":
        return math.radians(att.body_rotation_max_deg)
    if method == "b":
        return att.body_translation_max_m
    if method in ("c", "d"):
        return math.radians(att.swing_angle_max_deg)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


def bryson_weights(cfg: Config, model: ThreeLinkModel) -> tuple[np.ndarray, np.ndarray]:
    """(Q (4, 4), R (1, 1)) by Bryson's rule: Q = diag(1/phi1_max^2, 0, 1/c_max^2, 0),
    R = 1/u_max^2 (module doc)."""
    phi1_max = math.radians(cfg.attitude.phi1_max_deg)
    c_max = control_max(cfg, model.method)
    Q = np.diag([1.0 / phi1_max**2, 0.0, 1.0 / c_max**2, 0.0])
    R = np.array([[1.0 / model.u_max**2]])
    return Q, R


@dataclass(frozen=True)
class Regulator:
    """An LQR design: u = -K x on x = (phi1, phi1dot, c, cdot) for ``model``.

    A, B: the linear model; K (4,): the gains; S: the Riccati solution; poles: the
    closed-loop eigenvalues; Q, R: the weights used. ``dt_s`` is None for a continuous
    design, else the period of a discrete design (dlqr on the zero-order-hold model).
    ``q_scale`` is the factor applied to the Bryson Q by :func:`design_limited` (1: plain
    Bryson) and ``peak_effort`` the peak |u| of the linear response to its design tilt.
    """

    model: ThreeLinkModel
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt_s: float | None = None
    q_scale: float = 1.0
    peak_effort: float = math.nan

    @property
    def method(self) -> str:
        return self.model.method

    @property
    def closed_loop(self) -> np.ndarray:
        """A - B K (continuous designs)."""
        return self.A - self.B @ self.K.reshape(1, 4)

    @property
    def limit_met(self) -> bool:
        """The design tilt is recovered within the actuator limit (linear model)."""
        return bool(self.peak_effort <= self.model.u_max * (1.0 + 1e-9))

    def effort(self, x: np.ndarray) -> np.ndarray:
        """u = -K x for states x (..., 4)."""
        return -(np.asarray(x, dtype=float) @ self.K)


def design(
    model: ThreeLinkModel,
    Q: np.ndarray,
    R: np.ndarray,
    dt_s: float | None = None,
) -> Regulator:
    """The LQR of ``model`` with weights Q, R (``control.lqr``), or with ``dt_s`` the
    discrete LQR (``control.dlqr``) of its zero-order-hold discretisation (``control.c2d``)."""
    import control as ct  # imported here: building the CLI stays cheap

    A, B = model.linearise()
    if dt_s is None:
        K, S, E = ct.lqr(A, B, Q, R)
    else:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        sysd = ct.c2d(ct.ss(A, B, np.eye(4), np.zeros((4, 1))), dt_s)
        K, S, E = ct.dlqr(sysd.A, sysd.B, Q, R)
    K = np.asarray(K, dtype=float).reshape(4)
    return Regulator(
        model, A, B, K, np.asarray(S), np.asarray(E), np.asarray(Q), np.asarray(R), dt_s
    )


def position_input_pole_zero(model: ThreeLinkModel) -> tuple[float, float]:
    """(p, z) [1/s] of phi1's response to the control variable c moved as a commanded
    position (a position-controlled robot: input cdd, from the linearised model with the
    actuator force eliminated): p the unstable pole (c held), z the smallest right
    half-plane zero, nan when there is none.

    For (b) z = sqrt(g / h), h the height of the sliding body's centre of mass above the
    pivot: to shift the centre of mass back over the support line the body must be
    accelerated towards it, and the reaction first tips the robot further. With z close
    above p the recovery is poor whatever the design: a loop closed on phi1 has a
    sensitivity peak of at least (z + p) / (z - p) (a right half-plane pole-zero pair),
    8.9 for the default robot (p 5.0/s, z 6.27/s); with the full-state LQR it shows as
    undershoot: from an initial tilt, phi1 first grows to at least 3.7 times it (the best
    of a grid of Q weights, linear model (b)) at about 660 N of force per degree of
    initial tilt (the limit is 100 N). (c) has a double zero at the origin instead (a
    pure reaction torque: no lasting effect, limited by the swing range); (d)'s zeros are
    imaginary at the default stance (its centre-of-mass shift is tiny)."""
    import control as ct

    A, B = model.linearise()
    b1, b3 = float(B[1, 0]), float(B[3, 0])
    # F = (cdd - A[3] x) / b3 into the phi1 row: x' = Ar x + Br cdd
    Ar = A.copy()
    Ar[1] = A[1] - (b1 / b3) * A[3]
    Ar[3] = 0.0
    Br = np.array([[0.0], [b1 / b3], [0.0], [1.0]])
    sys_ = ct.ss(Ar, Br, np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 1)))
    p = float(np.max(np.linalg.eigvals(Ar).real))
    zs = [
        float(z.real)
        for z in np.atleast_1d(ct.zeros(sys_))
        if abs(z.imag) < 1e-9 * max(1.0, abs(z)) and z.real > 1e-6
    ]
    return p, (min(zs) if zs else math.nan)


def linear_peak_effort(reg: Regulator, phi1_0_rad: float) -> float:
    """Peak |u| of the linear closed loop from phi1 = phi1_0 (modal solution on a 2 ms
    grid up to six times the slowest time constant, at most 30 s)."""
    acl = reg.closed_loop
    lam, vec = np.linalg.eig(acl)
    slowest = max(float(np.min(-lam.real)), 0.2)  # 1/s
    dt = 2e-3
    n = int(min(30.0, 6.0 / slowest) / dt) + 1
    x0 = np.array([phi1_0_rad, 0.0, 0.0, 0.0])
    if np.linalg.cond(vec) < 1e8:
        coef = np.linalg.solve(vec, x0.astype(complex))
        modes = np.cumprod(np.tile(np.exp(lam * dt), (n, 1)), axis=0) / np.exp(lam * dt)
        u = -(modes @ ((reg.K @ vec) * coef))
        return float(np.max(np.abs(u.real)))
    from scipy.linalg import expm  # defective closed loop: step the transition matrix

    phi = expm(acl * dt)
    x, peak = x0, 0.0
    for _ in range(n):
        peak = max(peak, abs(float(reg.K @ x)))
        x = phi @ x
    return peak


def design_limited(
    model: ThreeLinkModel,
    Q: np.ndarray,
    R: np.ndarray,
    design_tilt_rad: float,
    min_scale: float = 1e-8,
) -> Regulator:
    """Bryson's design held to the actuator limit: the LQR with weights (s Q, R), where
    s <= 1 is the largest factor whose linear response to phi1 = design_tilt needs no more
    than u_max (bisection on log s). s = 1 when Bryson's weights already respect the
    limit, and also (with ``limit_met`` False) when not even s = min_scale, a near
    minimum-energy regulator, does: then the actuator must saturate whatever the weights,
    and Bryson's design is the better-damped choice."""
    umax = model.u_max

    def trial(s: float) -> Regulator:
        reg = design(model, s * Q, R)
        return replace(reg, q_scale=s, peak_effort=linear_peak_effort(reg, design_tilt_rad))

    plain = trial(1.0)
    if plain.peak_effort <= umax:
        return plain
    low = trial(min_scale)
    if low.peak_effort > umax:
        # No scale meets the limit (the near minimum-energy regulator leaves lightly
        # damped modes undamped): keep Bryson's design; the actuator will saturate.
        return plain
    lo, hi = math.log(min_scale), 0.0  # feasible, infeasible
    best = low
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        reg = trial(math.exp(mid))
        if reg.peak_effort <= umax:
            lo, best = mid, reg
        else:
            hi = mid
    return best


def design_all(cfg: Config) -> dict[str, Regulator]:
    """The four continuous regulators with the config's weights: Bryson's rule, held to
    the actuator limit for ``attitude.design_tilt_deg`` when ``attitude.limit_effort``."""
    geo = diagonal_geometry(cfg)
    att = cfg.attitude
    out = {}
    for m in METHODS:
        model = build_model(cfg, m, geo)
        Q, R = bryson_weights(cfg, model)
        tilt = math.radians(att.design_tilt_deg)
        if att.limit_effort:
            out[m] = design_limited(model, Q, R, tilt)
        else:
            reg = design(model, Q, R)
            out[m] = replace(reg, peak_effort=linear_peak_effort(reg, tilt))
    return out


def paper_form(reg: Regulator) -> np.ndarray:
    """Our gains written as the paper prints its regulators, input = +k x.

    The paper does not define the positive senses of M, F, phi2 and x. Every printed
    regulator has a positive phi1 gain, so k = -K with the overall sign chosen to make
    k[0] positive; k[2], k[3] then compare with the paper's where its control variable
    has our positive sense (a turn towards the side the legs tilt to, or a shift to it)."""
    k = -np.asarray(reg.K, dtype=float)
    return k if k[0] >= 0.0 else -k


# ----------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class Response:
    """A closed-loop run: t (N,), x (N, 4) in (phi1, phi1dot, c, cdot) order, u (N,).

    ``saturated``: the regulator asked for more than the actuator limit. ``stopped_s``:
    the time a nonlinear run left the model's range (|phi1| or |c| beyond the stop
    values) and was ended, else None."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    nonlinear: bool
    saturated: bool
    stopped_s: float | None = None

    def settling_time(self, band_rad: float | None = None) -> float:
        """The last time |phi1| is outside the band (default max(2 % of |phi1(0)|,
        0.1 deg)); 0 if never, inf if still outside at the end of the run (or stopped)."""
        if band_rad is None:
            band_rad = max(0.02 * abs(float(self.x[0, 0])), math.radians(0.1))
        out = np.nonzero(np.abs(self.x[:, 0]) > band_rad)[0]
        if out.size == 0:
            return 0.0
        if out[-1] == len(self.t) - 1 or self.stopped_s is not None:
            return math.inf
        return float(self.t[out[-1] + 1])

    def peaks(self) -> dict[str, float]:
        """Peak |phi1| [rad], |c| [rad or m] and |u| [N m or N]."""
        return {
            "phi1": float(np.max(np.abs(self.x[:, 0]))),
            "control": float(np.max(np.abs(self.x[:, 2]))),
            "effort": float(np.max(np.abs(self.u))),
        }


def simulate(
    reg: Regulator,
    phi1_0_rad: float,
    t_end_s: float = 4.0,
    dt_s: float = 0.002,
    nonlinear: bool = False,
    saturate: bool | None = None,
    stop_phi1_rad: float = math.radians(60.0),
    stop_control: float | None = None,
) -> Response:
    """Closed-loop response from phi1 = phi1_0, everything else 0 (Fig. 13's setting).

    Linear: the exact transition matrix of A - B K. Nonlinear: the model's Lagrange
    equations integrated by scipy's DOP853 (rtol 1e-9) with u = -K x, limited to the
    actuator's u_max when ``saturate`` (default: for the nonlinear model only); the run
    ends early when |phi1| exceeds stop_phi1_rad or |c| exceeds stop_control (default:
    pi for a turning joint, 1 m for the slide), where the planar model means nothing
    any more. Sampled every dt_s up to t_end_s. Continuous designs only."""
    from scipy.integrate import solve_ivp
    from scipy.linalg import expm

    if reg.dt_s is not None:
        raise ValueError("simulate needs a continuous design (dt_s None)")
    if not (t_end_s > 0.0 and dt_s > 0.0):
        raise ValueError("t_end_s and dt_s must be > 0")
    n = round(t_end_s / dt_s) + 1
    t = np.arange(n) * dt_s
    x0 = np.array([phi1_0_rad, 0.0, 0.0, 0.0])
    sat = nonlinear if saturate is None else saturate
    umax = reg.model.u_max
    if not nonlinear:
        if sat:
            raise ValueError("the linear simulation has no input limit (saturate=False)")
        phi = expm(reg.closed_loop * dt_s)
        x = np.empty((n, 4))
        x[0] = x0
        for k in range(1, n):
            x[k] = phi @ x[k - 1]
        u = reg.effort(x)
        return Response(t, x, u, False, bool(np.any(np.abs(u) > umax)))
    K, model = reg.K, reg.model
    if stop_control is None:
        stop_control = 1.0 if model.joint == "prismatic" else math.pi

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        u = -(K[0] * y[0] + K[1] * y[2] + K[2] * y[1] + K[3] * y[3])
        if sat:
            u = max(-umax, min(umax, u))
        return model.derivative(y, u)

    def left_range(_t: float, y: np.ndarray) -> float:
        return min(stop_phi1_rad - abs(y[0]), stop_control - abs(y[1]))

    left_range.terminal = True
    sol = solve_ivp(
        rhs,
        (0.0, t[-1]),
        x0[[0, 2, 1, 3]],
        method="DOP853",
        t_eval=t,
        rtol=1e-9,
        atol=1e-11,
        events=left_range,
    )
    if sol.status < 0:  # pragma: no cover - DOP853 on these smooth models
        raise RuntimeError(f"simulation failed: {sol.message}")
    stopped = float(sol.t_events[0][0]) if sol.status == 1 else None
    x = sol.y.T[:, [0, 2, 1, 3]]
    u_free = reg.effort(x)
    u = np.clip(u_free, -umax, umax) if sat else u_free
    return Response(sol.t, x, u, True, bool(np.any(np.abs(u_free) > umax)), stopped)
