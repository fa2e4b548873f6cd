"""The MuJoCo plant: a TITAN-VIII-like quadruped on configurable terrain.

The plant knows physics only: joints driven by a PD-plus-offset law per joint
(``force = offset - kp*q - kd*qd``, clamped to the joint's torque range) that the
emulated joint controllers in :mod:`sim_bus.nodes` set from the MIT commands they
receive, disturbances (a push, an initial tilt) and the true state.

All angles are model joint angles (the conventions of titan_daemon.control.kinematics); the
mapping to motor angles (direction, offset) belongs to the emulated nodes.
The model is ``sim_bus/models/titan8.xml``; terrain, timestep, torque ranges, a payload
and a scale of the robot's masses (a model error) are set at load time from the config.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from titan_daemon.config import LEGS, Config, SimConfig

__all__ = [
    "JOINTS_PER_LEG",
    "MODEL_PATH",
    "TERRAIN_GROUP",
    "LegGeometry",
    "Plant",
    "PlantTruth",
    "build_model",
    "quat_to_rpy",
    "rough_heights",
    "rpy_of_quat",
]

JOINTS_PER_LEG = ("hip_yaw", "hip_pitch", "knee")
MODEL_PATH = Path(str(resources.files("sim_bus") / "models" / "titan8.xml"))
TERRAIN_GROUP = 0
"""Geom group of terrain geoms (rays for foot heights see only this group)."""

# Rough ground: grid spacing and extent (approximations; a few steps of walking).
_ROUGH_CELL_M = 0.04
_ROUGH_HALF_X_M = 3.0
_ROUGH_HALF_Y_M = 2.0


@dataclass(frozen=True)
class LegGeometry:
    """A leg's geometry as read from the compiled plant model (model frame, m)."""

    sx: int
    sy: int
    hip_x_m: float
    hip_y_m: float
    coxa_m: float
    thigh_m: float
    shank_m: float

    def ik(self, foot_body: np.ndarray) -> tuple[float, float, float]:
        """Joint angles (q1, q2, q3) placing the sole point at ``foot_body`` (body frame),
        knee up (q3 < 0). Raises ValueError when out of reach."""
        hx, hy = self.sx * self.hip_x_m, self.sy * self.hip_y_m
        dx, dy, dz = foot_body[0] - hx, foot_body[1] - hy, foot_body[2]
        # u = Rz(q1) (0, sy, 0) = (-sy sin q1, sy cos q1, 0) points at the foot.
        q1 = math.atan2(-self.sy * dx, self.sy * dy)
        r = math.hypot(dx, dy) - self.coxa_m
        d2 = r * r + dz * dz
        c3 = (d2 - self.thigh_m**2 - self.shank_m**2) / (2 * self.thigh_m * self.shank_m)
        if not -1.0 <= c3 <= 1.0:
            raise ValueError(f"foot {foot_body} out of reach")
        q3 = -math.acos(c3)
        q2 = math.atan2(dz, r) - math.atan2(
            self.shank_m * math.sin(q3), self.thigh_m + self.shank_m * math.cos(q3)
        )
        return q1, q2, q3


@dataclass(frozen=True)
class PlantTruth:
    """The plant's true state at time ``t_s`` (copies; world frame unless noted).

    Joint arrays are in config joint order (``Config.joints``), model angles.
    Leg arrays are in leg order fl, fr, rl, rr.
    """

    t_s: float
    body_pos_m: np.ndarray  # (3,) body centre
    body_quat: np.ndarray  # (4,) w, x, y, z: body to world
    body_rpy_rad: np.ndarray  # (3,) roll, pitch, yaw (z-y-x Euler)
    body_linvel_mps: np.ndarray  # (3,) world frame
    body_angvel_radps: np.ndarray  # (3,) body frame (what a gyro measures)
    com_pos_m: np.ndarray  # (3,) centre of mass of the whole robot
    q_rad: np.ndarray  # (12,)
    qd_radps: np.ndarray  # (12,)
    tau_nm: np.ndarray  # (12,) actuator torque applied (after the torque limit)
    foot_pos_m: np.ndarray  # (4, 3) sole points
    foot_height_m: np.ndarray  # (4,) sole point above the terrain below it
    foot_contact: np.ndarray  # (4,) bool: the sole touches the terrain
    foot_force_n: np.ndarray  # (4, 3) contact force of the terrain on each sole (NaN: not asked)


