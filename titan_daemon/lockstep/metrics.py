"""The figures of a lockstep run (the scenarios' JSON keys), all from the plant's truth
(``SimRobot.truth()``), never from what the controller believes:

* ``distance_m``, ``mean_speed_mps``: forward (x) travel of the true centre of mass during
  the walk mode (from the first to the last support phase), and that over its duration;
  ``distance_commanded_m`` = commanded speed x that duration, ``distance_ratio`` their
  quotient (the centre of mass, not the body centre: the plan moves it by exactly a stroke
  per half cycle, while the body's offset from it differs between the stand's leg
  configuration at the walk's start and the walk's); ``lateral_drift_m`` and
  ``yaw_drift_deg`` the body's y and heading change over the walk.
* ``phi1_rms_deg``, ``phi1_max_deg``: the paper's phi1, the inclination of the true body
  about the TRUE carrying diagonal (the line through the soles of the plan's carrying
  pair as the plant has them), over every walk sample that has one (two- and three-leg
  support); ``phi1_two_leg_*`` the same in two-leg support only; ``tilt_max_deg`` the
  body's tilt from level (the angle of its z axis) over the whole run.
* ``zmp_to_diagonal_rms_m``, ``zmp_to_diagonal_max_m``: distance of the point-mass ZMP of
  the true centre of mass from that diagonal in two-leg support. The CoM acceleration is
  the second derivative of a Savitzky-Golay fit (cubic, ``ZMP_SMOOTH_S`` window) of the
  sampled CoM trajectory within each two-leg phase (never across a support switch, where
  the ZMP jumps to the other diagonal), so it is not the noise of a one-tick finite
  difference; what it leaves out is the legs' centroidal angular momentum (a few
  millimetres). The soles are 0.052 m pads: a ZMP within 0.026 m of the diagonal is on
  them.
* ``cop_to_diagonal_rms_m``, ``cop_to_diagonal_max_m``: the same for the measured centre
  of pressure (the soles' contact forces, force-weighted sole points);
  ``support_margin_min_m``: the smallest distance of the centre of pressure inside the
  polygon of the soles in contact, over the walk samples with three or four of them
  (negative: outside).
* ``swing_contacts``: times a foot touched the ground while the plan had it more than
  ``SWING_CLEARANCE_M`` above it (a stubbed or dragged swing; touch-down itself is not
  counted); ``swing_strikes`` those of them in mid-swing (swing progress within
  ``STRIKE_PROGRESS`` of the swing's ends excluded): a sole that hits the ground on its way,
  not one that leaves late or meets unknown ground early at the ends of its swing (over an
  unknown step the stepping sole lands the step's height above its plan, a swing contact
  for any controller that does not know the step).
* ``fell`` (with ``fell_reason``): the body below half its standing height, tilted beyond
  ``control.tilt_limit_deg`` (the daemon's own safety limit), or resting on a swing leg
  (a planned swing sole on the ground for ``RESTING_S`` or longer while the body is tilted
  beyond ``RESTING_TILT_DEG``; a sole that met unknown ground early under a level body
  counts as a swing contact only).
* ``saturation_fraction``: the fraction of commanded ticks with some joint's actuator
  torque at its peak (``actuator.peak_torque_nm``, within 1 %); ``torque_ratio_max``:
  per joint the largest |torque| / peak torque.
* ``energy_j``: positive mechanical work of all joints; ``specific_resistance`` Eq. 32:
  energy / (weight * distance).

The figures cover the run from the stand-up on (the commanded states); phi1 is
control/support.py's, applied to the true body pose and the true soles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from titan_daemon.config import LEGS
from titan_daemon.control.gravity import G
from titan_daemon.control.support import (
    line_distance,
    phi1_of_axis,
    polygon_margin,
    support_line,
)

__all__ = [
    "RESTING_S",
    "RESTING_TILT_DEG",
    "STRIKE_PROGRESS",
    "SWING_CLEARANCE_M",
    "ZMP_SMOOTH_S",
    "Metrics",
    "phi1_of_truth",
    "savgol_second_derivative",
]

# A swinging sole planned this high must not touch the ground; the CoM's acceleration
# for the ZMP is smoothed over this window.
SWING_CLEARANCE_M = 0.01
STRIKE_PROGRESS = 0.2
ZMP_SMOOTH_S = 0.05
# A planned swing sole on the ground this long, with the body tilted beyond
# RESTING_TILT_DEG, carries the robot (it fell onto it; a sole that met unknown ground
# early and holds a level body did not); a
# torque this close to the peak is saturated; a sole with less vertical force than this
# is not in contact for the centre of pressure.
RESTING_S = 0.2
RESTING_TILT_DEG = 5.0
SATURATED = 0.99
CONTACT_N = 1.0


def phi1_of_truth(truth: Any, support: Any) -> tuple[float, float, float]:
    """The paper's phi1 [rad] of the plant's true body about the TRUE support diagonal
    through the soles of the two ``support`` legs (control/support.py's definition, the
    one the feedback and the telemetry use), with that diagonal's (theta, d)."""
    i, j = (LEGS.index(leg) for leg in support)
    feet = truth.foot_pos_m
    theta, d = support_line(feet[i], feet[j])
    w, qx, qy, qz = (float(v) for v in truth.body_quat)
    z_axis = (2.0 * (qx * qz + w * qy), 2.0 * (qy * qz - w * qx), 1.0 - 2.0 * (qx * qx + qy * qy))
    return phi1_of_axis(z_axis, theta), theta, d


