"""Recovery after a fault: the motion to the sit pose and the limit band (pure), and
ControlCore through reset -> recovering -> disabled -> stand with synthetic measurements."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.joint_bus import JointState
from drivers.sensors import AttitudeSample, GyroSample, SensorReading, SensorSnapshot
from titan_daemon.config import load_config
from titan_daemon.runtime.core import ControlCore
from titan_daemon.runtime.recovery import HOLD_S, MIN_SEGMENT_S, LimitBand, plan_recovery
from titan_daemon.runtime.statemachine import State

LO = np.array([-1.0, -1.2, -2.6])
HI = np.array([1.0, 1.5, 0.2])
SIT = np.array([0.0, 0.66, -2.44])
DT = 0.002


def test_a_joint_beyond_its_limit_comes_back_first_then_all_go_to_the_sit_pose():
    q0 = np.array([-0.5, 1.1, -2.7])  # the knee 0.1 rad past its limit
    m = plan_recovery(1.0, q0, LO, HI, SIT, speed_radps=0.5)
    np.testing.assert_array_equal(m.q1, [-0.5, 1.1, -2.6])  # only the knee moves at first
    np.testing.assert_array_equal(m.q2, SIT)
    assert m.t1_s == MIN_SEGMENT_S  # 0.1 rad: the shortest segment
    assert m.t2_s == pytest.approx(1.875 * 0.5 / 0.5)  # the hip yaw's 0.5 rad at 0.5 rad/s
    ts = np.arange(0.9, 1.0 + m.duration_s + 0.1, 0.001)
    path = np.array([m.at(t)[0] for t in ts])
    speed = np.array([m.at(t)[1] for t in ts])
    assert np.abs(speed).max() <= 0.5 + 1e-9
    # every joint moves monotonically toward its target, and the knee never goes further out
    assert np.all(np.diff(path[:, 0]) >= -1e-12) and np.all(np.diff(path[:, 2]) >= -1e-12)
    assert path[:, 2].min() == pytest.approx(-2.7)
    assert np.all(path[ts >= 1.0 + m.t1_s, 2] >= -2.6 - 1e-12)
    q, qd, done = m.at(1.0 + m.duration_s)
    assert done and np.array_equal(q, SIT) and not qd.any()
    assert not m.at(1.0 + m.duration_s - 0.01)[2]  # holding the sit pose
    assert np.array_equal(m.at(1.0 + m.duration_s - HOLD_S)[0], SIT)
    # a sit pose outside the limits is clipped into them; nothing beyond: no first segment
    m = plan_recovery(0.0, SIT, LO, HI, np.array([0.0, 2.0, -3.0]), speed_radps=1.0)
    assert m.t1_s == 0.0 and np.array_equal(m.q2, [0.0, 1.5, -2.6])
    with pytest.raises(ValueError, match="speed"):
        plan_recovery(0.0, q0, LO, HI, SIT, speed_radps=0.0)


def test_the_band_lets_a_joint_come_back_and_faults_when_it_moves_further_out():
    names = ("hip_yaw", "hip_pitch", "knee")
    known = np.ones(3, dtype=bool)
    band = LimitBand(LO, HI, 0.05)
    out = np.array([0.0, 1.0, -2.7])
    assert band.faults(out, known, names) == [
        "joint knee at -2.700 rad beyond its limit [-2.6, 0.2] by more than 0.05 rad"
    ]
    assert band.faults(out, ~known, names) == []  # never heard from: not judged
    band.widen_to(out, known)
    assert band.widened and band.faults(out, known, names) == []
    assert band.faults(np.array([0.0, 1.0, -2.74]), known, names) == []  # within the margin
    band.narrow_to(np.array([0.0, 1.0, -2.65]), known)  # came back 5 cm
    band.narrow_to(np.array([0.0, 1.0, -2.68]), known)  # a little out again: never widens
    assert band.lo[2] == pytest.approx(-2.65) and band.lo[:2].tolist() == LO[:2].tolist()
    (msg,) = band.faults(np.array([0.0, 1.0, -2.71]), known, names)
    assert "knee at -2.710 rad" in msg and "past where the recovery had it" in msg
    band.narrow_to(np.array([0.0, 1.0, -2.0]), known)  # back inside: the plain limits
    assert not band.widened
    band.widen_to(out, known)
    band.restore()
    assert not band.widened and band.faults(out, known, names)


# --------------------------------------------------------------------------- ControlCore


def _snapshot() -> SensorSnapshot:
    att, gyro = AttitudeSample(0.0, 0.0, 0.0, 1, 0, 0.0, 0.0), GyroSample(0.0, 1, 0, 0.0, 0.0)
    return SensorSnapshot(
        SensorReading("attitude", att, 0.001, False, ()),
        SensorReading("roll_rate", gyro, 0.001, False, ()),
        SensorReading("pitch_rate", gyro, 0.001, False, ()),
    )


def _observe(core: ControlCore, t: float, q_legs: np.ndarray) -> list[str]:
    states = [None] * core.n
    for m, i in enumerate(core.perm):
        states[i] = JointState(float(q_legs.reshape(12)[m]), 0.0, 0.0, 0.0, 0.0)
    return core.observe(t, states, (), _snapshot())


def _collapsed_core() -> tuple[ControlCore, np.ndarray]:
    """A core that stood up (perfect tracking), e-stopped, and whose robot then lay with
    both front knees 0.1 rad past their limit (as after a collapse in the simulator)."""
    core = ControlCore(load_config(None, ["control.stand_up_s=0.2"]))
    lying = np.tile([0.2, 1.14, -2.5], (4, 1))
    _observe(core, 0.0, lying)
    core.handle_command(0.0, "mode", {"mode": "stand"})
    core.enabled(0.01)
    assert core.state is State.STANDING_UP
    core.handle_command(0.02, "estop", {})
    assert core.state is State.DAMPING
    lying[:2, 2] = -2.7
    assert _observe(core, 0.03, lying) == []  # damping: no checks
    return core, lying


def _recover(core: ControlCore, t: float) -> tuple[float, np.ndarray]:
    """Ticks with perfect tracking while recovering; (the end time, the first targets)."""
    first = None
    while core.state is State.RECOVERING and t < 20.0:
        targets = core.command(t)
        if first is None:
            first = targets.copy()
        assert _observe(core, t, targets[core.perm, 0].reshape(4, 3)) == []
        t += DT
    return t, first


def test_reset_recovers_from_beyond_the_limits_and_then_stand_works():
    core, lying = _collapsed_core()
    r = core.handle_command(1.0, "mode", {"mode": "reset"})
    assert r["ok"] and core.state is State.RECOVERING and core.need_enable
    assert _observe(core, 1.0, lying) == []  # the enable tick: still where it lay
    core.enabled(1.002)
    assert not core.need_enable and core.recovery is not None
    t, first = _recover(core, 1.002)
    assert core.state is State.DISABLED and core.need_disable
    assert core.sm.transitions[-1].reason == "recovered to the sit pose"
    c = core.cfg.control
    assert np.all(first[:, 2] == c.recovery_kp) and np.all(first[:, 3] == c.recovery_kd)
    assert not first[:, 4].any()  # no feed-forward
    np.testing.assert_allclose(first[core.perm, 0].reshape(4, 3), lying, atol=1e-9)
    assert not core.limits.widened  # the plain limits again
    core.need_disable = False  # exit-motor-mode answered
    assert core.handle_command(t, "mode", {"mode": "stand"})["ok"]
    core.enabled(t)
    q = core.command(t)[core.perm, 0].reshape(4, 3)
    assert core.state is State.STANDING_UP and _observe(core, t, q) == []


def test_a_stand_from_beyond_the_limits_recovers_first_and_a_joint_going_further_out_faults():
    core, lying = _collapsed_core()
    core.handle_command(1.0, "mode", {"mode": "reset"})
    core.handle_command(1.0, "mode", {"mode": "disable"})  # abandon the recovery
    assert core.state is State.DISABLED and not core.limits.widened
    core.need_disable = False
    # (a daemon restarted, or a sit whose landing folded the knees past their limits)
    core.handle_command(1.1, "mode", {"mode": "stand"})
    core.enabled(1.1)
    assert core.state is State.RECOVERING and not core.need_enable and core.recovery
    assert _observe(core, 1.1, lying) == []
    t, _ = _recover(core, 1.1)
    assert core.state is State.STANDING_UP and not core.need_disable
    q = core.command(t)[core.perm, 0].reshape(4, 3)
    assert _observe(core, t, q) == [] and not core.limits.widened
    # recovering, the front-left knee pushed further out instead of coming back
    core.handle_command(t, "estop", {})
    core.command(t)  # as the loop does each tick: the damping targets (no angle commanded)
    _observe(core, t, lying)  # collapsed again
    core.handle_command(t, "mode", {"mode": "reset"})
    core.enabled(t)
    t0 = t
    for _ in range(50):
        targets = core.command(t)
        q = targets[core.perm, 0].reshape(4, 3).copy()
        q[0, 2] = -2.7 - 0.002 * (t - t0) / DT  # 1 rad/s outwards
        faults = _observe(core, t, q)
        if faults:
            break
        t += DT
    assert core.state is State.DAMPING
    assert len(faults) == 1 and "fl_knee" in faults[0] and "past where the recovery" in faults[0]
    assert t - t0 == pytest.approx(0.05 + DT, abs=2 * DT)  # at the margin, 0.05 rad out


def test_a_stall_of_the_loop_does_not_make_the_stand_up_or_sit_down_jump():
    """The posture advances by at most _POSTURE_MAX_STEP_S per tick: after a 0.6 s stall
    the stand-up goes on from where it was (a jump of 0.6 s of a sit-down landed the body
    hard enough to fold joints past their limits, in the simulator)."""
    from titan_daemon.runtime.core import _POSTURE_MAX_STEP_S

    core = ControlCore(load_config(None, ["control.stand_up_s=2.0"]))
    pose = np.tile([0.0, 1.07, -2.57], (4, 1))
    _observe(core, 0.0, pose)
    core.handle_command(0.0, "mode", {"mode": "stand"})
    core.enabled(0.01)
    t, steps, q = 0.01, [], None
    stall_at = 0.5
    while core.state is State.STANDING_UP and t < 10.0:
        targets = core.command(t)
        q_new = targets[core.perm, 0].reshape(4, 3)
        if q is not None:
            steps.append((t, float(np.abs(q_new - q).max())))
        q = q_new
        assert _observe(core, t, q) == []
        t += 0.6 if abs(t - stall_at) < DT / 2 else DT
    assert core.state is State.STANDING
    # the whole stand-up was walked through: 2 s of ticks plus the stall, less one step
    assert t >= 0.01 + 2.0 + 0.6 - _POSTURE_MAX_STEP_S
    normal = max(d for tt, d in steps if abs(tt - stall_at - 0.6) > DT / 2)
    jump = next(d for tt, d in steps if abs(tt - stall_at - 0.6) < DT / 2)
    assert jump < normal * (_POSTURE_MAX_STEP_S / DT) * 1.05
    assert jump < 0.05
