"""The service's per-tick logic, without I/O: state machine, controller, safety, payloads.

:class:`ControlCore` is what the control loop of :mod:`titan_daemon.service.app` calls every
tick, in this order::

    targets = core.command(t)        # (12, 5) rows (q, qd, kp, kd, tau_ff), config order
    ... JointBus.cycle(targets) ...  # the I/O, done by the service
    core.observe(t, states, missing, sensors, bus_off, late)  # measurements -> checks
    payloads = core.payloads(t, stamp_ns)  # joints, attitude, body, gait telemetry

and between ticks :meth:`ControlCore.handle_command` for operator commands. It reads no
clock (the caller passes ``t``, monotonic seconds, and the payloads' wall clock
``stamp_ns``) and does no I/O, so it is tested with synthetic measurements. The enable /
disable special-frame sequences are the service's: it asks
:attr:`ControlCore.need_enable` / :attr:`ControlCore.need_disable`.

States and what is commanded (see :mod:`titan_daemon.runtime.statemachine`):

* disabled, enabling, damping: the damping command (kp = 0, kd = ``control.damping_kd``)
  to every joint. In rest mode the actuators ignore it but still answer, so positions are
  read in every state; in motor mode (damping) it is the safe command.
* standing_up: from the soles measured at enable to the nominal stance, a quintic in
  Cartesian foot space over ``control.stand_up_s`` (the soles stay where they are in xy
  and the body rises), joint targets by IK, the gravity feed-forward (J^T of the weight
  on four feet, corrected to end at the controller's standing feed-forward) ramped in.
* standing, walking, stopping: :meth:`TrotController.step`; a walk starts on entering
  walking with the current gait parameters; stopping asks the controller to stop at the
  next four-leg support and becomes standing when the body is at rest.
* sitting_down: the reverse quintic to the soles at ``control.sit_height_m`` below the
  body over ``control.sit_down_s``, feed-forward ramped out; then disabled (the service
  sends exit-motor-mode).
* recovering (``mode reset`` from damping): enter-motor-mode again (a joint may have left
  it), then the recovery motion of :mod:`titan_daemon.runtime.recovery` from the measured
  pose to the sit pose with ``control.recovery_kp`` / ``recovery_kd`` and no feed-forward;
  then disabled, or standing_up when a stand was requested (a stand whose enable finds a
  joint beyond its limit recovers first). Its joint-limit check lets a joint that started
  beyond its limit be out while it comes back, and faults if it moves further out.

Safety (while the motors are powered and the joints commanded, i.e. standing_up through
sitting_down, and recovering): a joint missing ``control.max_missed_replies`` consecutive
replies, late, frozen or not tracking its commands (:mod:`titan_daemon.runtime.freshness`),
a stale sensor (too old, frozen sequence counter, status bits, delayed), ``|roll|`` or
``|pitch|`` over ``control.tilt_limit_deg``, a measured joint angle beyond its limit by
more than ``control.joint_limit_margin_rad`` (recovering: beyond its band, see
:mod:`titan_daemon.runtime.recovery`), and a bus-off on any channel each cause a fault:
damping with the reason, until ``mode reset``.

Gait commands (``gait``: speed, duty factor, cycle, attitude feedback) set the parameters
of the next walk; while walking a new speed applies at the next cycle boundaries (as a
velocity command's would), and a new duty factor, cycle or feedback stops the walk at the
next four-leg support and starts it again at once (a walk's gait schedule is planned
whole). A gait that cannot be planned is refused.

Velocity commands (``velocity``: vx_mps, wz_radps; vy_mps only 0) set the walk's target.
In ``standing`` a non-zero one starts a walk at vx; while walking, half a cycle before
each cycle boundary the next segment of the walk's route (control/route.py) is decided:
speed and commanded yaw rate move toward the target by at most ``gait.max_accel_mps2``
and ``gait.max_yaw_accel_radps2`` times the cycle, and the planned yaw rate adds the
heading correction ``gait.heading_gain_per_s`` times (commanded heading - measured yaw),
bounded by ``gait.max_heading_correction_radps`` (every walk, so a straight walk stays
straight). All zero stops the walk. Dead-man: a walk driven by velocity commands stops
when none came for ``control.velocity_timeout_s``. The straight walk of a new speed is
checked and planned (~0.15 s) like a walk: inline, or by the service off the loop
(:attr:`ControlCore.steady_request`).

A walk is planned (~15 ms) on a copy of the standing controller; the service does that
in a worker thread and swaps the copy in between ticks, so the control loop never stalls
on it (``plan_walks_inline=False``).

Why one module: :class:`ControlCore` owns the state one tick shares between its steps
(the measurements, the state machine, the controller, the commanded targets, the
estimates); what is pure and separable lives beside it (planning, payloads, velocity,
recovery, statemachine).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from titan_daemon.config import JOINTS_PER_LEG, LEGS, Config
from titan_daemon.control.gravity import G
from titan_daemon.control.mass import CoMEstimator, support_loads
from titan_daemon.control.plan import Plan, RobotState
from titan_daemon.control.support import rotation_rpy
from titan_daemon.control.trot import TrotController, quintic
from titan_daemon.runtime.freshness import JointFreshness
from titan_daemon.runtime.payloads import (
    attitude_payload,
    body_payload,
    gait_payload,
    joints_payload,
    leg_odometry,
    phi1_about_diagonal,
    telemetry_head,
)
from titan_daemon.runtime.planning import check_gait, gait_params, plan_speed, plan_walk
from titan_daemon.runtime.recovery import LimitBand, RecoveryMotion, plan_recovery
from titan_daemon.runtime.statemachine import ACTIVE, State, StateMachine
from titan_daemon.runtime.velocity import VelocityControl, wrap

__all__ = [
    "COMMANDED",
    "ControlCore",
]

log = logging.getLogger("titan_daemon.control")

COMMANDED = frozenset(
    {
        State.STANDING_UP,
        State.STANDING,
        State.WALKING,
        State.STOPPING,
        State.SITTING_DOWN,
        State.RECOVERING,
    }
)
"""States in which the joints are commanded: the safety checks apply."""

_DAMPING_STATES = frozenset({State.DISABLED, State.ENABLING, State.DAMPING})
# the stand-up and sit-down advance by at most this per tick: after a stall of the loop
# they go on from where they were instead of jumping ahead (a jump of 0.6 s of a sit-down
# landed the body hard enough to fold joints past their limits, in the simulator)
_POSTURE_MAX_STEP_S = 0.02
_WALK_STATES = frozenset({State.STANDING, State.WALKING, State.STOPPING})
COM_SETTLE_S = 0.3  # the stand settles this long before its loads measure the CoM
_GAIT_KEYS = ("speed_mps", "duty_factor", "cycle_s")


class ControlCore:
    """State machine + TrotController + safety + telemetry payloads (see module doc)."""

    def __init__(self, cfg: Config, *, plan_walks_inline: bool = True) -> None:
        self.cfg = cfg
        self.plan_walks_inline = plan_walks_inline
        self.walk_request: tuple[int, dict] | None = None
        self._walk_token = 0
        c = cfg.control
        self.sm = StateMachine()
        self.ctl = TrotController(cfg)
        self.kin = self.ctl.kin
        self.names: tuple[str, ...] = tuple(j.name for j in cfg.joints)
        index = {n: i for i, n in enumerate(self.names)}
        # perm[m]: config index of the joint at LEGS-order position m (= 3 * leg + joint)
        self.perm = np.array([index[f"{leg}_{j}"] for leg in LEGS for j in JOINTS_PER_LEG])
        self.n = len(self.names)
        self._identity = bool(np.array_equal(self.perm, np.arange(self.n)))
        lo = np.array([j.lower_rad for j in cfg.joints])
        hi = np.array([j.upper_rad for j in cfg.joints])
        self.lower_cfg, self.upper_cfg = lo, hi
        self.margin = c.joint_limit_margin_rad
        self.limits = LimitBand(lo, hi, self.margin)  # the joint-limit check (recovery.py)
        self.tilt_limit_rad = math.radians(c.tilt_limit_deg)
        self.max_missed = c.max_missed_replies
        self.weight_n = cfg.robot.total_mass_kg * G
        self.gait: dict[str, Any] = gait_params(cfg)
        self.walk_gait: dict[str, Any] = dict(self.gait)  # parameters of the current walk
        self.sway = cfg.gait.sway
        damp = np.zeros((self.n, 5))
        damp[:, 3] = c.damping_kd
        self.damping = damp
        self.damping.setflags(write=False)
        # measurements (LEGS order (4, 3) unless named _cfg)
        self.q = np.zeros((4, 3))
        self.qd = np.zeros((4, 3))
        self.tau = np.zeros((4, 3))
        self.q_cfg = np.zeros(self.n)
        self.qd_cfg = np.zeros(self.n)
        self.tau_cfg = np.zeros(self.n)
        self.known = np.zeros(self.n, dtype=bool)  # a reply was ever received
        self.answered = np.zeros(self.n, dtype=bool)  # this tick
        self.consecutive_misses = np.zeros(self.n, dtype=np.int64)
        self.freshness = JointFreshness(self.names, c)  # late, frozen, tracking error
        self.roll = self.pitch = self.yaw = 0.0
        self.roll_rate = self.pitch_rate = 0.0
        self.sensors_stale = True
        self.robot_state: RobotState | None = None
        # the centre of mass measured in the last stand (control.com_estimation)
        self.com_bias_m: tuple[float, float] = (0.0, 0.0)
        self.measured_weight_n: float | None = None
        self._com: CoMEstimator | None = None
        self._standing_since: float | None = None
        # commands
        self.targets = damp.copy()
        self._targets_transitions = 0
        self.plan: Plan | None = None
        self.q_cmd: np.ndarray | None = None  # last commanded joint angles, LEGS order
        self._posture: tuple | None = None  # (feet0, feet1, T, ff0, ff1, corr, gains)
        self._posture_clock = (0.0, 0.0)  # (the last tick's t, the posture's elapsed s)
        self._posture_feet = (np.zeros((4, 3)), np.zeros((4, 3)))  # commanded soles, m, m/s
        self.recovery: RecoveryMotion | None = None  # LEGS order, once recovering enabled
        # estimation (odometry frame of the controller)
        self.body_est = np.array([0.0, 0.0, cfg.robot.body_height_m])
        self.feet_body = self.kin.nominal_feet()
        self.yaw0: float | None = None
        self.phi1 = self.phi1_rate = 0.0
        self.max_abs_roll = self.max_abs_pitch = 0.0
        self._phi1_sq = 0.0
        self._phi1_n = 0
        self.walk_x0: float | None = None  # estimated x when the first walk began
        # bookkeeping
        self._seen = 0  # transitions handled
        self.need_enable = False
        self.need_disable = False
        self.shutting_down = False
        self.ik_faults = 0
        self.seq = 0
        self.started_walks = 0
        self.velocity = VelocityControl(cfg)  # velocity commands (velocity.py)
        self.steady_request: float | None = None  # a speed whose straight walk is needed
        self._regait = False  # the walk stops for a new gait and walks on with it
        self._t_obs = 0.0

    # ------------------------------------------------------------------ helpers

    def _to_cfg(self, a: np.ndarray) -> np.ndarray:
        out = np.empty(self.n)
        out[self.perm] = np.asarray(a, dtype=float).reshape(12)
        return out

    def _rows(self, q, qd, kp, kd, tau) -> np.ndarray:
        """(12, 5) rows in config order from (4, 3) LEGS-order arrays (or anything that
        broadcasts to (4, 3)); a fresh array each tick (the caller keeps it)."""
        buf = np.empty((5, 4, 3))  # one assignment per column, broadcasting scalars
        buf[0], buf[1], buf[2], buf[3], buf[4] = q, qd, kp, kd, tau
        cols = buf.reshape(5, 12).T  # (12, 5), the transpose of a row-major (5, 12)
        if self._identity:
            return cols
        out = np.empty((self.n, 5))
        out[self.perm] = cols
        return out

    @property
    def state(self) -> State:
        return self.sm.state

    def enabled(self, t: float) -> None:
        """Every joint answered enter-motor-mode: stand up (or recover) from the measured
        pose."""
        if self.sm.state is State.RECOVERING and self.need_enable:
            self.need_enable = False
            self._start_recovery(t)
        elif self.sm.state is State.ENABLING:
            self.sm.enabled(t, beyond_limits=bool(self.limits.beyond(self.q_cfg, self.known).any()))
        self._transitions(t)

    def fault(self, t: float, reason: str) -> bool:
        """A fault from outside the tick (a task died, ...): damping with the reason."""
        changed = self.sm.fault(t, reason)
        log.error("fault: %s%s", reason, "" if changed else f" (state {self.sm.state.value})")
        self._transitions(t)
        return changed

    # ------------------------------------------------------------------ transitions

    def _transitions(self, t: float) -> None:
        """Entry actions of the transitions made since the last call (by the tick, the
        command handler or a fault)."""
        trs = self.sm.transitions
        while self._seen < len(trs):
            tr = trs[self._seen]
            self._seen += 1
            log.info("state %s -> %s: %s", tr.source.value, tr.target.value, tr.reason)
            self._enter(t, tr.source, tr.target)

    def _enter(self, t: float, source: State, target: State) -> None:
        if source is State.RECOVERING:
            self.recovery = None
            if target is not State.STANDING_UP:
                self.limits.restore()
        elif source is State.STANDING_UP:
            # a stand-up after a recovery keeps narrowing the band: the recovery's low gains
            # may leave a knee pressed past its limit under a body lying on it, and the
            # stand-up's gains and weight feed-forward lift the body off it
            self.limits.restore()
        if target is State.ENABLING:
            self.need_enable = True
        elif target is State.STANDING_UP:
            self.need_enable = False
            self._start_stand_up(t)
        elif target is State.WALKING and source is State.STANDING:
            self._start_walk(t)
        elif target is State.STANDING and source is State.STOPPING and self._regait:
            self._regait = False  # a new duty factor or cycle: walk on with it
            self.sm.request(t, "walk")
        elif target is State.STOPPING:
            if self.ctl.walking:
                rest = self.ctl.request_stop(t)
                log.info("stopping: at rest in four-leg support at t = %.3f s", rest)
        elif target is State.SITTING_DOWN:
            self._start_sit_down(t)
        elif target is State.DISABLED:
            self.need_enable = False
            self._posture = None
            if source is not State.DISABLED:
                self.need_disable = True
            self.ctl.reset_stand(self.body_est[:2].copy(), self._heading())
        elif target is State.DAMPING:
            self.need_enable = False
            self._posture = None
        elif target is State.RECOVERING:
            self.limits.widen_to(self.q_cfg, self.known)
            if source is State.ENABLING:  # a stand from beyond the limits: enabled already
                self.need_enable = False
                self._start_recovery(t)
            else:
                self.need_enable = True  # then _start_recovery
        # a new stand measures the centre of mass afresh (control.com_estimation)
        if target is State.STANDING:
            self._standing_since = t
            self._com = CoMEstimator(model_com_xy_m=tuple(self.ctl.stand_offset[:2]))
        elif source is State.STANDING:
            self._standing_since = None

    def _start_walk(self, t: float) -> None:
        """Entering walking: plan the walk (inline, or by the service off the loop), with
        the centre of mass measured in this stand when there were enough samples."""
        if self._com is not None and self._com.weight_n() is not None:
            self.com_bias_m = self._com.bias_m()
            self.measured_weight_n = self._com.weight_n()
            log.info(
                "centre of mass measured standing: %+.1f %+.1f mm from the model's, weight "
                "%.1f N (model %.1f N)",
                1e3 * self.com_bias_m[0],
                1e3 * self.com_bias_m[1],
                self.measured_weight_n,
                self.weight_n,
            )
        if self.cfg.control.com_estimation:
            self.ctl.com_bias_m = self.com_bias_m
        self._walk_token += 1
        params = dict(self.gait)
        T = float(params["cycle_s"])
        start = self.velocity.walk_started(self._heading(), t, T)
        if start is not None:  # a walk driven by velocity commands: their speed and turn
            params["speed_mps"], params["yaw_rate_radps"] = start
        self.walk_request = (self._walk_token, params)
        if self.plan_walks_inline:
            token, clone, params, t_start = self.take_walk_request(t)
            try:
                result: Any = plan_walk(clone, params, t_start)
            except ValueError as e:
                result = e
            self.install_walk(token, result, t)

    def take_walk_request(self, t_start: float) -> tuple[int, TrotController, dict, float]:
        """The pending walk as (token, a copy of the standing controller, gait, start
        time) for :func:`plan_walk`, which may run in another thread; then
        :meth:`install_walk`. The live controller keeps standing meanwhile."""
        assert self.walk_request is not None
        token, params = self.walk_request
        self.walk_request = None
        return token, copy.deepcopy(self.ctl), params, t_start

    def install_walk(self, token: int, result: Any, t: float) -> bool:
        """Swap in the controller :func:`plan_walk` returned (on the loop, between ticks);
        a failure (an exception as ``result``) stops. Ignored when the walk was
        superseded (another request, a stop, a fault). True when installed."""
        if token != self._walk_token or self.sm.state is not State.WALKING:
            return False
        if isinstance(result, BaseException):
            log.error("walk could not start: %s", result)
            self.sm.request(t, "stop")
            self.sm.stopped(t)
            self._transitions(t)
            return False
        ctl, params, start = result
        late = ctl.delay_walk(t)
        if late > 0.0:
            log.warning("walk planning was late: the walk starts %.0f ms later", 1e3 * late)
            start += late
        self.ctl = ctl
        self.walk_gait = params
        self.started_walks += 1
        if self.walk_x0 is None:
            self.walk_x0 = float(self.body_est[0])
        log.info(
            "walk: %.3f m/s, duty factor %.2f, cycle %.2f s, feedback %s; first step at t = %.3f s",
            params["speed_mps"],
            params["duty_factor"],
            params["cycle_s"],
            params["feedback"],
            start,
        )
        return True

    def _stand_feet(self) -> np.ndarray:
        return self.kin.nominal_feet()

    def _weight_torques(self, q: np.ndarray) -> np.ndarray:
        """J^T f for the robot's weight shared by four feet, at joint angles q."""
        f = np.zeros((4, 3))
        f[:, 2] = -self.weight_n / 4.0
        return self.kin.joint_torques(q, f)

    def _start_stand_up(self, t: float) -> None:
        feet0 = self.kin.fk(self.q)
        if self.yaw0 is None:
            self.yaw0 = self.yaw
        self.ctl.reset_stand(self.body_est[:2].copy(), self._heading())
        feet1 = self._stand_feet()
        # Feed-forward: the weight on four feet (J^T f along the way), plus a constant
        # correction so that it ends at exactly the controller's standing feed-forward.
        stand = self.ctl.step(None, t)[0]
        corr = stand.tau_ff_nm - self._weight_torques(self.kin.ik(feet1).q_rad)
        gains = (stand.kp.copy(), stand.kd.copy())  # the controller's, per joint
        self._posture = (feet0, feet1, self.cfg.control.stand_up_s, 0.0, 1.0, corr, gains)
        self._posture_clock = (t, 0.0)

    def _start_sit_down(self, t: float) -> None:
        q = self.q_cmd if self.q_cmd is not None else self.q
        feet0 = self.kin.fk(q)
        feet1 = feet0.copy()
        feet1[:, 2] = -self.cfg.control.sit_height_m
        # starts at exactly the feed-forward commanded last (continuity)
        last = self.targets[self.perm]
        tau0 = last[:, 4].reshape(4, 3)
        corr = tau0 - self._weight_torques(q)
        gains = (last[:, 2].reshape(4, 3), last[:, 3].reshape(4, 3))
        self._posture = (feet0, feet1, self.cfg.control.sit_down_s, 1.0, 0.0, corr, gains)
        self._posture_clock = (t, 0.0)

    def _start_recovery(self, t: float) -> None:
        """The recovery motion from the measured pose (joints never heard from: from the
        sit pose, i.e. not moved) to the sit pose."""
        feet = self._stand_feet().copy()
        # the soles under the hips at the body's height, at most control.sit_height_m: a
        # body lying on the ground stays there (the low gains do not lift it)
        height = float(np.clip(self.body_est[2], 0.02, self.cfg.control.sit_height_m))
        feet[:, 2] = -height
        sit = self.kin.ik(feet).q_rad
        known = self.known[self.perm].reshape(4, 3)
        q0 = np.where(known, self.q, sit)
        lo = self.lower_cfg[self.perm].reshape(4, 3)
        hi = self.upper_cfg[self.perm].reshape(4, 3)
        c = self.cfg.control
        self.recovery = plan_recovery(t, q0, lo, hi, sit, c.recovery_speed_radps)
        log.info(
            "recovery: to the sit pose in %.1f s (%.1f s bringing joints back within their "
            "limits), kp %g, kd %g",
            self.recovery.duration_s,
            self.recovery.t1_s,
            c.recovery_kp,
            c.recovery_kd,
        )

    # ------------------------------------------------------------------ command

    def command(self, t: float) -> np.ndarray:
        """The targets of this tick, (12, 5) in config order (see module doc)."""
        self._transitions(t)
        s = self.sm.state
        plan = None
        if s in _DAMPING_STATES:
            targets = self.damping
            self.q_cmd = None
        elif s is State.RECOVERING:
            targets = self._recovery_targets(t)
        elif s is State.STANDING_UP or s is State.SITTING_DOWN:
            targets, done = self._posture_targets(t)
            plan = self._posture_plan(self.ctl.plan(t))
            if done:
                if s is State.STANDING_UP:
                    self.sm.stood_up(t)
                else:
                    self.sm.sat_down(t)
        else:  # standing, walking, stopping
            jt, plan, faults = self.ctl.step(self.robot_state, t)
            if faults:
                self.ik_faults += 1
                if self.ik_faults == 1 or self.ik_faults % 500 == 0:
                    log.warning("IK (%d ticks so far): %s", self.ik_faults, "; ".join(faults))
            self.q_cmd = jt.q_rad
            targets = self._rows(jt.q_rad, jt.qd_radps, jt.kp, jt.kd, jt.tau_ff_nm)
            if s is State.STOPPING and not self.ctl.walking:
                self.sm.stopped(t)
            elif s is State.WALKING and self.ctl.walking:
                self._velocity_step(t)
        self.plan = plan
        self.targets = targets
        self._transitions(t)
        self._targets_transitions = len(self.sm.transitions)
        return targets

    @property
    def targets_outdated(self) -> bool:
        """The state changed since the last :meth:`command` (recompute before sending)."""
        return len(self.sm.transitions) != self._targets_transitions

    def _recovery_targets(self, t: float) -> np.ndarray:
        """Recovering: damping until enabled, then the recovery motion; disabled at its end."""
        rec = self.recovery
        if rec is None:
            self.q_cmd = None
            return self.damping
        q, qd, done = rec.at(t)
        c = self.cfg.control
        self.q_cmd = q
        if done:
            self.sm.recovered(t)
        return self._rows(q, qd, c.recovery_kp, c.recovery_kd, 0.0)

    def _posture_targets(self, t: float) -> tuple[np.ndarray, bool]:
        f0, f1, T, ff0, ff1, corr, (kp, kd) = self._posture  # type: ignore[misc]
        t_last, elapsed = self._posture_clock
        elapsed += min(max(t - t_last, 0.0), _POSTURE_MAX_STEP_S)
        self._posture_clock = (t, elapsed)
        z = np.zeros((4, 3))
        feet, feet_v, _ = quintic(f0, z, z, f1, z, z, T, elapsed)
        ik = self.kin.ik(feet)
        q = ik.q_rad
        qd = self.kin.joint_velocities(q, feet_v)
        s = min(max(elapsed / T, 0.0), 1.0)
        ff = ff0 + (ff1 - ff0) * (s * s * (3 - 2 * s))
        tau = np.zeros((4, 3))
        if ff > 0 and self.cfg.control.gravity_feedforward:
            tau = ff * (self._weight_torques(q) + corr)
        self.q_cmd = q
        self._posture_feet = (feet, feet_v)
        return self._rows(q, qd, kp, kd, tau), elapsed >= T

    def _posture_plan(self, plan: Plan) -> Plan:
        """The stand plan with the body where the stand-up / sit-down puts it: the soles
        commanded in the body frame stand on the ground, so the planned body height is
        minus their mean z (telemetry's body.planned; the controller's plan is the stand)."""
        feet, feet_v = self._posture_feet
        body = np.array(plan.body_m, dtype=float)
        body_v = np.array(plan.body_mps, dtype=float)
        body[2], body_v[2] = -float(feet[:, 2].mean()), -float(feet_v[:, 2].mean())
        return dataclasses.replace(plan, body_m=body, body_mps=body_v)

    # ------------------------------------------------------------------ observe

    def observe(
        self,
        t: float,
        states: Sequence[Any],
        missing: Sequence[int],
        sensors: Any,
        bus_off: Sequence[str] = (),
        late: Mapping[int, int] | None = None,
    ) -> list[str]:
        """Take this tick's measurements and run the safety checks; returns the faults
        found (each already applied: damping with the first as the reason).

        ``states``: per joint (config order) the last known :class:`drivers.JointState`
        or None; ``missing``: joints that did not answer this tick; ``sensors``: a
        :class:`drivers.SensorSnapshot`; ``bus_off``: channels that went bus-off since
        the last tick; ``late``: the joints of ``missing`` that answered an older command
        instead (:attr:`drivers.CycleResult.late`: index -> age in cycles). Without it a
        late joint counts as one that did not answer."""
        n = self.n
        q, qd, tau, known = self.q_cfg, self.qd_cfg, self.tau_cfg, self.known
        for i in range(n):
            st = states[i]
            if st is not None:
                q[i], qd[i], tau[i] = st[0], st[1], st[2]
                known[i] = True
        ans = self.answered
        ans[:] = True
        cm = self.consecutive_misses
        for i in missing:
            ans[i] = False
        silent = ~ans
        for i in late or ():
            silent[i] = False  # it answered, an older command
        cm[~silent] = 0
        cm[silent] += 1
        self.freshness.update(t, ans, late, np.column_stack((q, qd, tau)), self.targets)
        p = self.perm
        self.q = q[p].reshape(4, 3)
        self.qd = qd[p].reshape(4, 3)
        self.tau = tau[p].reshape(4, 3)
        att = sensors.attitude.sample
        rr, pr = sensors.roll_rate.sample, sensors.pitch_rate.sample
        if att is not None:
            self.roll, self.pitch, self.yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
        if rr is not None:
            self.roll_rate = rr.rate_radps
        if pr is not None:
            self.pitch_rate = pr.rate_radps
        self.sensors_stale = bool(sensors.stale)
        self.robot_state = RobotState(
            self.q,
            self.qd,
            self.tau,
            roll_rad=self.roll,
            pitch_rad=self.pitch,
            yaw_rad=self.yaw,
            roll_rate_radps=self.roll_rate,
            pitch_rate_radps=self.pitch_rate,
            attitude_valid=not self.sensors_stale,
        )
        self._t_obs = t
        self._estimate()
        if (
            self._com is not None
            and self._standing_since is not None
            and t >= self._standing_since + COM_SETTLE_S
            and self.sm.state is State.STANDING
            and not self.ctl.walking
        ):
            self._com.update(
                self.feet_body, support_loads(self.kin, self.ctl.mass, self.q, self.tau)
            )
        faults = self._check(sensors, bus_off) if self.sm.state in COMMANDED else []
        if self.sm.state is State.RECOVERING or (
            self.sm.state is State.STANDING_UP and self.limits.widened
        ):
            self.limits.narrow_to(self.q_cfg, self.known)
        for reason in faults:
            if self.sm.fault(t, reason):
                log.error("fault: %s", reason)
            else:
                log.error("fault (also): %s", reason)
        if faults:
            self._transitions(t)
        return faults

    def _check(self, sensors: Any, bus_off: Sequence[str]) -> list[str]:
        out = []
        cm = self.consecutive_misses
        if int(cm.max()) >= self.max_missed:
            for i in np.flatnonzero(cm >= self.max_missed):
                out.append(f"joint {self.names[i]}: no reply for {int(cm[i])} consecutive cycles")
        out += self.freshness.faults()
        for ch in bus_off:
            out.append(f"bus-off on {ch}")
        if sensors.stale:
            for rd in (sensors.attitude, sensors.roll_rate, sensors.pitch_rate):
                if rd.stale:
                    why = [
                        f"delayed {1e3 * rd.delay_s:.0f} ms" if r == "delayed" else r
                        for r in rd.reasons
                    ]
                    out.append(f"sensor {rd.name} stale ({', '.join(why)})")
        elif max(abs(self.roll), abs(self.pitch)) > self.tilt_limit_rad:
            out.append(
                f"tilt over the limit: roll {math.degrees(self.roll):+.1f} deg, pitch "
                f"{math.degrees(self.pitch):+.1f} deg (control.tilt_limit_deg = "
                f"{self.cfg.control.tilt_limit_deg:g})"
            )
        out += self.limits.faults(self.q_cfg, self.known, self.names)
        return out

    def _estimate(self) -> None:
        """Leg odometry: the body position that puts the measured soles (FK of the joint
        angles, rotated by the attitude) on the planned footholds of the support legs."""
        fb = self.kin.fk(self.q)
        self.feet_body = fb
        yaw0 = self.yaw0 if self.yaw0 is not None else self.yaw
        R = rotation_rpy(self.roll, self.pitch, self.yaw - yaw0)
        plan = self.plan
        if plan is not None and self.sm.state in COMMANDED:
            self.body_est = leg_odometry(plan, fb, R)
        else:  # no plan: soles on the ground (z = 0), xy held
            fw = fb @ R.T  # soles relative to the body centre, world axes
            self.body_est = np.array([self.body_est[0], self.body_est[1], float(-fw[:, 2].mean())])
        self.velocity.measure(
            self._t_obs, float(self.body_est[0]), float(self.body_est[1]), self._heading()
        )
        r, p = abs(self.roll), abs(self.pitch)
        if self.sm.state in COMMANDED:
            self.max_abs_roll = max(self.max_abs_roll, r)
            self.max_abs_pitch = max(self.max_abs_pitch, p)
        phi = phi1_about_diagonal(plan, self.roll, self.pitch, self.roll_rate, self.pitch_rate)
        if phi is not None:
            self.phi1, self.phi1_rate = phi
            self._phi1_sq += self.phi1 * self.phi1
            self._phi1_n += 1
        else:
            self.phi1 = self.phi1_rate = 0.0

    def _heading(self) -> float:
        """The measured heading in the controller's odometry frame (yaw since the first
        stand-up), rad."""
        return 0.0 if self.yaw0 is None else wrap(self.yaw - self.yaw0)

    def _velocity_step(self, t: float) -> None:
        """While walking: the dead-man, and the next segment of the route (velocity.py)."""
        v = self.velocity
        v.advance(t)
        if v.timed_out(t):
            log.warning(
                "no velocity command for %.2f s (control.velocity_timeout_s = %g): stopping",
                t - (v.t_cmd or t),
                self.cfg.control.velocity_timeout_s,
            )
            self.sm.request(t, "stop")
            self._transitions(t)
            return
        heading = self._heading() if self.yaw0 is not None and not self.sensors_stale else None
        cruise = self.gait["speed_mps"]
        ctl = self.ctl
        if self.steady_request is None:  # one plan at a time, the nearest first
            for want in v.upcoming_speeds(ctl, cruise):
                if ctl.has_steady(want) or want == v.speed_limit:
                    continue
                if self.plan_walks_inline:
                    self.install_steady(want, plan_speed(ctl, self.walk_gait, want))
                else:
                    self.steady_request = want  # the service plans it off the loop
                break
        nxt = v.next_segment(t, ctl, heading, cruise)
        if nxt is None:
            return
        speed, yaw_rate, commanded = nxt
        if not ctl.has_steady(speed):  # not planned in time, or not walkable
            speed = ctl.walk_velocity[0]
        v.queued(ctl.queue_segment(t, speed, yaw_rate), commanded)

    def install_steady(self, speed_mps: float, result: tuple[Any, str | None]) -> None:
        """Keep the straight walk of a new speed :func:`plan_speed` returned (on the loop,
        between ticks), or cap the walk's speed below it when it cannot be walked."""
        if self.steady_request == speed_mps:
            self.steady_request = None
        steady, why = result
        if why is not None:
            self.velocity.limit_speed(speed_mps, why)
            log.warning("velocity: %.3f m/s not walked: %s", speed_mps, why)
        elif self.ctl.walking:
            self.ctl.add_steady(speed_mps, steady)

    # ------------------------------------------------------------------ figures

    @property
    def distance_m(self) -> float:
        """Estimated forward travel since the first walk began (leg odometry)."""
        return 0.0 if self.walk_x0 is None else float(self.body_est[0] - self.walk_x0)

    @property
    def phi1_rms_rad(self) -> float:
        return math.sqrt(self._phi1_sq / self._phi1_n) if self._phi1_n else 0.0

    # ------------------------------------------------------------------ commands

    def handle_command(self, t: float, verb: str, args: dict[str, Any]) -> dict[str, Any]:
        """Apply a validated command (``telemetry.parse_command`` did the form); refuse
        what the state does not allow. All or nothing."""
        if verb == "estop":
            r = self.sm.estop(t, "operator")
            self._transitions(t)
            return {"ok": True, "state": r.state.value, "message": r.message}
        if verb == "mode":
            mode = args["mode"]
            if self.shutting_down and mode in ("stand", "walk", "reset"):
                return {"ok": False, "error": f"the daemon is shutting down; {mode} refused"}
            r = self.sm.request(t, mode)
            self._transitions(t)
            out: dict[str, Any] = {"ok": r.ok, "state": r.state.value, "message": r.message}
            if not r.ok:
                out["error"] = r.message
            return out
        if verb == "gait":
            return self._gait_command(t, args)
        if verb == "velocity":
            return self._velocity_command(t, args)
        return {"ok": False, "error": f"unknown verb {verb!r}"}

    def _velocity_command(self, t: float, args: dict[str, Any]) -> dict[str, Any]:
        """``velocity`` (keys not given keep their last commanded value, 0 at first)."""
        s = self.sm.state
        if self.shutting_down:
            return {"ok": False, "error": "the daemon is shutting down; velocity refused"}
        if s not in (State.STANDING, State.WALKING):
            return {
                "ok": False,
                "state": s.value,
                "error": f"velocity needs standing or walking (state {s.value})",
            }
        v = self.velocity
        out: dict[str, Any] = {"ok": True, "velocity": v.command(t, args)}
        if s is State.STANDING:
            if v.moving:
                r = self.sm.request(t, "walk")
                self._transitions(t)
                out["applies"] = "starting a walk from standing" if r.ok else r.message
                if not r.ok:
                    out["ok"], out["error"] = False, r.message
            else:
                out["applies"] = "standing (zero velocity)"
        elif not v.moving:
            self.sm.request(t, "stop")
            self._transitions(t)
            out["applies"] = "stopping at the next four-leg support"
        else:
            v.take_over()
            t_b = self.ctl.next_boundary(t)
            out["applies"] = "at the next cycle boundary" + (
                f" (t = {t_b:.3f} s), ramped by gait.max_accel_mps2" if t_b is not None else ""
            )
        out["state"] = self.sm.state.value
        return out

    def _gait_command(self, t: float, args: dict[str, Any]) -> dict[str, Any]:
        new, error = self.gait_update(args)
        if error is None:
            error = check_gait(self.cfg, new)
        if error is not None:
            return {"ok": False, "error": error}
        return self.set_gait(new, t)

    def gait_update(self, args: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
        """The gait parameters a ``gait`` command asks for (merged with the current
        ones) and why they cannot be walked: None here, :func:`check_gait` (slow, it
        plans the walk) decides."""
        new = dict(self.gait)
        new.update({k: v for k, v in args.items() if k in (*_GAIT_KEYS, "feedback")})
        return new, None

    def set_gait(self, params: dict[str, Any], t: float | None = None) -> dict[str, Any]:
        """Adopt checked gait parameters. Standing: for the next walk. Walking (t given):
        a new speed at the next cycle boundaries (as a velocity command would, within
        gait.max_accel_mps2); a new duty factor, cycle or feedback by a new walk: the walk
        stops at the next four-leg support and starts again at once (a walk's schedule is
        planned whole)."""
        old = self.walk_gait
        self.gait = dict(params)
        walking = self.sm.state is State.WALKING and self.ctl.walking
        out = {"ok": True, "state": self.sm.state.value, "gait": dict(params)}
        if not walking or t is None:
            out["applies"] = "next walk"
            return out
        if any(params[k] != old[k] for k in ("duty_factor", "cycle_s", "feedback")):
            self._regait = True
            self.sm.request(t, "stop")
            self._transitions(t)
            out["applies"] = (
                "now: the walk stops at the next four-leg support and starts again with "
                "the new duty factor, cycle and feedback"
            )
        elif self.velocity.walk_driven:
            out["applies"] = "next walk (this walk follows velocity commands)"
        else:
            out["applies"] = "at the next cycle boundaries, ramped by gait.max_accel_mps2"
        out["state"] = self.sm.state.value
        return out

    # ------------------------------------------------------------------ payloads

    def payloads(self, t: float, stamp_ns: int) -> dict[str, dict[str, Any]]:
        """This tick's joints, attitude, body and gait payloads (fresh dicts); ``stamp_ns``:
        the tick's wall clock (ns since the Unix epoch) that they carry."""
        seq = self.seq
        self.seq += 1
        head = telemetry_head(t, seq, stamp_ns)
        joints = joints_payload(
            head, self.names, self.q_cfg, self.qd_cfg, self.tau_cfg, self.targets, self.answered
        )
        attitude = attitude_payload(
            head,
            self.roll,
            self.pitch,
            self.yaw,
            self.roll_rate,
            self.pitch_rate,
            self.phi1,
            self.phi1_rate,
            self.sensors_stale,
        )
        body = body_payload(head, self.plan, self.body_est, self.feet_body)
        gait = gait_payload(
            head,
            self.sm.state.value,
            self.plan,
            self._gait_shown(),
            self.sway,
            self.sm.state in COMMANDED,
            self.velocity.status(self.ctl.walking, self.ctl.walk_velocity),
        )
        return {"joints": joints, "attitude": attitude, "body": body, "gait": gait}

    def _gait_shown(self) -> dict[str, Any]:
        """The gait of the telemetry: the walk's (its speed where its route goes now), or
        the next walk's."""
        if not self.ctl.walking:
            return self.gait
        wv = self.ctl.walk_velocity
        return self.walk_gait if wv is None else {**self.walk_gait, "speed_mps": wv[0]}

    def transitions_tail(self, n: int = 8) -> list[dict[str, Any]]:
        return [
            {"t": tr.t, "from": tr.source.value, "to": tr.target.value, "reason": tr.reason}
            for tr in self.sm.transitions[-n:]
        ]

    @property
    def powered(self) -> bool:
        return self.sm.state in ACTIVE
