"""The MuJoCo plant: model conventions, stance, terrain, disturbances (no CAN here)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim_bus.plant import MODEL_PATH, Plant, quat_to_rpy, rough_heights
from titan_daemon.config import LEGS, Config, load_config
from titan_daemon.control.mass import MassModel
from titan_daemon.control.trot import TrotController

G = 9.81
KP, KD = 150.0, 2.0


def _plant(*overrides: str) -> Plant:
    return Plant(load_config(None, list(overrides)))


def _hold(plant: Plant, q: np.ndarray, kp: float = KP, kd: float = KD) -> None:
    plant.set_drive([kp] * 12, [kd] * 12, [kp * x for x in q])


def _stance(plant: Plant) -> np.ndarray:
    r = plant.cfg.robot
    return plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)


def _pose_free(plant: Plant, q: np.ndarray) -> None:
    """Body at the origin, level, joints at q (ankles parallel), kinematics only."""
    m, d = plant.model, plant.data
    d.qpos[:] = 0
    d.qpos[3] = 1.0
    d.qpos[plant.qpos_adr] = q
    for leg in LEGS:
        d.qpos[m.joint(f"{leg}_ankle").qposadr[0]] = -(
            d.qpos[m.joint(f"{leg}_hip_pitch").qposadr[0]]
            + d.qpos[m.joint(f"{leg}_knee").qposadr[0]]
        )
    mujoco.mj_kinematics(m, d)


def _sole_gaps(plant: Plant) -> np.ndarray:
    """Gap between each sole contact sphere and the terrain right below it."""
    m, d = plant.model, plant.data
    out = []
    for g in range(m.ngeom):
        if m.geom(g).name.endswith(("_sole_1", "_sole_2", "_sole_3", "_sole_4")):
            p = d.geom_xpos[g]
            out.append(p[2] - m.geom_size[g, 0] - plant.terrain_height(p[0], p[1]))
    assert len(out) == 16
    return np.array(out)


def test_model_is_a_19_kg_12_joint_quadruped_matching_the_config_defaults():
    cfg = Config()
    plant = Plant(cfg)
    m = plant.model
    assert m.nu == 12
    assert [m.actuator(i).name for i in range(12)] == [j.name for j in cfg.joints]
    assert sum(m.body_mass) == pytest.approx(cfg.robot.total_mass_kg, abs=1e-9)
    assert m.body("torso").mass[0] == pytest.approx(cfg.robot.body_mass_kg)
    for leg in LEGS:
        g = plant.legs[LEGS.index(leg)]
        assert (g.hip_x_m, g.hip_y_m) == pytest.approx((cfg.robot.hip_x_m, cfg.robot.hip_y_m))
        assert (g.coxa_m, g.thigh_m, g.shank_m) == pytest.approx(
            (cfg.robot.coxa_m, cfg.robot.thigh_m, cfg.robot.shank_m)
        )
    assert MODEL_PATH.name == "titan8.xml" and MODEL_PATH.is_file()
    assert m.opt.timestep == cfg.sim.physics_dt_s


@pytest.mark.parametrize("leg", LEGS)
def test_joint_axes_and_zero_angles_follow_the_conventions(leg):
    """Positions computed by MuJoCo equal the conventions' closed form for random angles."""
    plant = _plant()
    m, d = plant.model, plant.data
    i = LEGS.index(leg)
    geo = plant.legs[i]
    sx, sy = geo.sx, geo.sy
    rng = np.random.default_rng(i)
    for _ in range(20):
        q = np.zeros(12)
        q1, q2, q3 = rng.uniform(-0.9, 0.9), rng.uniform(-1.0, 1.4), rng.uniform(-2.5, 0.1)
        q[3 * i : 3 * i + 3] = q1, q2, q3
        _pose_free(plant, q)
        u = np.array([-sy * math.sin(q1), sy * math.cos(q1), 0.0])  # Rz(q1) @ (0, sy, 0)
        z = np.array([0.0, 0.0, 1.0])
        hip = np.array([sx * 0.20, sy * 0.15, 0.0])
        j2 = hip + 0.06 * u
        j3 = j2 + 0.25 * (math.cos(q2) * u + math.sin(q2) * z)
        sole = j3 + 0.28 * (math.cos(q2 + q3) * u + math.sin(q2 + q3) * z)
        np.testing.assert_allclose(d.xpos[m.body(f"{leg}_thigh").id], j2, atol=1e-9)
        np.testing.assert_allclose(d.xpos[m.body(f"{leg}_shank").id], j3, atol=1e-9)
        np.testing.assert_allclose(d.site_xpos[m.site(f"{leg}_sole").id], sole, atol=1e-9)


