"""Sway compensation trajectories of the body (Sec. 2 of Kurazume, Yoneda, Hirose 2002).

The body is a point mass at (x_g, y_g, z_g). During one support phase (one diagonal
pair of legs on the ground, t in [0, T/2], T the walking cycle) its ZMP must stay on
the support diagonal

    cos(theta) x + sin(theta) y = d                                         (Eq. 2)

where theta is the angle between the diagonal and the LATERAL (y) axis, which is why
the formulas carry cot(theta). Three trajectory families are built here:

``lateral`` (Sec. 2.1, conventional)
    x_g = a2x t^2 + a1x t + a0x, the body height is constant (z_g = H) and only the
    lateral motion y_g keeps the ZMP on the line. a2x != 0 is a constant acceleration
    (starting or stopping); a2x = 0 is the regular walk.
``lateral_longitudinal`` (Sec. 2.2)
    x_g gains the exponential terms C1x e^{t/sqrt A} + C2x e^{-t/sqrt A}: the body
    also sways along x, parameterised by the ZMP motion (a2x, a1x).
``3d`` (Sec. 2.3)
    z_g = C1z e^{t/sqrt A} + C2z e^{-t/sqrt A} + A g with z(0) = z(T/2) = H; A becomes a
    free parameter. With vertical motion the point-mass ZMP is
    x_zmp = x - z xdd / (g + zdd); for z of this form zdd = (z - A g)/A, so
    z / (g + zdd) = A exactly and the x and y equations keep the form of Eq. 1 with the
    same A.

Boundary conditions (checked numerically in the tests):

* lateral: ydot(0) = ydot(T/2) = 0 and y(T/2) = -y(0); the three conditions fix C1y,
  C2y and the ZMP offset a0x (Eq. 9, 10, 14). The next phase is the mirror image
  (y -> -y, diagonal angle -theta), so y and ydot are continuous at the switch.
* longitudinal: x(T/2) - x(0) = L/2 and xdot(T/2) - xdot(0) = dv (Eq. 16, 17 are the
  case dv = 0; dv != 0 lets a phase change the body speed, for starting and stopping).
* vertical: z(0) = z(T/2) = H (Eq. 25, 26). zdot changes sign at the switch: the paper's
  cost ignores that impulse; a controller must smooth it.

Derivations and corrections (the paper is an OCR transcription):

* Eq. 11 prints a2y = -2 a2x cot(theta); substituting x_zmp = x - 2 A a2x into the line
  gives a2y = -a2x cot(theta), as Eq. 20 prints. Eq. 13/14 (and 22/23) are right: the
  d / cos(theta) in a0x places the body so that the ZMP crosses the body axis (y = 0) at
  mid-phase, which makes y odd about t = T/4 (for a2x = 0) and rho independent of d.
* Eq. 16, 17 were checked against their boundary conditions and are right as printed
  (with a2x != 0 they keep xdot(T/2) = xdot(0): a2x there shapes the ZMP, not the speed).
* Eq. 28 and 31: the numerator is sqrt(A)(e^{T/sqrt A} - 1) - T e^{T/(2 sqrt A)}.
* T -> infinity at constant V = L/T (the garbled "S_grt A" after Eq. 31): both Eq. 28
  and Eq. 31 tend to V^2 cot^2(theta) / sqrt(A). T -> 0: Eq. 31 ~ V^2 cot^2 T^3 /
  (96 A^2 (1 + cot^2)), Eq. 28 ~ V^2 cot^2 T^3 / (96 A^2).
* rho_z (no closed form printed): with K = H - A g, q = e^{-T/(2 sqrt A)},
  rho_z = K^2 (sqrt(A)(1 - q^2) + q T) / (A^2 (1 + q)^2).

rho (Eq. 27) is the plain integral of |acceleration|^2 over one support phase
[0, T/2], in m^2/s^3.

Numerics: every exponential is written as e^{(t - T/2)/sqrt A} or e^{-t/sqrt A}, both
in (0, 1] on the phase, so nothing overflows for short A or long T; the cancelling
difference sqrt(A)(e^{T/sqrt A} - 1) - T e^{T/(2 sqrt A)} is evaluated as
2 sqrt(A) q (sinh v - v), v = T/(2 sqrt A), with a series for small v.

Units: SI throughout (s, m, rad, m/s, m/s^2, s^2 for A). Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from titan_daemon.control.gravity import G

SwayKind = Literal["lateral", "lateral_longitudinal", "3d"]
KINDS: tuple[str, ...] = ("lateral", "lateral_longitudinal", "3d")

# Relative slack when checking that t lies in the support phase [0, T/2].
_T_SLACK = 1e-9


class SwayCost(NamedTuple):
    """Sum of squared acceleration over one support phase (Eq. 27), m^2/s^3."""

    rho: float
    rho_x: float
    rho_y: float
    rho_z: float


# ---------------------------------------------------------------------------------------
# ZMP model and support diagonal
# ---------------------------------------------------------------------------------------


def zmp_point_mass(pos: np.ndarray, acc: np.ndarray, g: float = G) -> np.ndarray:
    """ZMP (x_zmp, y_zmp) on flat ground of a point mass at ``pos`` with acceleration ``acc``.

    x_zmp = x - z xdd / (g + zdd) (and the same for y); with zdd = 0 this is Eq. 1,
    x_zmp = x - A xdd with A = z/g. ``pos`` and ``acc`` have shape (..., 3) in m and
    m/s^2; returns shape (..., 2) in m.
    """
    pos = np.asarray(pos, dtype=float)
    acc = np.asarray(acc, dtype=float)
    lever = pos[..., 2] / (g + acc[..., 2])
    return pos[..., :2] - lever[..., None] * acc[..., :2]


def support_diagonal_residual(
    x: np.ndarray | float, y: np.ndarray | float, theta: float, d: float
) -> np.ndarray:
    """cos(theta) x + sin(theta) y - d: signed distance (m) of (x, y) from the diagonal."""
    return (
        math.cos(theta) * np.asarray(x, dtype=float)
        + math.sin(theta) * np.asarray(y, dtype=float)
        - d
    )


# ---------------------------------------------------------------------------------------
# Stable helpers
# ---------------------------------------------------------------------------------------


def _sinh_minus_id(v: float) -> float:
    """sinh(v) - v without cancellation for small v (v >= 0)."""
    if v < 0.5:
        v2 = v * v
        # Taylor series; the omitted term is below 1e-15 relative at v = 0.5.
        term = v * v2 / 6.0
        total = term
        k = 3
        while True:
            term *= v2 / ((k + 1) * (k + 2))
            k += 2
            total += term
            if term < 1e-18 * total:
                return total
    return math.sinh(v) - v


def _q_sinh_minus_id(v: float) -> float:
    """e^{-v} (sinh v - v), finite for every v >= 0 (no overflow for large v)."""
    if v < 0.5:
        return math.exp(-v) * _sinh_minus_id(v)
    q = math.exp(-v)
    return 0.5 * (1.0 - q * q) - q * v


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def _check_setting(T: float, H: float, theta: float, g: float) -> None:
    for name, value in (("T", T), ("H", H), ("theta", theta), ("g", g)):
        _check_finite(name, value)
    if T <= 0:
        raise ValueError(f"T (walking cycle, s) must be > 0, got {T!r}")
    if H <= 0:
        raise ValueError(f"H (body height, m) must be > 0, got {H!r}")
    if g <= 0:
        raise ValueError(f"g (gravity, m/s^2) must be > 0, got {g!r}")
    if not 0.0 < theta < math.pi / 2:
        raise ValueError(
            f"theta (diagonal angle from the lateral axis) must be in (0, 90) deg, "
            f"got {math.degrees(theta)!r} deg"
        )


# ---------------------------------------------------------------------------------------
# The trajectory object
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SwayTrajectory:
    """Body (centre of gravity) trajectory of one support phase t in [0, T/2].

    Parameters (SI units):

    kind
        ``"lateral"`` (Sec. 2.1), ``"lateral_longitudinal"`` (Sec. 2.2) or ``"3d"``
        (Sec. 2.3).
    T
        walking cycle, s (one support phase lasts T/2).
    H
        body height at the support switch (t = 0 and T/2), m; constant for the first
        two kinds.
    theta
        angle of the support diagonal from the lateral (y) axis, rad, in (0, pi/2).
    d
        offset of the support diagonal cos(theta) x + sin(theta) y = d, m.
    L
        body stroke per walking cycle, m (the body advances L/2 per phase). For
        ``lateral`` the stroke follows from a1x and a2x and ``L`` only sets the default
        a1x.
    a1x
        ZMP speed along x at t = 0, m/s (for ``lateral`` also the body speed). Default:
        L/T - a2x T/2, the value for which the ZMP advances L/2 in the phase.
    a2x
        half the ZMP's constant acceleration along x, m/s^2 (x_zmp = a2x t^2 + ...). For
        ``lateral`` the body accelerates at 2 a2x (starting, stopping).
    dv
        longitudinal kinds: body speed change over the phase xdot(T/2) - xdot(0), m/s.
        0 (the paper) for a periodic walk.
    A
        ``3d`` only: the vertical-sway parameter, s^2 (default H/g: no vertical sway).
        The other kinds use A = H/g.
    g
        gravity, m/s^2.

    Coordinates: x forward, y left, z up, in the frame of the support diagonal; the
    time origin is the start of the phase. ``state`` and ``zmp`` accept numpy arrays
    of t and are vectorised.
    """

    kind: SwayKind
    T: float
    H: float
    theta: float
    d: float = 0.0
    L: float = 0.0
    a1x: float | None = None
    a2x: float = 0.0
    dv: float = 0.0
    A: float | None = None
    g: float = G

    # Per axis (x, y, z): position = P e^{(t - T/2)/s} + Q e^{-t/s} + c2 t^2 + c1 t + c0,
    # s = sqrt(A). Filled in __post_init__.
    _coef: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        _check_setting(self.T, self.H, self.theta, self.g)
        for name in ("d", "L", "a2x", "dv"):
            _check_finite(name, getattr(self, name))
        T, theta = self.T, self.theta
        if self.a1x is None:
            object.__setattr__(self, "a1x", self.L / T - self.a2x * T / 2.0)
        _check_finite("a1x", self.a1x)
        if self.A is None or self.kind != "3d":
            if self.A is not None and not math.isclose(self.A, self.H / self.g, rel_tol=1e-12):
                raise ValueError(
                    f"A is a free parameter only for kind '3d' (got kind "
                    f"{self.kind!r} with A={self.A!r}; it is H/g there)"
                )
            object.__setattr__(self, "A", self.H / self.g)
        A = _check_finite("A", self.A)
        if A <= 0:
            raise ValueError(f"A (s^2) must be > 0, got {A!r}")
        if self.kind == "lateral" and self.dv != 0.0:
            raise ValueError(
                "dv applies to the longitudinal kinds; for 'lateral' the speed change is 2 a2x T/2"
            )

        s = math.sqrt(A)
        q = math.exp(-T / (2.0 * s))  # e^{-T/(2 sqrt A)}, in (0, 1)
        cot = 1.0 / math.tan(theta)
        a1, a2 = self.a1x, self.a2x
        coef = np.zeros((3, 5))  # columns: P, Q, c2, c1, c0

        # ZMP offset a0x (Eq. 14/23): s T (E + 1/E + 2)/(E - 1/E) = s T (1 + q)/(1 - q).
        a0x = (
            self.d / math.cos(theta)
            + 0.5 * (s * T * (1.0 + q) / (1.0 - q) - T * T / 4.0) * a2
            - T / 4.0 * a1
        )
        # Lateral (Eq. 9, 10 with P = C1 e^{T/(2s)}, Q = C2; Eq. 20 for a2y, 12, 13).
        one_m_q2 = -math.expm1(-T / s)  # 1 - q^2
        coef[1] = (
            s * cot * (a2 * T + a1 * (1.0 - q)) / one_m_q2,
            s * cot * (a2 * T * q - a1 * (1.0 - q)) / one_m_q2,
            -a2 * cot,
            -a1 * cot,
            -a0x * cot + self.d / math.sin(theta),
        )
        # Longitudinal: polynomial part = the ZMP's, plus the sway terms (Eq. 16, 17
        # generalised to xdot(T/2) - xdot(0) = dv).
        coef[0, 2:] = (a2, a1, a0x)
        if self.kind != "lateral":
            one_m_q = -math.expm1(-T / (2.0 * s))
            diff = (self.L / 2.0 - a2 * T * T / 4.0 - a1 * T / 2.0) / one_m_q  # P - Q
            summ = s * (self.dv - a2 * T) / one_m_q  # P + Q
            coef[0, 0] = 0.5 * (summ + diff)
            coef[0, 1] = 0.5 * (summ - diff)
        # Vertical (Eq. 25, 26): C1z = (H - A g)/(1 + E), C2z = E C1z  ->  P = Q.
        coef[2, 4] = A * self.g
        if self.kind == "3d":
            pz = (self.H - A * self.g) / (1.0 + q)
            coef[2, 0] = pz
            coef[2, 1] = pz
        else:
            coef[2, 4] = self.H  # exactly H (A g = H up to rounding)
        coef.setflags(write=False)
        object.__setattr__(self, "_coef", coef)

    # --- derived parameters -----------------------------------------------------------

    @property
    def s(self) -> float:
        """sqrt(A), s: time constant of the exponential terms."""
        return math.sqrt(self.A)

    @property
    def a0x(self) -> float:
        """Constant term of the ZMP's x motion (Eq. 14/23), m."""
        return float(self._coef[0, 4])

    @property
    def coefficients(self) -> dict[str, float]:
        """Paper's coefficients C1, C2 (of e^{+t/sqrt A}, e^{-t/sqrt A}) and a2, a1, a0 per axis."""
        q = math.exp(-self.T / (2.0 * self.s))
        out = {}
        for axis, row in zip("xyz", self._coef, strict=True):
            p, qq, c2, c1, c0 = (float(v) for v in row)
            # C1 = P e^{-T/(2s)} (P multiplies e^{(t - T/2)/s}).
            out.update(
                {
                    f"C1{axis}": p * q,
                    f"C2{axis}": qq,
                    f"a2{axis}": c2,
                    f"a1{axis}": c1,
                    f"a0{axis}": c0,
                }
            )
        return out

    @property
    def periodic(self) -> bool:
        """True when consecutive mirrored phases join with continuous x, y, xdot, ydot."""
        if self.kind == "lateral":
            return self.a2x == 0.0
        return self.dv == 0.0

    # --- evaluation -------------------------------------------------------------------

    def _check_t(self, t: np.ndarray) -> None:
        half = self.T / 2.0
        slack = _T_SLACK * half
        if t.size and (np.min(t) < -slack or np.max(t) > half + slack):
            raise ValueError(f"t must lie in the support phase [0, T/2] = [0, {half}] s")

    def state(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s) and acceleration (m/s^2) of the centre of gravity.

        ``t`` (s, in [0, T/2]) may be a scalar or an array of any shape; each result has
        shape ``t.shape + (3,)`` with the last axis (x, y, z).
        """
        t = np.asarray(t, dtype=float)
        self._check_t(t)
        s = self.s
        e1 = np.exp((t - self.T / 2.0) / s)[..., None]
        e2 = np.exp(-t / s)[..., None]
        tt = t[..., None]
        P, Q, c2, c1, c0 = (self._coef[:, k] for k in range(5))
        pos = P * e1 + Q * e2 + (c2 * tt + c1) * tt + c0
        vel = (P * e1 - Q * e2) / s + 2.0 * c2 * tt + c1
        acc = (P * e1 + Q * e2) / self.A + 2.0 * c2
        return pos, vel, acc

    def zmp(self, t: np.ndarray | float) -> np.ndarray:
        """ZMP (x_zmp, y_zmp) in m at t, shape ``t.shape + (2,)`` (point mass, Eq. 1)."""
        pos, _, acc = self.state(t)
        return zmp_point_mass(pos, acc, self.g)

    def diagonal_residual(self, t: np.ndarray | float) -> np.ndarray:
        """Distance (m) of the ZMP from the support diagonal at t (zero by construction)."""
        z = self.zmp(t)
        return support_diagonal_residual(z[..., 0], z[..., 1], self.theta, self.d)

    # --- chaining phases --------------------------------------------------------------

    @property
    def stroke(self) -> float:
        """x(T/2) - x(0): body advance over one phase, m."""
        pos, _, _ = self.state(np.array([0.0, self.T / 2.0]))
        return float(pos[1, 0] - pos[0, 0])

    def support_diagonal(self, k: int) -> tuple[float, float]:
        """Support diagonal of phase k of the periodic walk as (angle rad, offset m).

        Phase k's line is cos(angle) x + sin(angle) y = offset with angle = (-1)^k theta
        (the diagonals alternate) and offset = d + k * stroke * cos(theta).
        """
        sign = -1.0 if k % 2 else 1.0
        return sign * self.theta, self.d + k * self.stroke * math.cos(self.theta)

    def cycle_state(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State at any t >= 0 of the periodic walk made of mirrored phases.

        Phase k covers [k T/2, (k+1) T/2): it is phase 0 mirrored in y (k odd) and shifted
        by k * stroke along x. Only for ``periodic`` trajectories. Shapes as ``state``.
        """
        if not self.periodic:
            raise ValueError(
                "cycle_state needs a periodic trajectory (a2x = 0 for 'lateral', "
                "dv = 0 otherwise); chain non-periodic phases explicitly"
            )
        t = np.asarray(t, dtype=float)
        if t.size and np.min(t) < 0:
            raise ValueError("t must be >= 0")
        half = self.T / 2.0
        k = np.floor(t / half)
        pos, vel, acc = self.state(np.clip(t - k * half, 0.0, half))
        sign = np.where(k % 2 == 1, -1.0, 1.0)
        mirror = np.stack([np.ones_like(sign), sign, np.ones_like(sign)], axis=-1)
        pos = pos * mirror
        pos[..., 0] += k * self.stroke
        return pos, vel * mirror, acc * mirror

    # --- cost ---------------------------------------------------------------------------

    def cost(self) -> SwayCost:
        """rho and its parts (Eq. 27) in closed form from the coefficients (any a2x, dv)."""
        s, T, A = self.s, self.T, self.A
        v = T / (2.0 * s)
        q = math.exp(-v)
        parts = []
        for P, Q, c2, _, _ in self._coef:
            # acc = p e1 + r e2 + k on [0, T/2]; integrate the square termwise, the
            # e1^2 + e2^2 - 2 e1 e2 combination through the stable q (sinh v - v).
            p, r, k = P / A, Q / A, 2.0 * c2
            sig, dif = p + r, p - r
            # (p e1 + r e2)^2 = (sig^2 (e1 + e2)^2 + dif^2 (e1 - e2)^2) / 4, and
            # int (e1 -+ e2)^2 = s (1 - q^2) -+ q T.
            plus = s * (1.0 - q * q) + q * T
            minus = 2.0 * s * _q_sinh_minus_id(v)  # s (1 - q^2) - q T, no cancellation
            val = (
                0.25 * sig * sig * plus
                + 0.25 * dif * dif * minus
                + 2.0 * k * sig * s * (1.0 - q)
                + k * k * T / 2.0
            )
            parts.append(max(val, 0.0))
        rx, ry, rz = parts
        return SwayCost(rx + ry + rz, rx, ry, rz)


