"""Leg kinematics: FK against an independent rotation-chain model, IK round trips,
Jacobian against finite differences, symmetry, and faults reported instead of raised."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from titan_daemon.config import LEGS, Config, JointConfig, RobotConfig, default_joints
from titan_daemon.control.kinematics import IKResult, LegKinematics

CFG = Config()
KIN = LegKinematics.from_config(CFG)
SX = (1.0, 1.0, -1.0, -1.0)
SY = (1.0, -1.0, 1.0, -1.0)


def wide_limits() -> tuple[JointConfig, ...]:
    return tuple(dataclasses.replace(j, lower_rad=-10.0, upper_rad=10.0) for j in default_joints())


KIN_FREE = LegKinematics(CFG.robot, wide_limits())


def chain_fk(robot: RobotConfig, leg: int, q: np.ndarray) -> np.ndarray:
    """Reference FK built from rotations (scipy), independent of the closed form: the leg
    plane's outward vector u is (0, sy, 0) turned about z by q1; the thigh and shank are
    u turned by q2 and q2 + q3 about the pitch axis n = u x z (which lifts u towards z)."""
    q1, q2, q3 = q
    hip = np.array([SX[leg] * robot.hip_x_m, SY[leg] * robot.hip_y_m, 0.0])
    u = Rotation.from_rotvec([0.0, 0.0, q1]).apply([0.0, SY[leg], 0.0])
    n = np.cross(u, [0.0, 0.0, 1.0])
    thigh = Rotation.from_rotvec(n * q2).apply(u)
    shank = Rotation.from_rotvec(n * (q2 + q3)).apply(u)
    return hip + robot.coxa_m * u + robot.thigh_m * thigh + robot.shank_m * shank


def chain_fk4(q: np.ndarray, robot: RobotConfig = CFG.robot) -> np.ndarray:
    return np.array([chain_fk(robot, i, q[i]) for i in range(4)])


def radial_extension(q: np.ndarray, robot: RobotConfig = CFG.robot) -> float:
    return robot.coxa_m + robot.thigh_m * math.cos(q[1]) + robot.shank_m * math.cos(q[1] + q[2])


lo, hi = KIN.lower_rad, KIN.upper_rad
joint_q = st.tuples(
    st.floats(lo[0, 0], hi[0, 0]),
    st.floats(lo[0, 1], hi[0, 1]),
    st.floats(lo[0, 2], -0.05),  # the IK branch: knee bent with q3 < 0
)
four_q = st.lists(joint_q, min_size=4, max_size=4).map(np.array)


# ---------------------------------------------------------------------------- stance


def test_nominal_stance_has_the_convention_angles():
    q = KIN.nominal_q()
    assert np.allclose(q[:, 0], 0.0, atol=1e-12)  # foot_x == hip_x: the leg points outward
    assert np.allclose(q[:, 1], 0.03, atol=0.01)
    assert np.allclose(q[:, 2], -2.0, atol=0.02)
    assert np.allclose(chain_fk4(q), KIN.nominal_feet(), atol=1e-12)
    r = KIN.ik(KIN.nominal_feet())
    assert r.ok and not r.faults()
    assert r.leg_ok.all()


def test_nominal_feet_follow_the_config_geometry():
    robot = CFG.robot
    feet = KIN.nominal_feet()
    for i in range(4):
        assert feet[i].tolist() == [
            SX[i] * robot.foot_x_m,
            SY[i] * robot.foot_y_m,
            -robot.body_height_m,
        ]


# ---------------------------------------------------------------------------- forward


@settings(max_examples=200, deadline=None)
@given(four_q)
def test_fk_matches_the_rotation_chain(q):
    assert np.allclose(KIN.fk(q), chain_fk4(q), atol=1e-12)
    # the vectorised path gives the same numbers
    assert np.allclose(KIN.fk(q[None, None]), chain_fk4(q)[None, None], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(four_q)
def test_joint_positions_are_the_chain(q):
    pts = KIN.joint_positions(q)
    robot = CFG.robot
    assert np.allclose(pts[:, 3], chain_fk4(q), atol=1e-12)
    assert np.allclose(pts[:, 0], KIN.hips_m)
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=-1)
    assert np.allclose(seg, [robot.coxa_m, robot.thigh_m, robot.shank_m], atol=1e-12)
    assert np.allclose(pts[:, 1, 2], 0.0)  # j2 at hip height


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 3\)"):
        KIN.fk(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="feet_m"):
        KIN.ik(np.zeros(12))
    with pytest.raises(ValueError, match="finite"):
        KIN.ik(np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="finite"):
        KIN.ik(np.full((2, 4, 3), np.inf))


# ---------------------------------------------------------------------------- inverse


@settings(max_examples=300, deadline=None)
@given(four_q)
def test_ik_inverts_fk_at_reachable_points(q):
    for i in range(4):
        assume(radial_extension(q[i]) > 0.01)  # the IK branch: the leg plane points at the foot
    p = chain_fk4(q)
    r = KIN.ik(p)
    assert r.ok, r.faults()
    assert np.allclose(chain_fk4(r.q_rad), p, atol=1e-9)
    assert np.allclose(r.q_rad, q, atol=1e-6)
    assert (r.q_rad[:, 2] <= 0).all()
    assert np.all(r.error_m == 0.0)


@settings(max_examples=100, deadline=None)
@given(st.lists(four_q, min_size=1, max_size=5).map(np.array))
def test_batch_ik_equals_the_per_call_ik(qs):
    p = KIN.fk(qs)
    batch = KIN.ik(p)
    for b in range(len(qs)):
        one = KIN.ik(p[b])
        assert np.allclose(batch.q_rad[b], one.q_rad, atol=1e-12)
        assert (batch.unreachable[b] == one.unreachable).all()
        assert (batch.limited[b] == one.limited).all()
        assert np.allclose(batch.error_m[b], one.error_m, atol=1e-12)


box = st.floats(-0.9, 0.9)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(box, box, box), min_size=4, max_size=4).map(np.array))
def test_any_target_gives_a_reported_solution(p):
    """Arbitrary targets never raise; the solution is inside the limits and the flags and
    error agree with an independent check."""
    robot = CFG.robot
    r = KIN.ik(p)
    assert isinstance(r, IKResult)
    assert np.all(r.q_rad >= KIN.lower_rad) and np.all(r.q_rad <= KIN.upper_rad)
    reached = chain_fk4(r.q_rad)
    dist = np.linalg.norm(reached - p, axis=-1)
    for i in range(4):
        d = p[i] - KIN.hips_m[i]
        r_h = math.hypot(d[0], d[1])
        j2_dist = math.hypot(r_h - robot.coxa_m, d[2])
        outside = not (
            abs(robot.thigh_m - robot.shank_m) <= j2_dist <= robot.thigh_m + robot.shank_m
        )
        assert r.unreachable[i] == outside
        if r.leg_ok[i]:
            assert dist[i] < 1e-9
        else:
            assert r.error_m[i] == pytest.approx(dist[i], abs=1e-12)


def test_unreachable_target_is_flagged_and_the_nearest_point_used():
    far = KIN.nominal_feet()
    far[1] = [0.2, -1.2, -0.25]  # fr far out to the side
    r = KIN_FREE.ik(far)
    assert r.unreachable.tolist() == [False, True, False, False]
    assert not r.ok and r.leg_ok.tolist() == [True, False, True, True]
    assert any(f.startswith("fr:") for f in r.faults())
    # independent nearest point: bounded least squares from several starts
    best = math.inf
    for q0 in ([0.0, 0.0, -0.1], [0.2, -0.5, -1.0], [0.0, 0.5, -2.0]):
        sol = least_squares(lambda q: chain_fk(CFG.robot, 1, q) - far[1], q0)
        best = min(best, float(np.linalg.norm(chain_fk(CFG.robot, 1, sol.x) - far[1])))
    assert r.error_m[1] == pytest.approx(best, abs=1e-6)
    assert r.q_rad[1, 2] == pytest.approx(0.0)  # the leg is stretched towards the target


def test_too_close_target_is_flagged():
    p = KIN.nominal_feet()
    p[0] = KIN.hips_m[0] + [0.0, CFG.robot.coxa_m, -0.01]  # right under the hip pitch joint
    r = KIN.ik(p)
    assert r.unreachable[0] and not r.unreachable[1:].any()
    assert r.limited[0, 2]  # folding the knee completely is also beyond its limit
    assert r.q_rad[0, 2] == KIN.lower_rad[0, 2]


def test_joint_limit_violation_is_clamped_and_flagged():
    p = KIN.nominal_feet()
    p[2] = [-0.2 + 0.3, 0.15 + 0.1, -0.25]  # rl target far forward: yaw beyond +-1 rad
    r = KIN.ik(p)
    assert not r.unreachable.any()
    assert r.limited[2].tolist() == [True, False, False]
    assert r.q_rad[2, 0] == KIN.lower_rad[2, 0]
    assert r.error_m[2] > 0.01
    assert r.leg_ok.tolist() == [True, True, False, True]
    assert r.faults() == [f"rl_hip_yaw: clamped to its limit ({KIN.lower_rad[2, 0]:+.3f} rad)"]
    # the unlimited model reaches it exactly, with the yaw beyond the limit
    free = KIN_FREE.ik(p)
    assert free.ok and free.q_rad[2, 0] < KIN.lower_rad[2, 0]


def test_limits_come_from_the_joint_table():
    joints = tuple(
        dataclasses.replace(j, upper_rad=-2.1) if j.name == "fl_knee" else j
        for j in default_joints()
    )
    kin = LegKinematics(CFG.robot, joints)
    assert kin.upper_rad[0, 2] == -2.1 and kin.upper_rad[1, 2] == KIN.upper_rad[1, 2]
    r = kin.ik(kin.nominal_feet())  # nominal q3 ~ -2.0 is now above fl's limit
    assert r.limited[0].tolist() == [False, False, True] and r.leg_ok[1:].all()
    with pytest.raises(ValueError, match="lacks fr_knee"):
        LegKinematics(CFG.robot, [j for j in default_joints() if j.name != "fr_knee"])


def test_within_limits_and_clamp():
    q = KIN.nominal_q()
    q[3, 1] = 2.0
    ok = KIN.within_limits(q)
    assert ok.sum() == 11 and not ok[3, 1]
    assert KIN.clamp(q)[3, 1] == KIN.upper_rad[3, 1]


def test_foot_on_the_yaw_axis_does_not_crash():
    p = KIN.nominal_feet()
    p[0] = KIN.hips_m[0] + [0.0, 0.0, -0.3]
    r = KIN.ik(p)
    assert np.isfinite(r.q_rad).all()
    assert r.q_rad[0, 0] == 0.0
    assert np.isfinite(KIN.ik(p[None]).q_rad).all()


# ---------------------------------------------------------------------------- symmetry


@settings(max_examples=100, deadline=None)
@given(joint_q)
def test_mirror_symmetry_between_legs(q):
    q = np.array(q)
    mq = q * [-1.0, 1.0, 1.0]  # mirroring reverses the sense of the yaw
    qs = np.array([q, mq, mq, q])
    p = KIN.fk(qs)
    fl = p[0]
    assert np.allclose(p[1], fl * [1, -1, 1], atol=1e-12)  # fr: mirror in y
    assert np.allclose(p[2], fl * [-1, 1, 1], atol=1e-12)  # rl: mirror in x
    assert np.allclose(p[3], fl * [-1, -1, 1], atol=1e-12)  # rr: both
    jac = KIN.jacobian(qs)
    my = np.diag([1.0, -1.0, 1.0])
    mj = np.diag([-1.0, 1.0, 1.0])
    assert np.allclose(jac[1], my @ jac[0] @ mj, atol=1e-12)


def test_mirrored_targets_give_mirrored_angles():
    fl = np.array([0.28, 0.38, -0.22])
    p = np.array([fl, fl * [1, -1, 1], fl * [-1, 1, 1], fl * [-1, -1, 1]])
    q = KIN.ik(p).q_rad
    assert np.allclose(q[1], q[0] * [-1, 1, 1]) and np.allclose(q[2], q[0] * [-1, 1, 1])
    assert np.allclose(q[3], q[0])


# ---------------------------------------------------------------------------- differential


def numeric_jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    jac = np.zeros((4, 3, 3))
    for k in range(3):
        dq = np.zeros((4, 3))
        dq[:, k] = h
        jac[:, :, k] = (chain_fk4(q + dq) - chain_fk4(q - dq)) / (2 * h)
    return jac


@settings(max_examples=100, deadline=None)
@given(four_q)
def test_jacobian_matches_finite_differences(q):
    num = numeric_jacobian(q)
    assert np.allclose(KIN.jacobian(q), num, atol=1e-8)
    assert np.allclose(KIN.jacobian(q[None])[0], num, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(four_q, st.lists(st.floats(-1, 1), min_size=12, max_size=12))
def test_joint_velocities_invert_the_jacobian(q, v):
    jac = numeric_jacobian(q)
    sigma_min = np.linalg.svd(jac, compute_uv=False)[:, -1]
    assume((sigma_min > 0.01).all())
    v = np.array(v).reshape(4, 3)
    exact = np.linalg.solve(jac, v[..., None])[..., 0]
    qd = KIN.joint_velocities(q, v, damping_m=1e-7)
    assert np.allclose(qd, exact, rtol=1e-6, atol=1e-6)
    assert np.allclose(KIN.joint_velocities(q[None], v[None], damping_m=1e-7)[0], qd, atol=1e-8)
    # damped least squares shrinks each singular component by sigma^2 / (sigma^2 + lambda^2)
    lam = 1e-3
    qd = KIN.joint_velocities(q, v, damping_m=lam)
    for i in range(4):
        bound = (lam / sigma_min[i]) ** 2 * np.linalg.norm(exact[i]) + 1e-7
        assert np.linalg.norm(qd[i] - exact[i]) <= bound


def test_joint_velocities_stay_bounded_at_a_singularity():
    q = KIN.nominal_q()
    q[:, 2] = 0.0  # stretched knees: J is singular
    v = np.full((4, 3), 0.1)
    qd = KIN.joint_velocities(q, v, damping_m=1e-3)
    assert np.isfinite(qd).all()
    assert np.abs(qd).max() <= np.linalg.norm(v[0]) / (2 * 1e-3) + 1e-9
    with pytest.raises(ValueError, match="damping"):
        KIN.joint_velocities(q, v, damping_m=0.0)


@settings(max_examples=100, deadline=None)
@given(four_q, st.lists(st.floats(-50, 50), min_size=12, max_size=12))
def test_joint_torques_obey_virtual_work(q, f):
    f = np.array(f).reshape(4, 3)
    tau = KIN.joint_torques(q, f)
    jac = numeric_jacobian(q)
    assert np.allclose(tau, np.einsum("lij,li->lj", jac, f), atol=1e-6)
    assert np.allclose(KIN.joint_torques(q[None], f[None])[0], tau, atol=1e-9)
    qd = np.linspace(-1, 1, 12).reshape(4, 3)
    v = np.einsum("lij,lj->li", jac, qd)
    assert np.sum(tau * qd) == pytest.approx(np.sum(f * v), abs=1e-6)


def test_legs_constant_matches_config():
    assert LEGS == ("fl", "fr", "rl", "rr")
    assert KIN.reach_m == CFG.robot.thigh_m + CFG.robot.shank_m