def savgol_second_derivative(x: np.ndarray, window: int, delta_s: float) -> np.ndarray:
    """d2x/dt2 of samples ``x`` (n, ...) spaced ``delta_s`` apart, by a Savitzky-Golay fit:
    a cubic least-squares fit over each centred window of ``window`` (odd) samples; the
    first and last window//2 samples take the derivative of the fit to the first and last
    window (scipy.signal.savgol_filter(x, window, 3, deriv=2, mode="interp"); scipy.signal
    takes 0.6 s to import, a tenth of a short scenario)."""
    n, half = len(x), window // 2
    if window % 2 == 0 or window < 5 or n < window:
        raise ValueError(f"window {window} must be odd, >= 5 and <= the {n} samples")
    s = np.arange(-half, half + 1, dtype=float)
    vander = np.vander(s, 4, increasing=True)  # columns 1, s, s^2, s^3
    pinv = np.linalg.pinv(vander)  # rows: the fit's coefficients from the window's samples
    x = np.asarray(x, dtype=float)
    flat = x.reshape(n, -1)
    out = np.empty_like(flat)
    # interior: the second derivative at the centre is 2 * c2 of the centred fit
    windows = np.lib.stride_tricks.sliding_window_view(flat, window, axis=0)  # (n-w+1, k, w)
    out[half : n - half] = 2.0 * windows @ pinv[2]
    # edges: the fit to the first / last window, its second derivative 2 c2 + 6 c3 s
    for rows, sel in (
        (slice(0, window), slice(0, half)),
        (slice(n - window, n), slice(n - half, n)),
    ):
        c = pinv @ flat[rows]  # (4, k)
        pos = s[:half] if sel.start == 0 else s[half + 1 :]
        out[sel] = 2.0 * c[2] + 6.0 * c[3] * pos[:, None]
    return (out / delta_s**2).reshape(x.shape)