@pytest.mark.parametrize("leg", LEGS)
def test_positive_angles_move_the_foot_as_the_conventions_say(leg):
    plant = _plant()
    i = LEGS.index(leg)
    geo = plant.legs[i]
    sole = plant.model.site(f"{leg}_sole").id
    q0 = _stance(plant)

    def foot(dq: np.ndarray) -> np.ndarray:
        _pose_free(plant, q0 + dq)
        return plant.data.site_xpos[sole].copy()

    base = foot(np.zeros(12))
    e = np.zeros(12)
    e[3 * i + 1] = 0.01
    assert foot(e)[2] > base[2] + 1e-3  # q2 up raises the foot
    e = np.zeros(12)
    e[3 * i] = 0.01
    moved = foot(e) - base
    radial = base - np.array([geo.sx * geo.hip_x_m, geo.sy * geo.hip_y_m, 0.0])
    assert np.cross(radial, moved)[2] > 0  # q1 positive: counter-clockwise seen from above
    # q3 positive turns the shank towards +z in the leg plane (its elevation grows)
    shank_pos = plant.model.body(f"{leg}_shank").id
    e = np.zeros(12)
    e[3 * i + 2] = 0.01

    def shank_elevation(dq: np.ndarray) -> float:
        s = foot(dq) - plant.data.xpos[shank_pos]
        return math.atan2(s[2], geo.sy * s[1])  # angle from u = (0, sy, 0) towards +z

    assert shank_elevation(e) > shank_elevation(np.zeros(12))


def test_stance_pose_puts_the_soles_at_the_nominal_stance_with_the_documented_angles():
    cfg = Config()
    plant = Plant(cfg)
    q = _stance(plant)
    r = cfg.robot
    _pose_free(plant, q)
    for i, leg in enumerate(LEGS):
        g = plant.legs[i]
        p = plant.data.site_xpos[plant.model.site(f"{leg}_sole").id]
        np.testing.assert_allclose(
            p, [g.sx * r.foot_x_m, g.sy * r.foot_y_m, -r.body_height_m], atol=1e-9
        )
        q1, q2, q3 = q[3 * i : 3 * i + 3]
        assert q1 == pytest.approx(0.0, abs=1e-12)
        assert q2 == pytest.approx(0.03, abs=0.01)
        assert q3 == pytest.approx(-2.0, abs=0.02)


def test_support_diagonal_of_the_stance_is_about_30_deg_from_the_lateral_axis():
    plant = _plant()
    t = plant.truth()
    fl, rr = t.foot_pos_m[LEGS.index("fl")], t.foot_pos_m[LEGS.index("rr")]
    d = fl - rr
    assert math.degrees(math.atan2(abs(d[0]), abs(d[1]))) == pytest.approx(29.7, abs=0.5)


def test_pd_at_the_stance_holds_height_and_attitude_and_the_soles_carry_the_weight():
    plant = _plant()
    _hold(plant, _stance(plant))
    plant.step(1500)
    t = plant.truth()
    assert t.body_pos_m[2] == pytest.approx(0.25, abs=0.012)  # PD compliance sags a little
    assert np.degrees(np.abs(t.body_rpy_rad[:2])).max() < 0.05
    assert t.foot_contact.all()
    mass = float(sum(plant.model.body_mass))
    assert t.foot_force_n[:, 2].sum() == pytest.approx(mass * G, rel=0.01)
    np.testing.assert_allclose(t.foot_force_n[:, 2], mass * G / 4, rtol=0.02)  # symmetric
    assert np.abs(t.foot_height_m).max() < 0.002
    assert np.abs(t.body_linvel_mps).max() < 1e-3


