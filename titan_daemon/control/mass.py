"""The robot's mass model for the feedforward: the legs' links as point masses (centre of
mass offset of the body, gravity and inertia torques of each leg) and the support legs'
shares of the ground force for a centre of pressure (the lever rule)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from titan_daemon.config import RobotConfig
from titan_daemon.control.gravity import G
from titan_daemon.control.kinematics import SIDE_X, SIDE_Y, LegKinematics


class MassModel:
    """Point-mass model of the robot from ``RobotConfig`` (the body kept level).

    The body (body_mass_kg) sits at the body centre; every leg link's mass at the middle
    of the link: the coxa (hip_yaw_mass_kg) between j1 and j2, the thigh (thigh_mass_kg)
    between j2 and j3, the shank (shank_mass_kg, the foot included) between j3 and the
    sole. Positions are body-frame metres, angles model joint angles (kinematics.py
    conventions); arrays are (..., 4, 3) joint angles in ``LEGS`` order.
    """

    def __init__(self, robot: RobotConfig) -> None:
        self.robot = robot
        self.body_kg = float(robot.body_mass_kg)
        self.link_kg = np.array([robot.hip_yaw_mass_kg, robot.thigh_mass_kg, robot.shank_mass_kg])
        self.total_kg = float(robot.total_mass_kg)
        self.leg_kg = float(self.link_kg.sum())
        self._c, self._l1, self._l2 = (
            float(robot.coxa_m),
            float(robot.thigh_m),
            float(robot.shank_m),
        )
        self._hips = np.stack(
            [SIDE_X * robot.hip_x_m, SIDE_Y * robot.hip_y_m, np.zeros(4)], axis=-1
        )
        mt, ms = float(robot.thigh_mass_kg), float(robot.shank_mass_kg)
        # Gravity torques: tau2 = g2 cos q2 + g23 cos(q2 + q3), tau3 = g23 cos(q2 + q3).
        self._g2 = G * (mt * self._l1 / 2.0 + ms * self._l1)
        self._g23 = G * ms * self._l2 / 2.0

    def _radial_height(self, q: np.ndarray):
        """Per link, the distance from the j1 axis along u and the height: (R, Z, dR, dZ)
        with dR, dZ (..., 4, 3 links, 2) the derivatives by q2 and q3."""
        q2, q3 = q[..., 1], q[..., 2]
        c, l1, l2 = self._c, self._l1, self._l2
        c2, s2 = np.cos(q2), np.sin(q2)
        c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
        zero = np.zeros_like(q2)
        R = np.stack([zero + c / 2.0, c + l1 / 2.0 * c2, c + l1 * c2 + l2 / 2.0 * c23], axis=-1)
        Z = np.stack([zero, l1 / 2.0 * s2, l1 * s2 + l2 / 2.0 * s23], axis=-1)
        dR = np.stack(
            [
                np.stack([zero, zero], axis=-1),
                np.stack([-l1 / 2.0 * s2, zero], axis=-1),
                np.stack([-l1 * s2 - l2 / 2.0 * s23, -l2 / 2.0 * s23], axis=-1),
            ],
            axis=-2,
        )
        dZ = np.stack(
            [
                np.stack([zero, zero], axis=-1),
                np.stack([l1 / 2.0 * c2, zero], axis=-1),
                np.stack([l1 * c2 + l2 / 2.0 * c23, l2 / 2.0 * c23], axis=-1),
            ],
            axis=-2,
        )
        return R, Z, dR, dZ

    def link_points(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 3, 3): body-frame position of each leg's coxa, thigh and shank mass."""
        q = np.asarray(q_rad, dtype=float)
        R, Z, _, _ = self._radial_height(q)
        q1 = q[..., 0]
        u = np.stack([-SIDE_Y * np.sin(q1), SIDE_Y * np.cos(q1), np.zeros_like(q1)], axis=-1)
        out = self._hips[:, None, :] + R[..., None] * u[..., None, :]
        out[..., 2] += Z
        return out

    def link_jacobians(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 3, 3, 3): d(link point)/d(q) as J[..., leg, link, axis, joint]."""
        q = np.asarray(q_rad, dtype=float)
        R, _, dR, dZ = self._radial_height(q)
        q1 = q[..., 0]
        s1, c1 = np.sin(q1), np.cos(q1)
        u = np.stack([-SIDE_Y * s1, SIDE_Y * c1, np.zeros_like(q1)], axis=-1)[..., None, :]
        w = np.stack([-SIDE_Y * c1, -SIDE_Y * s1, np.zeros_like(q1)], axis=-1)[..., None, :]
        jac = np.zeros((*R.shape, 3, 3))
        jac[..., 0] = R[..., None] * w
        jac[..., 1] = dR[..., 0, None] * u
        jac[..., 2] = dR[..., 1, None] * u
        jac[..., 2, 1] += dZ[..., 0]
        jac[..., 2, 2] += dZ[..., 1]
        return jac

    def com_offset(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 3): the whole robot's centre of mass relative to the body centre."""
        pts = self.link_points(q_rad)
        return np.einsum("...ilx,l->...x", pts, self.link_kg) / self.total_kg

    def gravity_torques(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 3) joint torques holding the leg links' own weight (N m)."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape == (4, 3):  # one pose: scalar math is cheaper than numpy
            g2, g23 = self._g2, self._g23
            out = []
            for _, q2, q3 in q.tolist():
                t3 = g23 * math.cos(q2 + q3)
                out.append((0.0, g2 * math.cos(q2) + t3, t3))
            return np.array(out)
        c2, c23 = np.cos(q[..., 1]), np.cos(q[..., 1] + q[..., 2])
        out = np.zeros(q.shape)
        out[..., 1] = self._g2 * c2 + self._g23 * c23
        out[..., 2] = self._g23 * c23
        return out

    def inertia_torques(self, q_rad: np.ndarray, link_acc: np.ndarray) -> np.ndarray:
        """(..., 4, 3) joint torques accelerating the link masses at link_acc (..., 4, 3, 3)
        (world-frame m/s^2, gravity not included): sum over links of J^T m a."""
        jac = self.link_jacobians(q_rad)
        return np.einsum("...ilxj,l,...ilx->...ij", jac, self.link_kg, link_acc)