# ---------------------------------------------------------------------------------------
# Closed forms of Sec. 2.4 (regular walk, a2x = 0)
# ---------------------------------------------------------------------------------------


def _regular_terms(T: float, A: float) -> tuple[float, float, float, float]:
    """(s, q, N', P') with N' = s(1 - q^2) - q T and P' = s(1 - q^2) + q T."""
    s = math.sqrt(A)
    v = T / (2.0 * s)
    q = math.exp(-v)
    n = 2.0 * s * _q_sinh_minus_id(v)
    p = s * (1.0 - q * q) + q * T
    return s, q, n, p


def rho_closed_form(
    T: float,
    H: float,
    L: float,
    theta: float,
    a1x: float,
    A: float | None = None,
    g: float = G,
) -> SwayCost:
    """rho of the regular walk (a2x = 0) with ZMP speed a1x and vertical parameter A.

    a1x = L/T gives the conventional trajectory (Eq. 28), a1x from Eq. 30 the optimum
    longitudinal one (Eq. 31); A = None means H/g (no vertical sway). Independent of d.
    With q = e^{-T/(2 sqrt A)}, c = cot(theta):

        rho_y = a1x^2 c^2 N' / (A (1 + q)^2)
        rho_x = (L - T a1x)^2 N' / (16 A^2 (1 - q)^2)
        rho_z = (H - A g)^2 P' / (A^2 (1 + q)^2)

    where N' = sqrt(A)(1 - q^2) - q T (Eq. 28's corrected numerator divided by
    e^{T/sqrt A}) and P' = sqrt(A)(1 - q^2) + q T.
    """
    _check_setting(T, H, theta, g)
    A = H / g if A is None else _check_finite("A", A)
    if A <= 0:
        raise ValueError(f"A (s^2) must be > 0, got {A!r}")
    _, q, n, p = _regular_terms(T, A)
    c = 1.0 / math.tan(theta)
    rho_y = a1x * a1x * c * c * n / (A * (1.0 + q) ** 2)
    rho_x = (L - T * a1x) ** 2 * n / (16.0 * A * A * (-math.expm1(-T / (2 * math.sqrt(A)))) ** 2)
    rho_z = (H - A * g) ** 2 * p / (A * A * (1.0 + q) ** 2)
    return SwayCost(rho_x + rho_y + rho_z, rho_x, rho_y, rho_z)


