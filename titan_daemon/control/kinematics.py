"""Forward and inverse kinematics of TITAN-VIII's 3-DOF sprawling legs.

Conventions (shared with the drivers and the simulator, see config.py):

* body frame: x forward, y left, z up, origin at the body centre; legs in the order
  ``LEGS = (fl, fr, rl, rr)``; the hip yaw axis of a leg is at (sx hip_x_m, sy hip_y_m, 0)
  with sx = +1 front / -1 rear and sy = +1 left / -1 right.
* j1 hip_yaw turns the leg plane about +z: its outward unit vector is
  u(q1) = Rz(q1) (0, sy, 0) = (-sy sin q1, sy cos q1, 0); q1 = 0 points straight outward.
* j2 hip_pitch sits on u at coxa_m from the j1 axis, at hip height; the thigh points along
  cos(q2) u + sin(q2) z (q2 = elevation above horizontal).
* j3 knee, relative to the thigh: the shank points along cos(q2+q3) u + sin(q2+q3) z and
  the sole is shank_m along it.

So the foot of a leg is

    p = hip + (coxa + l1 cos q2 + l2 cos(q2+q3)) u(q1) + (l1 sin q2 + l2 sin(q2+q3)) z.

The inverse kinematics picks the branch of the nominal stance: the leg plane points from
the hip towards the foot (radial distance r > 0) and the knee is bent with q3 <= 0, i.e.
the knee high and outboard of the foot (sprawling). Targets the leg cannot reach and
solutions outside the joint limits are reported in :class:`IKResult` (nearest solution in
the leg plane, then clamped to the limits), never raised: the caller decides what a fault
means.

Speed: every call that takes exactly one (4, 3) array runs a per-leg loop in plain
``math`` (about 4x faster than numpy for four legs, see tests/bench/bench_kinematics.py);
any other shape (..., 4, 3) runs vectorised in numpy. Both give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from titan_daemon.config import (
    JOINTS_PER_LEG,
    LEGS,
    Config,
    JointConfig,
    RobotConfig,
    default_joints,
)

__all__ = ["IKResult", "LegKinematics"]

# Horizontal distance (m) of the foot from the j1 axis below which q1 is undefined; q1 = 0.
_AXIS_EPS_M = 1e-9
# A solution this close beyond a limit (rounding of a target on the limit) is clamped
# without being reported.
_LIMIT_TOL_RAD = 1e-9


SIDE_X = np.array([1.0, 1.0, -1.0, -1.0])
"""Per leg (LEGS order: fl fr rl rr) +1 for a front leg, -1 for a rear one."""
SIDE_Y = np.array([1.0, -1.0, 1.0, -1.0])
"""Per leg +1 for a left leg, -1 for a right one."""
for _a in (SIDE_X, SIDE_Y):
    _a.setflags(write=False)


@dataclass(frozen=True)
class IKResult:
    """Joint angles for foot targets, with what could not be honoured.

    Arrays have the target's leading shape: ``q_rad`` (..., 4, 3) in joint order
    (hip_yaw, hip_pitch, knee), ``unreachable`` and ``error_m`` (..., 4), ``limited``
    (..., 4, 3); the leg axis follows ``LEGS``.

    q_rad
        the solution actually usable: for an unreachable target the nearest point of the
        leg's workspace in the leg plane (leg stretched or folded), then every joint
        clamped into [lower_rad, upper_rad].
    unreachable
        the target lies outside the annulus |l1 - l2| <= distance from j2 <= l1 + l2.
    limited
        the joint had to be clamped to its limit (by more than 1e-9 rad: a target exactly
        on a limit is not a fault).
    error_m
        |FK(q_rad) - target|; exactly 0.0 for legs that are neither unreachable nor
        limited (the closed-form solution is exact to rounding).
    """

    q_rad: np.ndarray
    unreachable: np.ndarray
    limited: np.ndarray
    error_m: np.ndarray

    @property
    def ok(self) -> bool:
        """True when every target is reached within the joint limits."""
        return not (bool(self.unreachable.any()) or bool(self.limited.any()))

    @property
    def leg_ok(self) -> np.ndarray:
        """(..., 4) bool: the leg's target is reached within its joint limits."""
        return ~(self.unreachable | self.limited.any(axis=-1))

    def faults(self) -> list[str]:
        """Human-readable description of each problem (for diagnostics and logs); only
        for a single (4, 3) solution."""
        if self.q_rad.shape != (4, 3):
            raise ValueError("faults() describes one (4, 3) solution; index the batch first")
        out = []
        for i, leg in enumerate(LEGS):
            if self.unreachable[i]:
                out.append(f"{leg}: target unreachable, nearest point {self.error_m[i]:.4f} m away")
            for k, joint in enumerate(JOINTS_PER_LEG):
                if self.limited[i, k]:
                    out.append(f"{leg}_{joint}: clamped to its limit ({self.q_rad[i, k]:+.3f} rad)")
        return out


