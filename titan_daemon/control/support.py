"""Geometry of the support diagonal (Sec. 2 of the paper, Eq. 2).

The line through the two support feet is written as the paper does,

    cos(theta) x + sin(theta) y = d,

with theta the angle between the line and the LATERAL (y) axis: the line runs along
(-sin theta, cos theta), the y axis turned by theta counter-clockwise. theta is
normalised to (-pi/2, pi/2], so the unit normal (cos theta, sin theta) points forward
(+x) and d is the signed distance of the line from the origin along that normal.

With the nominal stance of config.py the fr-rl diagonal has theta = +atan(foot_x/foot_y)
(about +30 deg, ``RobotConfig.support_diagonal_deg``) and the fl-rr diagonal -theta; this
matches control/sway.py, whose phase k uses (-1)^k theta: phase 0 is supported by fr+rl.

The signed distance of a point (the ZMP) from the line, cos(theta) x + sin(theta) y - d,
is positive ahead of the line (on the side the normal points to).

phi1, the paper's inclination of the support legs' plane about the diagonal, is defined
here once (:func:`phi1_of_axis`) for the attitude feedback, the daemon's telemetry and the
scenarios' metrics alike: the angle of the body's z axis towards the normal n, seen along
the diagonal direction e = (-sin theta, cos theta, 0), i.e. a right-handed rotation about
e.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from titan_daemon.config import LEGS

__all__ = [
    "diagonal_line",
    "line_distance",
    "phi1_of_axis",
    "phi1_rate",
    "polygon_margin",
    "rotation_rpy",
    "support_line",
    "tilt_about_diagonal",
]


def support_line(a_xy: Sequence[float], b_xy: Sequence[float]) -> tuple[float, float]:
    """(theta rad, d m) of the line through the ground points a and b ((x, y), extra
    coordinates such as z are ignored). Raises ValueError if a and b coincide."""
    ax, ay = float(a_xy[0]), float(a_xy[1])
    bx, by = float(b_xy[0]), float(b_xy[1])
    dx, dy = bx - ax, by - ay
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise ValueError("support points must be finite")
    if math.hypot(dx, dy) < 1e-12:
        raise ValueError(f"support points coincide: ({ax}, {ay}) and ({bx}, {by})")
    # Direction (dx, dy) = +-(-sin theta, cos theta): theta = atan2(-dx, dy), then folded
    # into (-pi/2, pi/2] (the opposite direction describes the same line).
    theta = math.atan2(-dx, dy)
    if theta > math.pi / 2:
        theta -= math.pi
    elif theta <= -math.pi / 2:
        theta += math.pi
    if theta < -math.pi / 2 + 1e-12:  # a line along x: +-pi/2 are the same line; keep pi/2
        theta = math.pi / 2
    d = math.cos(theta) * ax + math.sin(theta) * ay
    return theta, d


def line_distance(point_xy, theta: float, d: float):
    """Signed distance (m) of point(s) (..., >= 2) from cos(theta) x + sin(theta) y = d;
    positive ahead of the line. A float for one point, an array for several."""
    p = np.asarray(point_xy, dtype=float)
    out = math.cos(theta) * p[..., 0] + math.sin(theta) * p[..., 1] - d
    return float(out) if out.ndim == 0 else out


def diagonal_line(feet, diagonal: tuple[str, str]) -> tuple[float, float]:
    """(theta, d) of the diagonal through two feet of ``feet`` ((4, >= 2) positions in
    ``LEGS`` order), e.g. ``diagonal_line(feet, ("fr", "rl"))``."""
    f = np.asarray(feet, dtype=float)
    if f.ndim != 2 or f.shape[0] != 4 or f.shape[1] < 2:
        raise ValueError(f"feet must have shape (4, >= 2) in leg order {LEGS}, got {f.shape}")
    try:
        i, j = (LEGS.index(leg) for leg in diagonal)
    except ValueError:
        raise ValueError(f"diagonal legs must be two of {LEGS}, got {diagonal!r}") from None
    return support_line(f[i], f[j])


def phi1_of_axis(z_axis: Sequence[float], theta: float) -> float:
    """phi1 [rad] of a body whose z axis is ``z_axis`` (unit, world or plan axes) about a
    diagonal of angle theta: atan2(n . z, z_z), the projection of the axis onto the plane
    perpendicular to the diagonal (module doc). Exact for any tilt."""
    zx, zy, zz = (float(v) for v in z_axis)
    return math.atan2(math.cos(theta) * zx + math.sin(theta) * zy, zz)


def tilt_about_diagonal(roll_rad: float, pitch_rad: float, theta_rad: float) -> float:
    """phi1 [rad] from z-y-x Euler angles (:func:`phi1_of_axis`), the yaw taken as the
    plan frame's (the controller keeps no heading). First order: cos(theta) pitch -
    sin(theta) roll."""
    cr = math.cos(roll_rad)
    z = (cr * math.sin(pitch_rad), -math.sin(roll_rad), cr * math.cos(pitch_rad))
    return phi1_of_axis(z, theta_rad)


def phi1_rate(roll_rate_radps: float, pitch_rate_radps: float, theta_rad: float) -> float:
    """phi1's rate [rad/s] from the gyro rates: their projection on the diagonal
    direction e = (-sin theta, cos theta)."""
    return -math.sin(theta_rad) * roll_rate_radps + math.cos(theta_rad) * pitch_rate_radps


def polygon_margin(point_xy: Sequence[float], vertices_xy: Sequence[Sequence[float]]) -> float:
    """Signed distance (m) of a point from the nearest edge of the convex polygon of the
    vertices (k >= 3 soles, xy, in any order), positive inside: the stability margin of a
    centre of pressure or a ZMP in three- or four-leg support."""
    v = np.asarray(vertices_xy, dtype=float)
    p = np.asarray(point_xy, dtype=float)
    c = v.mean(axis=0)
    poly = v[np.argsort(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]))]  # counter-clockwise
    out = math.inf
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = b - a
        n = math.hypot(*e)
        if n < 1e-12:
            continue
        out = min(out, float((-e[1] * (p[0] - a[0]) + e[0] * (p[1] - a[1])) / n))
    return out


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): body frame -> world frame."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