def rho_eq28(T: float, H: float, L: float, theta: float, g: float = G) -> float:
    """Eq. 28 (numerator corrected): rho of the conventional trajectory, m^2/s^3.

    L^2 (sqrt(A)(e^{T/sqrt A} - 1) - T e^{T/(2 sqrt A)}) cot^2(theta) /
    (A (1 + e^{T/(2 sqrt A)})^2 T^2), A = H/g, written with q = e^{-T/(2 sqrt A)}.
    """
    _check_setting(T, H, theta, g)
    A = H / g
    _, q, n, _ = _regular_terms(T, A)
    c = 1.0 / math.tan(theta)
    return L * L * n * c * c / (A * (1.0 + q) ** 2 * T * T)


def a1x_eq30(
    T: float, H: float, L: float, theta: float, A: float | None = None, g: float = G
) -> float:
    """Eq. 30: the ZMP speed a1x (m/s) minimising rho for the longitudinal sway.

    (1 + E)^2 L T / ((1 + E)^2 T^2 + 16 A (E - 1)^2 cot^2(theta)), E = e^{T/(2 sqrt A)},
    A = H/g unless given (the 3D optimum uses it at its own A).
    """
    _check_setting(T, H, theta, g)
    A = H / g if A is None else A
    q = math.exp(-T / (2.0 * math.sqrt(A)))
    c = 1.0 / math.tan(theta)
    num = (1.0 + q) ** 2 * L * T
    den = (1.0 + q) ** 2 * T * T + 16.0 * A * (1.0 - q) ** 2 * c * c
    return num / den