def _sole_forces_by_mj_contact_force(plant: Plant) -> np.ndarray:
    """The reference: MuJoCo's mj_contactForce per contact, summed per leg (world frame,
    force of the terrain on the sole)."""
    m, d = plant.model, plant.data
    legs = {m.body(f"{leg}_foot").id: i for i, leg in enumerate(LEGS)}
    terrain = set(np.flatnonzero(m.geom_group == 0).tolist())
    out = np.zeros((4, 3))
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if b1 in legs and c.geom2 in terrain:
            leg, sign = legs[b1], -1.0  # the contact force acts on geom2 from geom1
        elif b2 in legs and c.geom1 in terrain:
            leg, sign = legs[b2], 1.0
        else:
            continue
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        out[leg] += sign * (c.frame.reshape(3, 3).T @ f6[:3])
    return out


def test_sole_forces_equal_mujocos_contact_forces_under_a_sideways_push():
    plant = _plant("sim.push_time_s=0.3", "sim.push_duration_s=0.4", "sim.push_force_n=[40, 60, 0]")
    _hold(plant, _stance(plant))
    tangential = 0.0
    for _ in range(12):
        plant.step(50)
        got, want = plant.truth().foot_force_n, _sole_forces_by_mj_contact_force(plant)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
        tangential = max(tangential, float(np.abs(got[:, :2]).max()))
    assert tangential > 5.0  # friction carried the push: the frames and signs mattered
    light = plant.truth(forces=False)  # the metrics' call: same state, no force work
    assert np.isnan(light.foot_force_n).all()
    np.testing.assert_array_equal(light.foot_contact, plant.truth().foot_contact)
    np.testing.assert_array_equal(light.foot_pos_m, plant.truth().foot_pos_m)


def test_soles_stay_parallel_to_the_body():
    plant = _plant()
    q = _stance(plant)
    q[1] += 0.3  # fl thigh up
    q[2] -= 0.3
    _hold(plant, q)
    plant.step(400)
    m, d = plant.model, plant.data
    zt = d.xmat[m.body("torso").id].reshape(3, 3)[:, 2]
    for leg in LEGS:
        zf = d.xmat[m.body(f"{leg}_foot").id].reshape(3, 3)[:, 2]
        assert float(zf @ zt) == pytest.approx(1.0, abs=1e-4)


def test_torque_is_limited_to_the_actuator_peak_torque():
    plant = _plant("actuator.peak_torque_nm=5.0", "actuator.continuous_torque_nm=5.0")
    plant.set_drive([0.0] * 12, [0.0] * 12, [100.0] * 12)
    mujoco.mj_forward(plant.model, plant.data)
    _, _, tau = plant.joint_state()
    np.testing.assert_allclose(tau, 5.0)
    # the protocol's quantisation range is no limit of the plant
    wide = _plant("actuator.t_max_nm=36.0", "actuator.t_min_nm=-36.0")
    wide.set_drive([0.0] * 12, [0.0] * 12, [100.0] * 12)
    mujoco.mj_forward(wide.model, wide.data)
    np.testing.assert_allclose(wide.joint_state()[2], 18.0)