def rpy_of_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (z-y-x Euler: R = Rz(yaw) Ry(pitch) Rx(roll)) of a unit quaternion."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_to_rpy(q: Sequence[float]) -> np.ndarray:
    """:func:`rpy_of_quat` of a (w, x, y, z) array, as an array."""
    w, x, y, z = (float(v) for v in q)
    return np.array(rpy_of_quat(w, x, y, z))


def rough_heights(seed: int, amplitude_m: float, nrow: int, ncol: int) -> np.ndarray:
    """A smooth random height grid in [-amplitude, +amplitude] (rows along y), from a seed."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(-1.0, 1.0, size=(nrow, ncol))
    for _ in range(2):  # two box-blur passes: bumps of a few cells, no spikes
        p = np.pad(h, 1, mode="edge")
        h = sum(
            p[1 + i : 1 + i + nrow, 1 + j : 1 + j + ncol] for i in (-1, 0, 1) for j in (-1, 0, 1)
        )
        h = h / 9.0
    peak = float(np.max(np.abs(h)))
    return h * (amplitude_m / peak) if peak > 0 else h


def build_model(cfg: Config) -> mujoco.MjModel:
    """Compile the plant model with the config's timestep, terrain, actuator torque limits,
    payload and mass scale."""
    sim = cfg.sim
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    spec.option.timestep = sim.physics_dt_s
    for j in cfg.joints:
        r = cfg.joint_ranges(j)
        # the actuator's physical limit, not the protocol's quantisation range
        spec.actuator(j.name).forcerange = [-r.peak_torque_nm, r.peak_torque_nm]
    if sim.mass_scale != 1.0:  # before the payload and the terrain: the robot's bodies only
        _scale_masses(spec, sim.mass_scale)
    if sim.terrain == "step":
        _add_step(spec, sim)
    elif sim.terrain == "rough":
        _add_rough(spec, sim)
    if sim.payload_kg > 0:
        _add_payload(spec, sim)
    return spec.compile()


def _scale_masses(spec: mujoco.MjSpec, scale: float) -> None:
    """Every robot body's mass and inertia times ``scale`` (sim.mass_scale), its centre of
    mass where it was: a plant heavier or lighter than the [robot] masses the controller
    plans with. A body's inertia is its <inertial> or, without one, its geoms' (each from
    its mass or else its density); both are scaled, so either way it scales by ``scale``."""
    torso = spec.body("torso")
    for body in (torso, *torso.find_all(mujoco.mjtObj.mjOBJ_BODY)):
        if body.explicitinertial:
            body.mass = scale * body.mass
            body.inertia = scale * np.asarray(body.inertia)
            if not math.isnan(body.fullinertia[0]):
                body.fullinertia = scale * np.asarray(body.fullinertia)
        for geom in body.geoms:
            if math.isnan(geom.mass):
                geom.density = scale * geom.density
            else:
                geom.mass = scale * geom.mass


def _add_payload(spec: mujoco.MjSpec, sim: SimConfig) -> None:
    """A 4 cm box of payload_kg fixed to the torso at payload_offset_m, touching nothing: a
    mass and a centre-of-mass shift the controller's model does not have."""
    body = spec.body("torso").add_body(name="payload")
    body.pos = list(sim.payload_offset_m)
    body.add_geom(
        name="payload",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.02, 0.02, 0.02],
        mass=sim.payload_kg,
        contype=0,
        conaffinity=0,
        rgba=[0.8, 0.2, 0.2, 1.0],
    )