def rho_eq31(
    T: float, H: float, L: float, theta: float, A: float | None = None, g: float = G
) -> float:
    """Eq. 31 (numerator corrected): minimum rho of the longitudinal sway, m^2/s^3.

    L^2 N cot^2 / (A ((1 + E)^2 T^2 + 16 A (E - 1)^2 cot^2)), N = sqrt(A)(E^2 - 1) - T E,
    E = e^{T/(2 sqrt A)}; A = H/g unless given (then rho_z is not included).
    """
    _check_setting(T, H, theta, g)
    A = H / g if A is None else A
    _, q, n, _ = _regular_terms(T, A)
    c = 1.0 / math.tan(theta)
    den = A * ((1.0 + q) ** 2 * T * T + 16.0 * A * (1.0 - q) ** 2 * c * c)
    return L * L * n * c * c / den


def rho_z_closed_form(T: float, H: float, A: float, g: float = G) -> float:
    """Vertical part of rho for z = C1z e^{t/sqrt A} + C2z e^{-t/sqrt A} + A g, m^2/s^3.

    (H - A g)^2 (sqrt(A)(1 - q^2) + q T) / (A^2 (1 + q)^2), q = e^{-T/(2 sqrt A)}.
    """
    _, q, _, p = _regular_terms(T, A)
    return (H - A * g) ** 2 * p / (A * A * (1.0 + q) ** 2)