@dataclass
class Metrics:
    """Accumulates the figures of one run from the plant's truth (see module doc).
    ``peak_torque_nm`` and ``joint_names``: per joint in config order
    (:meth:`for_config`)."""

    mass_kg: float
    height_m: float
    speed_mps: float = 0.0  # commanded, for distance_commanded_m
    tilt_limit_rad: float = math.radians(45.0)
    peak_torque_nm: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    t_walk0: float | None = None
    x_walk0: float = 0.0
    y_walk0: float = 0.0
    yaw_walk0: float = 0.0
    t_walk1: float | None = None
    x_walk1: float = 0.0
    y_walk1: float = 0.0
    yaw_walk1: float = 0.0
    phi1: list[float] = field(default_factory=list)
    phi1_two_leg: list[float] = field(default_factory=list)
    tilt_max_rad: float = 0.0
    swing_contacts: int = 0
    swing_strikes: int = 0
    energy_j: float = 0.0
    fell: bool = False
    fell_reason: str | None = None
    dt_s: float = 0.0
    com: list[tuple[float, float, float]] = field(default_factory=list)
    # (sample index into com, support phase, theta, d of the true support diagonal) in
    # two-leg support
    diagonals: list[tuple[int, Any, float, float]] = field(default_factory=list)
    cop_distance: list[float] = field(default_factory=list)
    support_margin_min_m: float | None = None
    stubbed: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))
    resting_s: np.ndarray = field(default_factory=lambda: np.zeros(4))
    ticks: int = 0
    saturated_ticks: int = 0
    torque_ratio_max: np.ndarray | None = None

    @classmethod
    def for_config(cls, cfg: Any) -> Metrics:
        """The metrics of a run of ``cfg``: its masses, speed, tilt limit, actuators."""
        return cls(
            cfg.robot.total_mass_kg,
            cfg.robot.body_height_m,
            cfg.gait.speed_mps,
            tilt_limit_rad=math.radians(cfg.control.tilt_limit_deg),
            peak_torque_nm=np.array([cfg.joint_ranges(j).peak_torque_nm for j in cfg.joints]),
            joint_names=tuple(j.name for j in cfg.joints),
        )

    def _fall(self, reason: str) -> None:
        if not self.fell:
            self.fell, self.fell_reason = True, reason

    def update(self, truth: Any, plan: Any, dt: float, t: float) -> None:
        """One tick: the plant's truth after it and the plan it was commanded with (None
        outside the commanded states)."""
        self.dt_s = dt
        self.energy_j += float(np.maximum(truth.tau_nm * truth.qd_radps, 0.0).sum()) * dt
        roll, pitch, yaw = (float(v) for v in truth.body_rpy_rad)
        _, qx, qy, _ = (float(v) for v in truth.body_quat)
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
        self.tilt_max_rad = max(self.tilt_max_rad, tilt)
        if truth.body_pos_m[2] < 0.5 * self.height_m:
            self._fall(f"body at {truth.body_pos_m[2]:.3f} m, below half its height")
        elif max(abs(roll), abs(pitch)) > self.tilt_limit_rad:
            self._fall(
                f"tilt roll {math.degrees(roll):.1f} deg pitch {math.degrees(pitch):.1f} deg "
                f"beyond the limit {math.degrees(self.tilt_limit_rad):.0f} deg"
            )
        self.com.append(tuple(float(v) for v in truth.com_pos_m))
        if self.peak_torque_nm is not None and plan is not None:
            ratio = np.abs(truth.tau_nm) / self.peak_torque_nm
            self.ticks += 1
            self.saturated_ticks += bool(np.any(ratio >= SATURATED))
            self.torque_ratio_max = (
                ratio if self.torque_ratio_max is None else np.maximum(self.torque_ratio_max, ratio)
            )
        if plan is None or plan.mode != "walk":
            return
        x, y = float(truth.com_pos_m[0]), float(truth.body_pos_m[1])
        if self.t_walk0 is None:
            self.t_walk0, self.x_walk0, self.y_walk0, self.yaw_walk0 = t, x, y, yaw
        self.t_walk1, self.x_walk1, self.y_walk1, self.yaw_walk1 = t, x, y, yaw
        contact = np.asarray(truth.foot_contact, dtype=bool)
        swinging = np.array([plan.swing[i] is not None for i in range(4)])
        high = swinging & np.array([plan.swing_height_m[i] > SWING_CLEARANCE_M for i in range(4)])
        stubbed = contact & high
        new = stubbed & ~self.stubbed
        self.swing_contacts += int(np.count_nonzero(new))
        for i in np.flatnonzero(new):
            s = plan.swing[i]
            if s is not None and STRIKE_PROGRESS <= s <= 1.0 - STRIKE_PROGRESS:
                self.swing_strikes += 1
        self.stubbed = stubbed
        self.resting_s = np.where(contact & high, self.resting_s + dt, 0.0)
        if np.any(self.resting_s >= RESTING_S) and tilt > math.radians(RESTING_TILT_DEG):
            leg = LEGS[int(np.argmax(self.resting_s))]
            self._fall(
                f"resting on the swing leg {leg} for {RESTING_S} s, tilted "
                f"{math.degrees(tilt):.1f} deg"
            )
        cop = self._cop(truth)
        if plan.support_diagonal is not None:
            phi1, theta, d = phi1_of_truth(truth, plan.support_diagonal[2])
            self.phi1.append(phi1)
            if sum(plan.support) == 2:
                self.phi1_two_leg.append(phi1)
                phase = (plan.gait.cycle, plan.gait.half) if plan.gait is not None else None
                self.diagonals.append((len(self.com) - 1, phase, theta, d))
                if cop is not None:
                    self.cop_distance.append(abs(line_distance(cop[0], theta, d)))
        if cop is not None and cop[1].shape[0] >= 3:
            m = polygon_margin(cop[0], cop[1])
            if self.support_margin_min_m is None or m < self.support_margin_min_m:
                self.support_margin_min_m = m

    @staticmethod
    def _cop(truth: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """(centre of pressure (2,), the xy of the soles in contact) from the soles' contact
        forces; None when the truth has no forces or nothing touches."""
        f = getattr(truth, "foot_force_n", None)
        if f is None or not np.all(np.isfinite(f)):
            return None
        f = np.asarray(f, dtype=float)
        fz = f[:, 2]
        on = fz > CONTACT_N
        if not np.any(on):
            return None
        pts = np.asarray(truth.foot_pos_m, dtype=float)[:, :2]
        cop = (pts[on] * fz[on, None]).sum(axis=0) / fz[on].sum()
        return cop, pts[on]

    def zmp_distances(self) -> np.ndarray:
        """|distance| (m) of the smoothed point-mass ZMP from the true support diagonal at
        each two-leg sample (module doc). The fit runs over each two-leg phase on its own:
        at a support switch the ZMP jumps to the other diagonal and the CoM acceleration
        jumps with it, which a window across the switch would smear."""
        com = np.asarray(self.com)
        window = max(5, 2 * round(ZMP_SMOOTH_S / self.dt_s / 2) + 1) if self.dt_s else 0
        out = []
        k = 0
        while k < len(self.diagonals):
            end = k + 1  # a phase: consecutive samples on the same diagonal
            while (
                end < len(self.diagonals)
                and self.diagonals[end][0] == self.diagonals[end - 1][0] + 1
                and self.diagonals[end][1] == self.diagonals[k][1]
            ):
                end += 1
            run = self.diagonals[k:end]
            k = end
            if window == 0 or len(run) < window:
                continue
            c = com[run[0][0] : run[-1][0] + 1]
            a = savgol_second_derivative(c, window, self.dt_s)
            lever = c[:, 2] / (G + a[:, 2])
            zmp = c[:, :2] - lever[:, None] * a[:, :2]
            for z, (_, _, theta, d) in zip(zmp.tolist(), run, strict=True):
                out.append(abs(line_distance(z, theta, d)))
        return np.asarray(out)

    def result(self) -> dict[str, Any]:
        def deg(values: list[float]) -> np.ndarray:
            return np.degrees(np.asarray(values)) if values else np.zeros(1)

        phi, phi2 = deg(self.phi1), deg(self.phi1_two_leg)
        dist = self.x_walk1 - self.x_walk0
        walk_t = (self.t_walk1 or 0.0) - (self.t_walk0 or 0.0)
        z = self.zmp_distances()
        z = z if z.size else np.zeros(1)
        cop = np.asarray(self.cop_distance) if self.cop_distance else None
        commanded = self.speed_mps * walk_t
        ratios = self.torque_ratio_max
        return {
            "distance_m": dist,
            "distance_commanded_m": commanded,
            "distance_ratio": dist / commanded if commanded > 0 else None,
            "mean_speed_mps": dist / walk_t if walk_t > 0 else 0.0,
            "lateral_drift_m": self.y_walk1 - self.y_walk0,
            "yaw_drift_deg": math.degrees(
                math.remainder(self.yaw_walk1 - self.yaw_walk0, 2 * math.pi)
            ),
            "phi1_rms_deg": float(np.sqrt(np.mean(phi**2))),
            "phi1_max_deg": float(np.max(np.abs(phi))),
            "phi1_two_leg_rms_deg": float(np.sqrt(np.mean(phi2**2))),
            "phi1_two_leg_max_deg": float(np.max(np.abs(phi2))),
            "tilt_max_deg": math.degrees(self.tilt_max_rad),
            "zmp_to_diagonal_rms_m": float(np.sqrt(np.mean(z**2))),
            "zmp_to_diagonal_max_m": float(np.max(z)),
            "cop_to_diagonal_rms_m": None if cop is None else float(np.sqrt(np.mean(cop**2))),
            "cop_to_diagonal_max_m": None if cop is None else float(np.max(cop)),
            "support_margin_min_m": self.support_margin_min_m,
            "swing_contacts": self.swing_contacts,
            "swing_strikes": self.swing_strikes,
            "fell": self.fell,
            "fell_reason": self.fell_reason,
            "saturation_fraction": self.saturated_ticks / self.ticks if self.ticks else 0.0,
            "torque_ratio_max": (
                {}
                if ratios is None
                else {n: round(float(r), 4) for n, r in zip(self.joint_names, ratios, strict=True)}
            ),
            "energy_j": self.energy_j,
            "specific_resistance": (
                self.energy_j / (self.mass_kg * G * dist) if dist > 1e-6 else None
            ),
        }