def _add_step(spec: mujoco.MjSpec, sim: SimConfig) -> None:
    """A box step whose top passes through height step_height_m at its centre line and
    leans by step_lean_deg about x (Fig. 23: an unknown leaning step under a right leg)."""
    body = spec.worldbody.add_body(name="step")
    body.pos = [sim.step_x_m + sim.step_length_m / 2, sim.step_y_m, sim.step_height_m]
    lean = math.radians(sim.step_lean_deg)
    body.quat = [math.cos(lean / 2), math.sin(lean / 2), 0.0, 0.0]
    depth = 0.5 * sim.step_height_m + 0.05  # reaches below the ground at any lean
    body.add_geom(
        name="step",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[sim.step_length_m / 2, sim.step_width_m / 2, depth],
        pos=[0.0, 0.0, -depth],
        contype=0,
        conaffinity=1,
        group=TERRAIN_GROUP,
        friction=[0.5, 0.005, 0.0001],
        rgba=[0.6, 0.45, 0.3, 1.0],
    )


def _rough_grid() -> tuple[int, int]:
    return int(2 * _ROUGH_HALF_Y_M / _ROUGH_CELL_M) + 1, int(
        2 * _ROUGH_HALF_X_M / _ROUGH_CELL_M
    ) + 1


def _add_rough(spec: mujoco.MjSpec, sim: SimConfig) -> None:
    """Replace the floor by a heightfield spanning [-A, +A] around z = 0."""
    spec.delete(spec.geom("floor"))
    nrow, ncol = _rough_grid()
    amp = max(sim.rough_amplitude_m, 1e-4)
    hfield = spec.add_hfield(
        name="rough", nrow=nrow, ncol=ncol, size=[_ROUGH_HALF_X_M, _ROUGH_HALF_Y_M, 2 * amp, 0.05]
    )
    hfield.userdata = _rough_hfield_data(sim).ravel().tolist()
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="rough",
        pos=[0.0, 0.0, -amp],
        contype=0,
        conaffinity=1,
        group=TERRAIN_GROUP,
        friction=[0.5, 0.005, 0.0001],
        rgba=[0.55, 0.6, 0.55, 1.0],
    )


def _rough_hfield_data(sim: SimConfig) -> np.ndarray:
    nrow, ncol = _rough_grid()
    amp = max(sim.rough_amplitude_m, 1e-4)
    h = rough_heights(sim.seed, sim.rough_amplitude_m, nrow, ncol)
    return (h + amp) / (2 * amp)  # MuJoCo wants [0, 1] scaled by size[2]


class _Scatter:
    """``view[:] = values`` for actuators not in config order (column col of rows)."""

    def __init__(self, array: np.ndarray, rows: np.ndarray, col: int | None = None) -> None:
        self.array, self.rows, self.col = array, rows, col

    def __setitem__(self, _key: object, values: Sequence[float]) -> None:
        if self.col is None:
            self.array[self.rows] = values
        else:
            self.array[self.rows, self.col] = values