def rho_limit_long_cycle(V: float, theta: float, A: float) -> float:
    """lim_{T -> inf} of Eq. 28 and Eq. 31 at constant V = L/T: V^2 cot^2(theta)/sqrt(A)."""
    return V * V / math.tan(theta) ** 2 / math.sqrt(A)


# ---------------------------------------------------------------------------------------
# Numeric integration
# ---------------------------------------------------------------------------------------


def rho_numeric(traj: SwayTrajectory, epsrel: float = 1e-11) -> SwayCost:
    """rho (Eq. 27) by adaptive quadrature (scipy.integrate.quad) of the trajectory's
    accelerations; the reference for the closed forms."""
    from scipy.integrate import quad

    half = traj.T / 2.0
    # The accelerations live in boundary layers of width sqrt(A) at both ends.
    pts = [p for p in (traj.s, half - traj.s) if 0.0 < p < half]
    parts = []
    for axis in range(3):

        def f(t: float, axis: int = axis) -> float:
            return float(traj.state(t)[2][axis]) ** 2

        val, _ = quad(f, 0.0, half, epsabs=0.0, epsrel=epsrel, limit=400, points=pts or None)
        parts.append(val)
    rx, ry, rz = parts
    return SwayCost(rx + ry + rz, rx, ry, rz)