def test_step_terrain_has_the_configured_height_position_and_lean():
    h, x0, lean, length, width, yc = 0.04, 0.3, 6.0, 0.3, 0.2, -0.35
    plant = _plant(
        "sim.terrain=step",
        f"sim.step_height_m={h}",
        f"sim.step_x_m={x0}",
        f"sim.step_lean_deg={lean}",
        f"sim.step_length_m={length}",
        f"sim.step_width_m={width}",
        f"sim.step_y_m={yc}",
    )
    xc = x0 + length / 2
    for dy in (-0.06, 0.0, 0.05):
        assert plant.terrain_height(xc, yc + dy) == pytest.approx(
            h + dy * math.tan(math.radians(lean)), abs=1e-4
        )
    assert plant.terrain_height(x0 - 0.01, yc) == pytest.approx(0.0, abs=1e-9)
    assert plant.terrain_height(x0 + 0.01, yc) > 0.03
    assert plant.terrain_height(xc, 0.35) == pytest.approx(0.0, abs=1e-9)  # left side flat


def test_rough_terrain_is_reproducible_from_its_seed_and_bounded():
    a = rough_heights(3, 0.02, 50, 60)
    np.testing.assert_array_equal(a, rough_heights(3, 0.02, 50, 60))
    assert not np.array_equal(a, rough_heights(4, 0.02, 50, 60))
    assert np.abs(a).max() == pytest.approx(0.02)
    p1 = _plant("sim.terrain=rough", "sim.seed=3", "sim.rough_amplitude_m=0.02")
    p2 = _plant("sim.terrain=rough", "sim.seed=3", "sim.rough_amplitude_m=0.02")
    p3 = _plant("sim.terrain=rough", "sim.seed=4", "sim.rough_amplitude_m=0.02")
    pts = [(x, y) for x in np.linspace(-1, 1, 7) for y in np.linspace(-0.8, 0.8, 5)]
    h1 = np.array([p1.terrain_height(x, y) for x, y in pts])
    h2 = np.array([p2.terrain_height(x, y) for x, y in pts])
    h3 = np.array([p3.terrain_height(x, y) for x, y in pts])
    np.testing.assert_array_equal(h1, h2)
    assert np.abs(h1 - h3).max() > 1e-3
    assert np.abs(h1).max() <= 0.02 + 1e-6 and np.ptp(h1) > 0.005
    # the start pose rests on the ground: the lowest contact point touches, none is buried
    gaps = _sole_gaps(p1)
    assert gaps.min() == pytest.approx(0.0, abs=1e-6)


def test_push_changes_the_momentum_by_its_impulse():
    """A free-flying robot (no contact): d(momentum) = (F + m g) T."""
    force, dur = np.array([30.0, -20.0, 10.0]), 0.05
    plant = _plant(
        "sim.push_time_s=0.02",
        f"sim.push_duration_s={dur}",
        f"sim.push_force_n=[{force[0]}, {force[1]}, {force[2]}]",
    )
    plant.data.qpos[2] += 2.0
    mujoco.mj_forward(plant.model, plant.data)
    mass = float(sum(plant.model.body_mass))
    plant.step(200)
    m, d = plant.model, plant.data
    mujoco.mj_forward(m, d)  # velocities of the current state (mj_step leaves them one behind)
    mujoco.mj_subtreeVel(m, d)
    momentum = mass * d.subtree_linvel[m.body("torso").id]
    expected = force * dur + mass * np.array([0.0, 0.0, -G]) * plant.t_s
    np.testing.assert_allclose(momentum, expected, atol=0.02 * np.abs(force * dur).max())
    assert not plant.truth().foot_contact.any()


@pytest.mark.parametrize(("axis_deg", "index"), [(0.0, 0), (90.0, 1)])
def test_initial_tilt_rotates_the_body_about_the_given_horizontal_axis(axis_deg, index):
    plant = _plant("sim.initial_tilt_deg=6", f"sim.tilt_axis_deg={axis_deg}")
    rpy = np.degrees(quat_to_rpy(plant.data.qpos[3:7]))
    assert rpy[index] == pytest.approx(6.0, abs=1e-9)
    assert abs(rpy[1 - index]) < 1e-9
    assert _sole_gaps(plant).min() == pytest.approx(0.0, abs=1e-6)  # the lowest one touches