class LegKinematics:
    """Kinematics of the four legs from the robot model and the joint limits.

    Parameters
    ----------
    robot
        geometry (hip_x_m, hip_y_m, coxa_m, thigh_m, shank_m, foot_x_m, foot_y_m,
        body_height_m).
    joints
        joint table with ``lower_rad``/``upper_rad`` per ``<leg>_<joint>`` name
        (``Config.joints``); None means the default table of config.py. Each of the 12
        names must appear once.

    All angles are model joint angles (rad), positions body-frame metres. Arrays are
    (4, 3) per call (fast path) or (..., 4, 3) batches; rows follow ``LEGS``.
    """

    def __init__(self, robot: RobotConfig, joints: Sequence[JointConfig] | None = None) -> None:
        self.robot = robot
        self.coxa_m = float(robot.coxa_m)
        self.thigh_m = float(robot.thigh_m)
        self.shank_m = float(robot.shank_m)
        self.sx = SIDE_X
        self.sy = SIDE_Y
        self.hips_m = np.stack(
            [self.sx * robot.hip_x_m, self.sy * robot.hip_y_m, np.zeros(4)], axis=-1
        )
        lower = np.full((4, 3), np.nan)
        upper = np.full((4, 3), np.nan)
        table = {j.name: j for j in (default_joints() if joints is None else joints)}
        missing = []
        for i, leg in enumerate(LEGS):
            for k, joint in enumerate(JOINTS_PER_LEG):
                j = table.get(f"{leg}_{joint}")
                if j is None:
                    missing.append(f"{leg}_{joint}")
                    continue
                lower[i, k], upper[i, k] = j.lower_rad, j.upper_rad
        if missing:
            raise ValueError(f"joint table lacks {', '.join(missing)}")
        if np.any(lower >= upper):
            raise ValueError("every joint needs lower_rad < upper_rad")
        self.lower_rad = lower
        self.upper_rad = upper
        # Per-leg constants as Python floats for the scalar fast path.
        self._legs = tuple(
            (float(self.hips_m[i, 0]), float(self.hips_m[i, 1]), float(self.sy[i]))
            for i in range(4)
        )
        self._lim = tuple(
            tuple((float(lower[i, k]), float(upper[i, k])) for k in range(3)) for i in range(4)
        )
        self._nominal_feet = np.stack(
            [
                self.sx * robot.foot_x_m,
                self.sy * robot.foot_y_m,
                np.full(4, -robot.body_height_m),
            ],
            axis=-1,
        )

    @classmethod
    def from_config(cls, cfg: Config) -> LegKinematics:
        return cls(cfg.robot, cfg.joints)

    @property
    def reach_m(self) -> float:
        """thigh_m + shank_m: the largest distance from j2 to the sole."""
        return self.thigh_m + self.shank_m

    # ----------------------------------------------------------------- nominal stance

    def nominal_feet(self) -> np.ndarray:
        """(4, 3) nominal stance feet (±foot_x_m, ±foot_y_m, -body_height_m), body frame."""
        return self._nominal_feet.copy()

    def nominal_q(self) -> np.ndarray:
        """(4, 3) joint angles of the nominal stance (rad)."""
        return self.ik(self._nominal_feet).q_rad

    # ----------------------------------------------------------------- forward

    def fk(self, q_rad: np.ndarray) -> np.ndarray:
        """Body-frame foot positions (..., 4, 3) for joint angles q_rad (..., 4, 3)."""
        q = np.asarray(q_rad, dtype=float)
        _check_shape("q_rad", q)
        if q.shape == (4, 3):
            return np.array([self._fk_leg(i, *q[i].tolist()) for i in range(4)])
        return self._fk_array(q)

    def _fk_leg(self, i: int, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
        hx, hy, sy = self._legs[i]
        q23 = q2 + q3
        radial = self.coxa_m + self.thigh_m * math.cos(q2) + self.shank_m * math.cos(q23)
        return (
            hx - sy * radial * math.sin(q1),
            hy + sy * radial * math.cos(q1),
            self.thigh_m * math.sin(q2) + self.shank_m * math.sin(q23),
        )

    def _fk_array(self, q: np.ndarray) -> np.ndarray:
        q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
        q23 = q2 + q3
        radial = self.coxa_m + self.thigh_m * np.cos(q2) + self.shank_m * np.cos(q23)
        return np.stack(
            [
                self.hips_m[:, 0] - self.sy * radial * np.sin(q1),
                self.hips_m[:, 1] + self.sy * radial * np.cos(q1),
                self.thigh_m * np.sin(q2) + self.shank_m * np.sin(q23),
            ],
            axis=-1,
        )

    def joint_positions(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 4, 3) body-frame positions of j1, j2, j3 and the sole of each leg
        (for drawing the legs, e.g. Foxglove frame transforms)."""
        q = np.asarray(q_rad, dtype=float)
        _check_shape("q_rad", q)
        q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
        u = np.stack([-self.sy * np.sin(q1), self.sy * np.cos(q1), np.zeros_like(q1)], axis=-1)
        z = np.array([0.0, 0.0, 1.0])
        hip = np.broadcast_to(self.hips_m, u.shape)
        j2 = hip + self.coxa_m * u
        j3 = j2 + self.thigh_m * (np.cos(q2)[..., None] * u + np.sin(q2)[..., None] * z)
        sole = j3 + self.shank_m * (np.cos(q2 + q3)[..., None] * u + np.sin(q2 + q3)[..., None] * z)
        return np.stack([hip, j2, j3, sole], axis=-2)

    # ----------------------------------------------------------------- inverse

    def ik(self, feet_m: np.ndarray) -> IKResult:
        """Joint angles placing each sole at feet_m (..., 4, 3), body frame.

        Never raises for unreachable or over-limit targets: see :class:`IKResult`.
        Raises ValueError for a wrong shape or non-finite input.
        """
        p = np.asarray(feet_m, dtype=float)
        _check_shape("feet_m", p)
        if p.shape == (4, 3):
            return self._ik_legs(p.tolist())
        if not np.all(np.isfinite(p)):
            raise ValueError("feet_m must be finite")
        return self._ik_array(p)

    def _ik_legs(self, rows: list[list[float]]) -> IKResult:
        l1, l2, c = self.thigh_m, self.shank_m, self.coxa_m
        q_out, unreach, limited, err = [], [], [], []
        for i in range(4):
            hx, hy, sy = self._legs[i]
            x, y, z = rows[i]
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                raise ValueError(f"feet_m must be finite (leg {LEGS[i]}: {rows[i]})")
            dx, dy = x - hx, y - hy
            r = math.hypot(dx, dy)
            q1 = math.atan2(-sy * dx, sy * dy) if r > _AXIS_EPS_M else 0.0
            rho = r - c
            c3 = (rho * rho + z * z - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
            bad = c3 > 1.0 or c3 < -1.0
            c3 = 1.0 if c3 > 1.0 else (-1.0 if c3 < -1.0 else c3)
            q3 = -math.acos(c3)
            q2 = math.atan2(z, rho) - math.atan2(l2 * math.sin(q3), l1 + l2 * c3)
            q = [q1, _wrap(q2), q3]
            lim = [False, False, False]
            for k in range(3):
                lo, hi = self._lim[i][k]
                if q[k] < lo:
                    q[k], lim[k] = lo, q[k] < lo - _LIMIT_TOL_RAD
                elif q[k] > hi:
                    q[k], lim[k] = hi, q[k] > hi + _LIMIT_TOL_RAD
            e = 0.0
            if bad or lim[0] or lim[1] or lim[2]:
                fx, fy, fz = self._fk_leg(i, *q)
                e = math.sqrt((fx - x) ** 2 + (fy - y) ** 2 + (fz - z) ** 2)
            q_out.append(q)
            unreach.append(bad)
            limited.append(lim)
            err.append(e)
        return IKResult(
            q_rad=np.array(q_out),
            unreachable=np.array(unreach),
            limited=np.array(limited),
            error_m=np.array(err),
        )

    def _ik_array(self, p: np.ndarray) -> IKResult:
        l1, l2, c = self.thigh_m, self.shank_m, self.coxa_m
        dx = p[..., 0] - self.hips_m[:, 0]
        dy = p[..., 1] - self.hips_m[:, 1]
        z = p[..., 2]
        r = np.hypot(dx, dy)
        q1 = np.where(r > _AXIS_EPS_M, np.arctan2(-self.sy * dx, self.sy * dy), 0.0)
        rho = r - c
        c3 = (rho * rho + z * z - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        unreachable = (c3 > 1.0) | (c3 < -1.0)
        c3 = np.clip(c3, -1.0, 1.0)
        q3 = -np.arccos(c3)
        q2 = _wrap(np.arctan2(z, rho) - np.arctan2(l2 * np.sin(q3), l1 + l2 * c3))
        q = np.stack([q1, q2, q3], axis=-1)
        qc = np.clip(q, self.lower_rad, self.upper_rad)
        limited = np.abs(qc - q) > _LIMIT_TOL_RAD
        err = np.linalg.norm(self._fk_array(qc) - p, axis=-1)
        err = np.where(unreachable | limited.any(axis=-1), err, 0.0)
        return IKResult(q_rad=qc, unreachable=unreachable, limited=limited, error_m=err)

    # ----------------------------------------------------------------- limits

    def within_limits(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 3) bool: the joint angle lies in [lower_rad, upper_rad]."""
        q = np.asarray(q_rad, dtype=float)
        _check_shape("q_rad", q)
        return (q >= self.lower_rad) & (q <= self.upper_rad)

    def clamp(self, q_rad: np.ndarray) -> np.ndarray:
        """q_rad clamped into the joint limits."""
        q = np.asarray(q_rad, dtype=float)
        _check_shape("q_rad", q)
        return np.clip(q, self.lower_rad, self.upper_rad)

    # ----------------------------------------------------------------- differential
    #
    # In the orthonormal basis (w, u, z) of a leg, w = du/dq1 (horizontal, perpendicular to
    # the leg plane), the Jacobian is block diagonal:
    #     [[R, 0, 0], [0, a, c], [0, b, e]]
    # with R the radial extension of the sole from the j1 axis, (a, b) = d(u, z)/dq2 and
    # (c, e) = d(u, z)/dq3; a e - c b = l1 l2 sin(q3). The scalar fast paths use that form.

    def _blocks(self, q1: float, q2: float, q3: float):
        l1, l2 = self.thigh_m, self.shank_m
        s2, c2 = math.sin(q2), math.cos(q2)
        s23, c23 = math.sin(q2 + q3), math.cos(q2 + q3)
        radial = self.coxa_m + l1 * c2 + l2 * c23
        return radial, -(l1 * s2 + l2 * s23), l1 * c2 + l2 * c23, -l2 * s23, l2 * c23

    def jacobian(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 4, 3, 3) leg Jacobians d(foot)/d(q): J[..., leg, axis, joint]."""
        q = np.asarray(q_rad, dtype=float)
        _check_shape("q_rad", q)
        if q.shape == (4, 3):
            out = []
            for i, (q1, q2, q3) in enumerate(q.tolist()):
                sy = self._legs[i][2]
                radial, a, b, c, e = self._blocks(q1, q2, q3)
                s1, c1 = math.sin(q1), math.cos(q1)
                ux, uy, wx, wy = -sy * s1, sy * c1, -sy * c1, -sy * s1
                out.append(
                    ((radial * wx, a * ux, c * ux), (radial * wy, a * uy, c * uy), (0.0, b, e))
                )
            return np.array(out)
        q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
        l1, l2 = self.thigh_m, self.shank_m
        s1, c1 = np.sin(q1), np.cos(q1)
        s2, c2 = np.sin(q2), np.cos(q2)
        s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
        radial = self.coxa_m + l1 * c2 + l2 * c23
        ux, uy = -self.sy * s1, self.sy * c1  # u(q1)
        wx, wy = -self.sy * c1, -self.sy * s1  # du/dq1
        a, b = -(l1 * s2 + l2 * s23), l1 * c2 + l2 * c23  # d/dq2 = a u + b z
        c, e = -l2 * s23, l2 * c23  # d/dq3 = c u + e z
        zero = np.zeros_like(q1)
        return np.stack(
            [
                np.stack([radial * wx, a * ux, c * ux], axis=-1),
                np.stack([radial * wy, a * uy, c * uy], axis=-1),
                np.stack([zero, b, e], axis=-1),
            ],
            axis=-2,
        )

    def joint_velocities(
        self, q_rad: np.ndarray, foot_velocity_mps: np.ndarray, damping_m: float = 1e-3
    ) -> np.ndarray:
        """Joint rates (rad/s, (..., 4, 3)) giving the body-frame foot velocities
        (m/s, (..., 4, 3)) at q_rad.

        Damped least squares, qd = J^T (J J^T + damping^2 I)^-1 v: equal to J^-1 v up to a
        relative bias of about (damping / sigma)^2 away from singularities (sigma: the
        smallest singular value of J, ~0.1 m at the nominal stance, so ~1e-4 at the
        default), and bounded by |v| / (2 damping) near them (stretched knee, sole on the
        yaw axis). damping_m must be > 0.
        """
        if not damping_m > 0.0:
            raise ValueError(f"damping_m must be > 0, got {damping_m}")
        q = np.asarray(q_rad, dtype=float)
        v = np.asarray(foot_velocity_mps, dtype=float)
        _check_shape("q_rad", q)
        _check_shape("foot_velocity_mps", v)
        lam2 = damping_m * damping_m
        if q.shape == (4, 3) and v.shape == (4, 3):
            out = []
            for i, ((q1, q2, q3), (vx, vy, vz)) in enumerate(
                zip(q.tolist(), v.tolist(), strict=True)
            ):
                sy = self._legs[i][2]
                radial, a, b, c, e = self._blocks(q1, q2, q3)
                s1, c1 = math.sin(q1), math.cos(q1)
                vw = -sy * (c1 * vx + s1 * vy)  # v . w
                vu = sy * (-s1 * vx + c1 * vy)  # v . u
                # 2x2 block M = [[a, c], [b, e]]: qd = M^T (M M^T + lam2 I)^-1 (vu, vz)
                g11, g12, g22 = a * a + c * c + lam2, a * b + c * e, b * b + e * e + lam2
                det = g11 * g22 - g12 * g12
                y1 = (g22 * vu - g12 * vz) / det
                y2 = (g11 * vz - g12 * vu) / det
                out.append(
                    (radial * vw / (radial * radial + lam2), a * y1 + b * y2, c * y1 + e * y2)
                )
            return np.array(out)
        jac = self.jacobian(q)
        jjt = jac @ np.swapaxes(jac, -1, -2) + lam2 * np.eye(3)
        rhs = np.broadcast_to(v, jjt.shape[:-1])[..., None]
        return (np.swapaxes(jac, -1, -2) @ np.linalg.solve(jjt, rhs))[..., 0]

    def joint_torques(self, q_rad: np.ndarray, foot_force_n: np.ndarray) -> np.ndarray:
        """Joint torques (N m, (..., 4, 3)) that balance body-frame forces (N) exerted BY
        each sole on the environment: tau = J^T f (statics; the legs' own gravity is
        ignored). For the force the ground exerts on the foot, pass -f."""
        q = np.asarray(q_rad, dtype=float)
        f = np.asarray(foot_force_n, dtype=float)
        _check_shape("q_rad", q)
        _check_shape("foot_force_n", f)
        if q.shape == (4, 3) and f.shape == (4, 3):
            out = []
            for i, ((q1, q2, q3), (fx, fy, fz)) in enumerate(
                zip(q.tolist(), f.tolist(), strict=True)
            ):
                sy = self._legs[i][2]
                radial, a, b, c, e = self._blocks(q1, q2, q3)
                s1, c1 = math.sin(q1), math.cos(q1)
                fw = -sy * (c1 * fx + s1 * fy)
                fu = sy * (-s1 * fx + c1 * fy)
                out.append((radial * fw, a * fu + b * fz, c * fu + e * fz))
            return np.array(out)
        jac = self.jacobian(q)
        f = np.broadcast_to(f, jac.shape[:-1])
        return (np.swapaxes(jac, -1, -2) @ f[..., None])[..., 0]


def _check_shape(name: str, a: np.ndarray) -> None:
    if a.ndim < 2 or a.shape[-2:] != (4, 3):
        raise ValueError(f"{name} must have shape (..., 4, 3) (legs {LEGS}), got {a.shape}")


def _wrap(angle):
    """Angle wrapped into [-pi, pi) (atan2 differences can leave that range)."""
    if isinstance(angle, float):
        return (angle + math.pi) % (2.0 * math.pi) - math.pi
    return np.mod(angle + np.pi, 2.0 * np.pi) - np.pi