# ---------------------------------------------------------------------------------------
# Optimum trajectories (Sec. 2.4)
# ---------------------------------------------------------------------------------------


def optimum_lateral(
    T: float, H: float, L: float, theta: float, d: float = 0.0, g: float = G
) -> SwayTrajectory:
    """The conventional trajectory of the regular walk (no free parameter: a1x = L/T)."""
    return SwayTrajectory(kind="lateral", T=T, H=H, L=L, theta=theta, d=d, a1x=L / T, g=g)


def optimum_lateral_longitudinal(
    T: float, H: float, L: float, theta: float, d: float = 0.0, g: float = G
) -> SwayTrajectory:
    """Lateral + longitudinal sway with the rho-minimising a1x of Eq. 30."""
    return SwayTrajectory(
        kind="lateral_longitudinal",
        T=T,
        H=H,
        L=L,
        theta=theta,
        d=d,
        a1x=a1x_eq30(T, H, L, theta, g=g),
        g=g,
    )


def _rho_3d_of_u(T: float, H: float, L: float, cot: float, g: float, u: np.ndarray) -> np.ndarray:
    """Vectorised Eq. 31(A) + rho_z(A) at A = (H/g) e^u (a1x at its Eq. 30 optimum)."""
    A = H / g * np.exp(u)
    s = np.sqrt(A)
    v = T / (2.0 * s)
    q = np.exp(-v)
    one_m_q2 = -np.expm1(-2.0 * v)
    # q (sinh v - v): series below v = 0.5, closed expression above (as _q_sinh_minus_id).
    v2 = v * v
    series = (
        v
        * v2
        / 6.0
        * (
            1.0
            + v2
            / 20.0
            * (1.0 + v2 / 42.0 * (1.0 + v2 / 72.0 * (1.0 + v2 / 110.0 * (1.0 + v2 / 156.0))))
        )
    )
    qsh = np.where(v < 0.5, q * series, 0.5 * one_m_q2 - q * v)
    n = 2.0 * s * qsh
    rho_xy = (
        L
        * L
        * n
        * cot
        * cot
        / (A * ((1.0 + q) ** 2 * T * T + 16.0 * A * np.expm1(-v) ** 2 * cot * cot))
    )
    rho_z = (H - A * g) ** 2 * (s * one_m_q2 + q * T) / (A * A * (1.0 + q) ** 2)
    return rho_xy + rho_z