def test_sit_pose_rests_the_body_and_the_soles_on_the_ground():
    plant = _plant("sim.initial_pose=sit")
    half = plant.cfg.robot.body_thickness_m / 2
    assert plant.truth().body_pos_m[2] == pytest.approx(half, abs=1e-6)
    assert _sole_gaps(plant).max() == pytest.approx(0.0, abs=1e-6)
    plant.step(500)  # unpowered joints: nothing left to fall
    t = plant.truth()
    assert t.body_pos_m[2] == pytest.approx(half, abs=0.003)
    assert t.foot_contact.all()


def test_quat_to_rpy_matches_mujoco_rotation_matrices():
    rng = np.random.default_rng(0)
    for _ in range(50):
        roll, pitch, yaw = rng.uniform(-1, 1, 3)
        # R = Rz(yaw) Ry(pitch) Rx(roll), built by multiplying MuJoCo axis-angle quats
        qz, qy, qx, qyx, q = (np.zeros(4) for _ in range(5))
        mujoco.mju_axisAngle2Quat(qz, [0, 0, 1], yaw)
        mujoco.mju_axisAngle2Quat(qy, [0, 1, 0], pitch)
        mujoco.mju_axisAngle2Quat(qx, [1, 0, 0], roll)
        mujoco.mju_mulQuat(qyx, qy, qx)
        mujoco.mju_mulQuat(q, qz, qyx)
        np.testing.assert_allclose(quat_to_rpy(q), [roll, pitch, yaw], atol=1e-12)


def test_a_payload_adds_its_mass_where_it_is_fixed():
    """sim.payload_kg at sim.payload_offset_m (body frame): the plant's mass grows by it and
    the robot's centre of mass moves by m * offset / total, which the controller's model
    does not know."""
    bare = _plant()
    loaded = _plant("sim.payload_kg=2.0", "sim.payload_offset_m=[0.0, 0.15, 0.06]")
    m0 = float(mujoco.mj_getTotalmass(bare.model))
    m1 = float(mujoco.mj_getTotalmass(loaded.model))
    assert m1 == pytest.approx(m0 + 2.0)
    for p in (bare, loaded):
        mujoco.mj_forward(p.model, p.data)
    c0 = bare.truth(forces=False).com_pos_m
    c1 = loaded.truth(forces=False).com_pos_m
    np.testing.assert_allclose(c1[:2] - c0[:2], [0.0, 2.0 * 0.15 / m1], atol=2e-3)
    assert loaded.model.geom("payload").contype == 0  # touches nothing


@pytest.mark.timeout(30)
@pytest.mark.parametrize("scale", [1.0, 1.15])
def test_mass_scale_scales_the_plants_masses_not_the_payload_nor_the_controllers(scale):
    """sim.mass_scale: every robot body's mass and inertia times it (the centres of mass
    stay), the payload as it is, and the controller's mass model that of [robot]."""
    ref = _plant("sim.payload_kg=2.0").model
    cfg = load_config(None, [f"sim.mass_scale={scale}", "sim.payload_kg=2.0"])
    m = Plant(cfg).model
    torso = m.body("torso").id
    robot = [b for b in range(m.nbody) if m.body_rootid[b] == torso and m.body(b).name != "payload"]
    assert len(robot) == 17  # the torso and 4 x (coxa, thigh, shank, foot)
    total = float(np.sum(m.body_mass[robot]))
    assert total == pytest.approx(scale * cfg.robot.total_mass_kg, rel=1e-9)
    np.testing.assert_allclose(m.body_mass[robot], scale * ref.body_mass[robot], rtol=1e-9)
    np.testing.assert_allclose(m.body_inertia[robot], scale * ref.body_inertia[robot], rtol=1e-9)
    np.testing.assert_allclose(m.body_ipos, ref.body_ipos, atol=1e-12)
    assert m.body("payload").mass[0] == 2.0
    assert cfg.robot == Config().robot
    planned, known = TrotController(cfg).mass, MassModel(Config().robot)
    assert (planned.body_kg, planned.total_kg) == (known.body_kg, known.total_kg)
    np.testing.assert_array_equal(planned.link_kg, known.link_kg)