def support_weights(points_xy: Sequence[Sequence[float]], zmp_xy: Sequence[float]) -> list[float]:
    """Shares (summing to 1) of the ground force carried by each support foot so that the
    centre of pressure is at zmp_xy (or as near as the feet allow).

    One foot carries everything; two share by the lever rule along the line through them
    (the ZMP projected onto it, clamped between the feet); three or more take the
    least-squares (minimum norm) shares, which for three feet are the barycentric
    coordinates; negative shares (a ZMP outside the polygon) are dropped and the rest
    renormalised.
    """
    n = len(points_xy)
    if n == 0:
        return []
    if n == 1:
        return [1.0]
    zx, zy = float(zmp_xy[0]), float(zmp_xy[1])
    if n == 2:
        (ax, ay), (bx, by) = ((float(p[0]), float(p[1])) for p in points_xy)
        dx, dy = bx - ax, by - ay
        dd = dx * dx + dy * dy
        s = ((zx - ax) * dx + (zy - ay) * dy) / dd if dd > 0.0 else 0.5
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
        return [1.0 - s, s]
    xs = [float(p[0]) for p in points_xy]
    ys = [float(p[1]) for p in points_xy]
    # Minimum norm w with A w = b, A = [1; x; y]: w = A^T (A A^T)^-1 b (3x3 by Cramer).
    sx, sy = sum(xs), sum(ys)
    sxx = sum(x * x for x in xs)
    syy = sum(y * y for y in ys)
    sxy = sum(x * y for x, y in zip(xs, ys, strict=True))
    m = ((float(n), sx, sy), (sx, sxx, sxy), (sy, sxy, syy))
    det = _det3(m)
    if abs(det) < 1e-12:  # collinear feet: share equally
        return [1.0 / n] * n
    b = (1.0, zx, zy)
    lam = []
    for k in range(3):
        mk = tuple(tuple(b[r] if c == k else m[r][c] for c in range(3)) for r in range(3))
        lam.append(_det3(mk) / det)
    w = [max(lam[0] + lam[1] * x + lam[2] * y, 0.0) for x, y in zip(xs, ys, strict=True)]
    total = sum(w)
    return [x / total for x in w] if total > 0.0 else [1.0 / n] * n


def _det3(m) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def support_loads(
    kin: LegKinematics, mass: MassModel, q_rad: np.ndarray, tau_nm: np.ndarray
) -> np.ndarray:
    """(4,) vertical load (N) each sole carries, from the measured joint torques: the sole's
    force on the ground f solves J^T f = tau - (the leg links' own weight), statics; the
    load is -f_z (body frame, ~ the world's while the body is level)."""
    J = kin.jacobian(q_rad)
    rhs = np.asarray(tau_nm, dtype=float) - mass.gravity_torques(q_rad)
    f = np.linalg.solve(np.swapaxes(J, -1, -2), rhs[..., None])[..., 0]
    return -f[:, 2]


@dataclass
class CoMEstimator:
    """The robot's centre of mass in the body frame and its mass, measured while it stands
    still on four feet: the centre of pressure of the soles' loads (:func:`support_loads`,
    force-weighted foot points from forward kinematics) is then the centre of mass's
    projection, and the loads sum to the weight. Averages ``update`` samples; a payload or
    a model error shows as :meth:`bias_m` (measured minus the model's stand CoM, x y)."""

    model_com_xy_m: tuple[float, float] = (0.0, 0.0)
    min_samples: int = 100
    max_bias_m: float = 0.05
    _sum_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    _sum_load: float = 0.0
    n: int = 0

    def reset(self) -> None:
        self._sum_xy, self._sum_load, self.n = np.zeros(2), 0.0, 0

    def update(self, feet_body_m: np.ndarray, loads_n: np.ndarray) -> None:
        """One sample: the soles (4, 3) in the body frame and their loads (4,), N."""
        total = float(np.sum(loads_n))
        if not total > 0.0 or np.any(loads_n < 0.0):
            return  # a sole pulls: not a stand on four feet
        cop = (np.asarray(feet_body_m)[:, :2] * np.asarray(loads_n)[:, None]).sum(0) / total
        self._sum_xy += cop
        self._sum_load += total
        self.n += 1

    def bias_m(self) -> tuple[float, float]:
        """The measured centre of mass minus the model's (x, y), clamped to
        ``max_bias_m``; (0, 0) before ``min_samples`` samples."""
        if self.n < self.min_samples:
            return (0.0, 0.0)
        b = self._sum_xy / self.n - np.asarray(self.model_com_xy_m)
        r = float(np.hypot(*b))
        if r > self.max_bias_m:
            b = b * (self.max_bias_m / r)
        return (float(b[0]), float(b[1]))

    def weight_n(self) -> float | None:
        """The measured weight (N), or None before ``min_samples`` samples."""
        return self._sum_load / self.n if self.n >= self.min_samples else None