_U_SPAN = 8.0  # search A within (H/g) e^{-8} .. (H/g) e^{+8}
_U_STEP = 0.25
_NEWTON_H = 1e-3  # finite-difference step in u = ln(A g / H)


def optimum_3d_parameters(
    T: float, H: float, L: float, theta: float, g: float = G
) -> tuple[float, float]:
    """(a1x m/s, A s^2) minimising rho of the 3D sway (regular walk).

    For fixed A, rho is quadratic in a1x and Eq. 30 is exact, so the 2-parameter problem
    reduces to one dimension: rho(A) = Eq. 31(A) + rho_z(A), minimised in
    u = ln(A g / H). A coarse scan over |u| <= 8 brackets the minimum; Newton's method on
    d rho/du (the paper uses Newton's method), with central differences and bisection as
    the safeguard, refines it to |du| < 1e-10. No scipy: ``paper table1`` stays fast to
    start.

    For sane settings the optimum lies within a few percent of A = H/g (rho_z = 0
    there). For extreme ones (long strokes on a low body) rho keeps falling as A grows:
    the trajectory turns into a hop (zdd -> -g); the search then returns its bound
    A = (H/g) e^8.
    """
    _check_setting(T, H, theta, g)
    cot = 1.0 / math.tan(theta)
    grid = np.arange(-_U_SPAN, _U_SPAN + _U_STEP / 2, _U_STEP)
    k = int(np.argmin(_rho_3d_of_u(T, H, L, cot, g, grid)))
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, grid.size - 1)])
    u = float(grid[k])
    h = _NEWTON_H
    offsets = np.array([-2.0 * h, -h, 0.0, h, 2.0 * h])
    for _ in range(60):
        f_mm, f_m, f_0, f_p, f_pp = _rho_3d_of_u(T, H, L, cot, g, u + offsets)
        # Fourth-order stencils: a second-order d1 would bias u by ~h^2 rho'''/(6 rho'').
        d1 = (f_mm - 8.0 * f_m + 8.0 * f_p - f_pp) / (12.0 * h)
        d2 = (-f_mm + 16.0 * f_m - 30.0 * f_0 + 16.0 * f_p - f_pp) / (12.0 * h * h)
        if d1 > 0.0:
            hi = u
        else:
            lo = u
        new = u - d1 / d2 if d2 > 0.0 else math.nan
        if not lo <= new <= hi:
            new = 0.5 * (lo + hi)
        done = abs(new - u) < 1e-10 or hi - lo < 1e-10
        u = new
        if done:
            break
    u = min(max(u, -_U_SPAN), _U_SPAN)
    A = H / g * math.exp(u)
    return a1x_eq30(T, H, L, theta, A=A, g=g), A


def optimum_3d(
    T: float, H: float, L: float, theta: float, d: float = 0.0, g: float = G
) -> SwayTrajectory:
    """The 3D sway compensation trajectory minimising rho over (a1x, A)."""
    a1x, A = optimum_3d_parameters(T, H, L, theta, g)
    return SwayTrajectory(kind="3d", T=T, H=H, L=L, theta=theta, d=d, a1x=a1x, A=A, g=g)


OPTIMA = {
    "lateral": optimum_lateral,
    "lateral_longitudinal": optimum_lateral_longitudinal,
    "3d": optimum_3d,
}
"""Optimum builder per kind, each (T, H, L, theta, d=0, g=G) -> SwayTrajectory."""
