"""What the trot controller exchanges with its callers: the robot state it reads
(:class:`RobotState`), the joint targets it returns (:class:`JointTargets`), the plan of
one instant (:class:`Plan`, also the ``body`` telemetry) and the hooks it consults
(:class:`Feedback`, :class:`PlanOverride`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from titan_daemon.control.gait import GaitState


@dataclass(frozen=True)
class RobotState:
    """What the controller sees, as the drivers decoded it (model joint angles).

    q_rad, qd_radps, tau_nm: (4, 3) in LEGS x (hip_yaw, hip_pitch, knee) order.
    roll/pitch/yaw of the body (rad) and the two gyro rates (rad/s, body frame);
    ``attitude_valid`` is False when the attitude sensor or a gyro is stale.
    """

    q_rad: np.ndarray
    qd_radps: np.ndarray
    tau_nm: np.ndarray | None = None
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    roll_rate_radps: float = 0.0
    pitch_rate_radps: float = 0.0
    attitude_valid: bool = True


@dataclass(frozen=True)
class JointTargets:
    """Joint commands, each (4, 3) in LEGS x joint order (model angles; the drivers map
    them to motor angles): position, velocity, gains and feed-forward torque."""

    q_rad: np.ndarray
    qd_radps: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff_nm: np.ndarray

    def flat(self) -> tuple[np.ndarray, ...]:
        """(q, qd, kp, kd, tau_ff), each (12,) in config joint order."""
        return tuple(
            a.reshape(12) for a in (self.q_rad, self.qd_radps, self.kp, self.kd, self.tau_ff_nm)
        )


@dataclass(frozen=True)
class Plan:
    """The feedforward plan at one instant (also the telemetry's ``body`` stream).

    mode: "stand", "pre_sway", "walk" or "post_sway". body_*: world (odometry) frame,
    the body centre. zmp_m: the point-mass ZMP (x, y) of the planned centre of mass
    motion (``com_*``; with ``gait.sway_point = body`` the body centre's). support_diagonal:
    (theta, d, legs) of the carrying diagonal pair in the world frame, or None in four- or
    three-leg support outside a sway phase. feet_m: (4, 3) planned soles. swing: per leg the
    swing progress in [0, 1) or None. swing_height_m: planned height of each swinging sole
    above its lift-off/touch-down ground (0 for support legs). com_m, com_mps, com_acc:
    the planned centre of mass of the whole robot (the sway trajectory while walking).
    yaw_rad, yaw_rate_radps: the planned heading of the body (world frame, positive left)
    and its rate; body-frame foot targets are the world ones turned back by it.
    """

    t: float
    mode: str
    body_m: np.ndarray
    body_mps: np.ndarray
    body_acc: np.ndarray
    zmp_m: np.ndarray
    support_diagonal: tuple[float, float, tuple[str, str]] | None
    feet_m: np.ndarray
    feet_mps: np.ndarray
    support: tuple[bool, bool, bool, bool]
    swing: tuple[float | None, ...]
    swing_height_m: np.ndarray
    gait: GaitState | None
    com_m: np.ndarray | None = None
    com_mps: np.ndarray | None = None
    com_acc: np.ndarray | None = None
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0


class Feedback(Protocol):
    def correct(self, state: RobotState | None, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
        """(body offset (3,), foot offsets (4, 3)) added to the plan, world frame, m."""
        ...


class PlanOverride(Protocol):
    """A plan the controller uses in the place of its stand (``TrotController.plan_override``).

    Consulted at every plan while no walk is planned; ``plan(ctl, t)`` returns the plan
    at time t (built from the controller's public stand: :attr:`TrotController.stand_body_m`,
    :attr:`TrotController.stand_feet_m`, ``stand_offset``) or None for the ordinary stand.
    The feedback, IK and feed-forward then treat it as any plan (a "walk" plan with a
    support diagonal in two-leg support gets the attitude feedback). Pure, like the
    controller: no clock, no I/O."""

    def plan(self, ctl: Any, t: float) -> Plan | None: ...  # ctl: the TrotController


class NoFeedback:
    """The feedforward controller alone."""

    name = "none"

    def correct(self, state: RobotState | None, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(3), np.zeros((4, 3))