class Plant:
    """The MuJoCo model and data, stepped in whole physics steps.

    Joint drive: :meth:`set_drive` sets per joint ``force = offset - kp*q - kd*qd``
    (model joint space, N m), evaluated by MuJoCo at every physics step and clamped to
    the joint's torque range. Pushes are applied as a world-frame force at the body's
    centre of mass during their window.
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.model = build_model(cfg)
        self.data = mujoco.MjData(self.model)
        self.dt_s = float(self.model.opt.timestep)
        m = self.model
        names = [j.name for j in cfg.joints]
        self.joint_names = tuple(names)
        self._qadr = np.array([m.joint(n).qposadr[0] for n in names])
        self._vadr = np.array([m.joint(n).dofadr[0] for n in names])
        self._act = np.array([m.actuator(n).id for n in names])
        identity = np.array_equal(self._act, np.arange(len(names))) and m.nu == len(names)
        # a slice when actuators are in config order (the default): cheaper than indexing
        self._act_index: slice | np.ndarray = slice(0, m.nu) if identity else self._act
        if identity:  # writable views into the model and data
            self._bias_kp = m.actuator_biasprm[:, 1]
            self._bias_kd = m.actuator_biasprm[:, 2]
        else:
            self._bias_kp = _Scatter(m.actuator_biasprm, self._act, 1)
            self._bias_kd = _Scatter(m.actuator_biasprm, self._act, 2)
        self._ctrl = self.data.ctrl if identity else _Scatter(self.data.ctrl, self._act)
        self.qpos_adr = self._qadr.tolist()
        self.qvel_adr = self._vadr.tolist()
        self.act_adr = self._act.tolist()
        self._torso = m.body("torso").id
        self._sole_site = np.array([m.site(f"{leg}_sole").id for leg in LEGS])
        self._root_body = m.body("torso").id
        # geom -> leg index for the sole contact points (-1: not a sole)
        self._geom_leg = np.full(m.ngeom, -1, dtype=int)
        for i, leg in enumerate(LEGS):
            foot = m.body(f"{leg}_foot").id
            self._geom_leg[m.geom_bodyid == foot] = i
        self._flat = cfg.sim.terrain == "flat"  # the floor plane at z = 0: no ray casts
        self._terrain_geom = np.zeros(m.ngeom, dtype=bool)
        self._terrain_geom[m.geom_group == TERRAIN_GROUP] = True
        self._ray_groups = np.zeros(6, dtype=np.uint8)
        self._ray_groups[TERRAIN_GROUP] = 1
        self.legs = tuple(self._leg_geometry(leg) for leg in LEGS)
        self.steps = 0
        self._pushes: list[tuple[int, int, np.ndarray]] = []  # (start step, end step, force)
        self._push_active: np.ndarray | None = None
        self._f6 = np.zeros(6)
        self._ray_geom = np.zeros(1, dtype=np.int32)
        self.reset()

    # ------------------------------------------------------------------ setup

    def _leg_geometry(self, leg: str) -> LegGeometry:
        m = self.model
        hip = m.body(f"{leg}_coxa").pos
        coxa = float(np.linalg.norm(m.body(f"{leg}_thigh").pos))
        thigh = float(np.linalg.norm(m.body(f"{leg}_shank").pos))
        shank = float(np.linalg.norm(m.body(f"{leg}_foot").pos))
        return LegGeometry(
            sx=1 if hip[0] > 0 else -1,
            sy=1 if hip[1] > 0 else -1,
            hip_x_m=abs(float(hip[0])),
            hip_y_m=abs(float(hip[1])),
            coxa_m=coxa,
            thigh_m=thigh,
            shank_m=shank,
        )

    def stance_q(self, foot_x_m: float, foot_y_m: float, height_m: float) -> np.ndarray:
        """Joint angles (config joint order) placing each sole at (±foot_x, ±foot_y, -height)
        in the body frame, by this plant's own geometry."""
        q = np.zeros(len(self.joint_names))
        for i, leg in enumerate(LEGS):
            g = self.legs[i]
            qs = g.ik(np.array([g.sx * foot_x_m, g.sy * foot_y_m, -height_m]))
            for k, jn in enumerate(JOINTS_PER_LEG):
                q[self.joint_names.index(f"{leg}_{jn}")] = qs[k]
        return q

    def tilt_rigidly(self, point: np.ndarray, axis: np.ndarray, angle_rad: float) -> None:
        """Turn the whole robot rigidly by angle_rad (right-handed) about the line through
        ``point`` along ``axis`` (world), then lower it onto its lowest sole point, at rest:
        a release from an initial tilt about a support line."""
        m, d = self.model, self.data
        u = np.asarray(axis, float) / np.linalg.norm(axis)
        rot = np.zeros(4)
        mujoco.mju_axisAngle2Quat(rot, u, angle_rad)
        rmat = np.zeros(9)
        mujoco.mju_quat2Mat(rmat, rot)
        d.qpos[0:3] = point + rmat.reshape(3, 3) @ (d.qpos[0:3] - point)
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, rot, d.qpos[3:7].copy())
        d.qpos[3:7] = quat
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(m, d)
        soles = np.flatnonzero((self._geom_leg >= 0) & (m.geom_contype != 0))  # the pads
        d.qpos[2] -= min(d.geom_xpos[g][2] - m.geom_size[g, 0] for g in soles)
        mujoco.mj_forward(m, d)

    def reset(self) -> None:
        """Initial state from the config: the stance (or sitting) pose, resting on the
        terrain, tilted by sim.initial_tilt_deg about the horizontal axis sim.tilt_axis_deg."""
        m, d, sim, robot = self.model, self.data, self.cfg.sim, self.cfg.robot
        mujoco.mj_resetData(m, d)
        self.steps = 0
        height = robot.body_height_m if sim.initial_pose == "stand" else sim.sit_height_m
        q = self.stance_q(robot.foot_x_m, robot.foot_y_m, height)
        d.qpos[self._qadr] = q
        for leg in LEGS:  # ankles keep the sole parallel to the body
            a = m.joint(f"{leg}_ankle").qposadr[0]
            d.qpos[a] = -(
                d.qpos[m.joint(f"{leg}_hip_pitch").qposadr[0]]
                + d.qpos[m.joint(f"{leg}_knee").qposadr[0]]
            )
        tilt = math.radians(sim.initial_tilt_deg)
        axis = math.radians(sim.tilt_axis_deg)
        quat = np.array(
            [
                math.cos(tilt / 2),
                math.sin(tilt / 2) * math.cos(axis),
                math.sin(tilt / 2) * math.sin(axis),
                0.0,
            ]
        )
        d.qpos[0:3] = [0.0, 0.0, 1.0]
        d.qpos[3:7] = quat
        mujoco.mj_kinematics(m, d)
        # Drop the robot so its lowest contact point touches the terrain below it.
        gap = math.inf
        for gid in np.flatnonzero((self._geom_leg >= 0) & (self.model.geom_contype != 0)):
            p = d.geom_xpos[gid]
            r = float(m.geom_size[gid, 0])
            gap = min(gap, p[2] - r - self._terrain_height(p))
        body_bottom = d.xpos[self._torso][2] - 0.5 * robot.body_thickness_m
        if sim.initial_pose == "sit":  # the body rests on the ground, feet just touch
            gap = min(gap, body_bottom - self._terrain_height(d.xpos[self._torso]))
        d.qpos[2] -= gap
        self._pushes = []
        if sim.push_time_s >= 0 and sim.push_duration_s > 0:
            self.schedule_push(
                np.asarray(sim.push_force_n, float), sim.push_duration_s, sim.push_time_s
            )
        self._push_active = None
        d.xfrc_applied[:] = 0.0
        zeros = [0.0] * len(self.joint_names)
        self.set_drive(zeros, zeros, zeros)
        mujoco.mj_forward(m, d)

    def terrain_height(self, x_m: float, y_m: float) -> float:
        """Height of the terrain at world (x, y) [m] (0 where there is none)."""
        return self._terrain_height(np.array([x_m, y_m, 0.0]))

    def _terrain_height(self, p: np.ndarray) -> float:
        """Height of the terrain below the world point p (ray cast down from 1 m above)."""
        top = np.array([p[0], p[1], 1.0])
        dist = mujoco.mj_ray(
            self.model,
            self.data,
            top,
            np.array([0.0, 0.0, -1.0]),
            self._ray_groups,
            1,
            -1,
            self._ray_geom,
        )
        return 1.0 - dist if dist >= 0 else 0.0

    # ------------------------------------------------------------------ drive

    def set_drive(self, kp: Sequence[float], kd: Sequence[float], offset: Sequence[float]) -> None:
        """Per joint (config order): force = offset - kp*q - kd*qd [N m], from now on."""
        self.set_bias([-x for x in kp], [-x for x in kd], offset)

    def set_bias(
        self, neg_kp: Sequence[float], neg_kd: Sequence[float], offset: Sequence[float]
    ) -> None:
        """:meth:`set_drive` with the gains already negated (the actuators' bias terms)."""
        self._bias_kp[:] = neg_kp
        self._bias_kd[:] = neg_kd
        self._ctrl[:] = offset

    # ------------------------------------------------------------------ disturbances

    def schedule_push(
        self, force_n: np.ndarray, duration_s: float, start_s: float | None = None
    ) -> None:
        """A world-frame force on the body's centre of mass for duration_s from start_s
        (None: now). Windows are rounded to whole physics steps."""
        start = self.steps if start_s is None else max(self.steps, round(start_s / self.dt_s))
        end = start + max(1, round(duration_s / self.dt_s))
        self._pushes.append((start, end, np.asarray(force_n, float).copy()))

    def _next_push_event(self) -> int | None:
        events = [s for s, _, _ in self._pushes if s > self.steps]
        events += [e for s, e, _ in self._pushes if e > self.steps]
        return min(events) if events else None

    def _apply_pushes(self) -> None:
        total = np.zeros(3)
        for s, e, f in self._pushes:
            if s <= self.steps < e:
                total += f
        self.data.xfrc_applied[self._torso, 0:3] = total
        self._pushes = [p for p in self._pushes if p[1] > self.steps]

    # ------------------------------------------------------------------ stepping

    @property
    def t_s(self) -> float:
        return self.steps * self.dt_s

    def step(self, n: int = 1) -> None:
        """Advance by n physics steps (push windows start and end on step boundaries)."""
        m, d = self.model, self.data
        target = self.steps + n
        while self.steps < target:
            if self._pushes:
                self._apply_pushes()
                nxt = self._next_push_event()
                k = target - self.steps if nxt is None else min(target, nxt) - self.steps
            else:
                k = target - self.steps
            mujoco.mj_step(m, d, nstep=k)
            self.steps += k

    # ------------------------------------------------------------------ state

    def state_lists(self) -> tuple[list[float], list[float], list[float]]:
        """(qpos, qvel, actuator_force) as Python lists; index them with qpos_adr,
        qvel_adr and act_adr (per joint, config order). Cheaper than joint_state()."""
        d = self.data
        return d.qpos.tolist(), d.qvel.tolist(), d.actuator_force.tolist()

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, tau) in config joint order, model angles; tau after the torque limit."""
        d = self.data
        return (
            d.qpos[self._qadr].copy(),
            d.qvel[self._vadr].copy(),
            d.actuator_force[self._act].copy(),
        )

    def attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(roll, pitch, yaw) of the body and its angular velocity in the body frame."""
        d = self.data
        return quat_to_rpy(d.qpos[3:7]), d.qvel[3:6].copy()

    def truth(self, forces: bool = True) -> PlantTruth:
        """The true state now. ``forces=False`` leaves ``foot_force_n`` NaN (the contact
        force of every sole contact costs about half of this call; contacts are kept)."""
        m, d = self.model, self.data
        q, qd, tau = self.joint_state()
        foot_pos = d.site_xpos[self._sole_site].copy()
        if self._flat:
            height = foot_pos[:, 2].copy()
        else:
            height = np.array([p[2] - self._terrain_height(p) for p in foot_pos])
        force = np.zeros((4, 3)) if forces else np.full((4, 3), np.nan)
        contact = np.zeros(4, dtype=bool)
        n = d.ncon
        if n:
            # vectorised over the contacts: this runs every control tick in a scenario
            con = d.contact
            g1, g2 = con.geom1[:n], con.geom2[:n]
            leg1, leg2 = self._geom_leg[g1], self._geom_leg[g2]
            leg = np.where(leg1 >= 0, leg1, leg2)
            sign = np.where(leg1 >= 0, -1.0, 1.0)  # force on geom2 from geom1 is +f
            keep = np.flatnonzero((leg >= 0) & (self._terrain_geom[g1] | self._terrain_geom[g2]))
            if keep.size and not forces:
                contact[leg[keep]] = True
            elif keep.size:
                f6 = np.empty((keep.size, 6))  # each row written in place by MuJoCo
                contact_force = mujoco.mj_contactForce
                for k, i in enumerate(keep.tolist()):
                    contact_force(m, d, i, f6[k])
                frames = con.frame[:n][keep].reshape(-1, 3, 3)  # rows: normal, tangents
                f_world = np.einsum("kji,kj->ki", frames, f6[:, :3]) * sign[keep, None]
                np.add.at(force, leg[keep], f_world)
                contact[leg[keep]] = True
        return PlantTruth(
            t_s=self.t_s,
            body_pos_m=d.qpos[0:3].copy(),
            body_quat=d.qpos[3:7].copy(),
            body_rpy_rad=quat_to_rpy(d.qpos[3:7]),
            body_linvel_mps=d.qvel[0:3].copy(),
            body_angvel_radps=d.qvel[3:6].copy(),
            com_pos_m=d.subtree_com[self._root_body].copy(),
            q_rad=q,
            qd_radps=qd,
            tau_nm=tau,
            foot_pos_m=foot_pos,
            foot_height_m=height,
            foot_contact=contact,
            foot_force_n=force,
        )
