"""What Foxglove shows of a recording besides the streams: the topics, the frame tree
(world -> body, body_planned, zmp, feet, and the URDF's links from the joint angles) as
``foxglove.FrameTransforms``, the ``foxglove.SceneUpdate`` of the support geometry,
``foxglove.Log`` levels and the JSON schemas of the raw CAN frames and the log.

Everything here is built on the recorder's writer thread from the tick's payloads (never
on the control path): :class:`RobotDrawing` holds what it precomputes from the config.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from titan_daemon.config import JOINTS_PER_LEG, LEGS, Config
from titan_daemon.control.kinematics import LegKinematics
from titan_daemon.control.mass import MassModel, support_loads
from titan_daemon.control.vectors import xyz
from titan_daemon.recording.urdf import BODY_LINK, LINKS_PER_LEG, link_name

TOPIC_PREFIX = "/titan/"
TF_TOPIC = "/titan/tf"
LOG_TOPIC = "/titan/log"
CAN_TOPIC_PREFIX = "/titan/can/"
SCENE_TOPIC = "/titan/scene"
SCENE_RATE_HZ = 50.0
"""/titan/scene's rate: a display layer, and the costliest message of a tick to build
(the centre of pressure's solve, forward kinematics, the CoM): 50 Hz draws smoothly."""
SCENE_PERIOD_NS = round(1e9 / SCENE_RATE_HZ)
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
"""The URDF as one ``std_msgs/String`` message per file (the 3D panel's URDF layer, source
"Topic", reads ``data``)."""
LINK_PARTS = LINKS_PER_LEG

FRAME_WORLD = "world"
FRAME_BODY = "body"
FRAME_BODY_PLANNED = "body_planned"
FRAME_ZMP = "zmp"


def stream_topic(stream: str) -> str:
    """The MCAP topic of a telemetry stream, e.g. ``/titan/joints``."""
    return TOPIC_PREFIX + stream


def foot_frame(leg: str) -> str:
    return f"foot_{leg}"


# --------------------------------------------------------------------------- schemas

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_NUMBER = {"type": "number"}


def _vec(*axes: str, title: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {a: _NUMBER for a in axes},
        "required": list(axes),
    }


FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "title": "foxglove.FrameTransform",
                "description": "Pose of child_frame_id in parent_frame_id "
                "(translation first, then rotation)",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": _vec("x", "y", "z", title="foxglove.Vector3"),
                    "rotation": _vec("x", "y", "z", "w", title="foxglove.Quaternion"),
                },
                "required": [
                    "timestamp",
                    "parent_frame_id",
                    "child_frame_id",
                    "translation",
                    "rotation",
                ],
            },
        }
    },
    "required": ["transforms"],
}

LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {
            "title": "foxglove.LogLevel",
            "oneOf": [
                {"title": name, "const": value}
                for value, name in enumerate(
                    ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
                )
            ],
        },
        "message": {"type": "string"},
        "name": {"type": "string", "description": "logger name"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

CAN_FRAME_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "titan.can_frame",
    "description": "One raw classic CAN frame as seen by the daemon",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "channel": {"type": "string"},
        "id": {"type": "integer", "minimum": 0},
        "extended": {"type": "boolean"},
        "is_rx": {"type": "boolean", "description": "true: received, false: sent"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["timestamp", "channel", "id", "extended", "is_rx", "dlc", "data"],
}

# --------------------------------------------------------------------------- messages


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll); angles in rad."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def time_stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def frame_transforms(
    t_ns: int,
    body: Mapping[str, Any],
    attitude: Mapping[str, Any] | None = None,
    *,
    feet_frame: str = FRAME_BODY,
) -> dict[str, Any]:
    """The ``foxglove.FrameTransforms`` message of one tick (see the module doc for frames).

    ``body`` is a ``body`` stream payload, ``attitude`` an ``attitude`` payload (None:
    identity rotation). Parts missing from ``body`` are left out rather than guessed.
    """
    stamp = time_stamp(t_ns)
    out = []

    def add(parent: str, child: str, translation: dict, rotation: dict) -> None:
        out.append(
            {
                "timestamp": stamp,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": translation,
                "rotation": rotation,
            }
        )

    rotation = _IDENTITY
    if attitude is not None:
        x, y, z, w = quaternion_from_rpy(
            float(attitude["roll_rad"]), float(attitude["pitch_rad"]), float(attitude["yaw_rad"])
        )
        rotation = {"x": x, "y": y, "z": z, "w": w}
    if body.get("estimated"):
        add(FRAME_WORLD, FRAME_BODY, xyz(body["estimated"]), rotation)
    if body.get("planned"):
        add(FRAME_WORLD, FRAME_BODY_PLANNED, xyz(body["planned"]), _IDENTITY)
    zmp = body.get("zmp")
    if zmp:
        add(FRAME_WORLD, FRAME_ZMP, xyz((zmp["x"], zmp["y"], 0.0)), _IDENTITY)
    feet = body.get("feet") or {}
    for leg in LEGS:
        if feet.get(leg):
            add(feet_frame, foot_frame(leg), xyz(feet[leg]), _IDENTITY)
    return {"transforms": out}


def foxglove_log_level(level: int | str) -> int:
    """Foxglove LogLevel (1 DEBUG .. 5 FATAL) of a Python logging level or level name."""
    if isinstance(level, str):
        level = logging.getLevelName(level.upper())
        if not isinstance(level, int):
            return 0
    if level <= logging.DEBUG:
        return 1
    if level <= logging.INFO:
        return 2
    if level <= logging.WARNING:
        return 3
    if level <= logging.ERROR:
        return 4
    return 5


# --------------------------------------------------------------------------- robot drawing

ROBOT_DESCRIPTION_SCHEMA: dict[str, Any] = {
    "title": "std_msgs/String",
    "description": "The robot's URDF (XML text)",
    "type": "object",
    "properties": {"data": {"type": "string"}},
    "required": ["data"],
}

_POSE = {
    "title": "foxglove.Pose",
    "type": "object",
    "properties": {
        "position": _vec("x", "y", "z", title="foxglove.Vector3"),
        "orientation": _vec("x", "y", "z", "w", title="foxglove.Quaternion"),
    },
}
_COLOR = _vec("r", "g", "b", "a", title="foxglove.Color")
_ARRAY = {"type": "array"}

SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene (the fields this "
    "recorder fills; the full schema is Foxglove's)",
    "type": "object",
    "properties": {
        "deletions": _ARRAY,
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": {"title": "duration", "type": "object"},
                    "frame_locked": {"type": "boolean"},
                    "metadata": _ARRAY,
                    "arrows": _ARRAY,
                    "cubes": _ARRAY,
                    "spheres": {
                        "type": "array",
                        "items": {
                            "title": "foxglove.SpherePrimitive",
                            "type": "object",
                            "properties": {
                                "pose": _POSE,
                                "size": _vec("x", "y", "z", title="foxglove.Vector3"),
                                "color": _COLOR,
                            },
                        },
                    },
                    "cylinders": _ARRAY,
                    "lines": {
                        "type": "array",
                        "items": {
                            "title": "foxglove.LinePrimitive",
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer", "description": "0 strip, 1 loop"},
                                "pose": _POSE,
                                "thickness": _NUMBER,
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array"},
                                "color": _COLOR,
                                "colors": _ARRAY,
                                "indices": _ARRAY,
                            },
                        },
                    },
                    "triangles": _ARRAY,
                    "texts": _ARRAY,
                    "models": _ARRAY,
                },
            },
        },
    },
    "required": ["deletions", "entities"],
}

_POSE_ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}
_ZERO_DURATION = {"sec": 0, "nsec": 0}
_LINE_STRIP, _LINE_LOOP = 0, 1
# Colours (r, g, b, a): one per quantity, the same in the layout's plots where they appear.
_C_POLYGON = {"r": 0.2, "g": 0.8, "b": 0.2, "a": 0.9}
_C_DIAGONAL = {"r": 1.0, "g": 0.6, "b": 0.0, "a": 1.0}
_C_ZMP = {"r": 0.1, "g": 0.4, "b": 1.0, "a": 1.0}
_C_COP = {"r": 1.0, "g": 0.1, "b": 0.1, "a": 1.0}
_C_COM = {"r": 1.0, "g": 1.0, "b": 0.1, "a": 1.0}
_C_FOOTHOLD = {"r": 0.2, "g": 0.8, "b": 0.2, "a": 0.6}
_MARK_M = 0.025  # diameter of the point markers (m)
_POLYGON_ORDER = ("fl", "fr", "rr", "rl")  # around the body: a convex loop of the soles
_MIN_LOAD_N = 1.0  # below this total sole load the centre of pressure is not drawn


def rotation_matrix_rpy(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, ...], ...]:
    """R = Rz(yaw) Ry(pitch) Rx(roll) as rows (the rotation of :func:`quaternion_from_rpy`)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def _point(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


def _entity(stamp: dict, ident: str, *, spheres=(), lines=()) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "frame_id": FRAME_WORLD,
        "id": ident,
        "lifetime": _ZERO_DURATION,
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": list(spheres),
        "cylinders": [],
        "lines": list(lines),
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _sphere(p: dict[str, float], color: dict, size: float = _MARK_M) -> dict[str, Any]:
    return {
        "pose": {"position": p, "orientation": _IDENTITY},
        "size": {"x": size, "y": size, "z": size},
        "color": color,
    }


def _line(points: list[dict], color: dict, kind: int, thickness: float) -> dict[str, Any]:
    return {
        "type": kind,
        "pose": _POSE_ORIGIN,
        "thickness": thickness,
        "scale_invariant": False,
        "points": points,
        "color": color,
        "colors": [],
        "indices": [],
    }


class RobotDrawing:
    """Per-tick Foxglove messages that need the robot model: the URDF links' frames from the
    joint angles and the support geometry's ``foxglove.SceneUpdate``. Built once per
    recorder from the config; every method is pure given its payloads.
    """

    def __init__(self, cfg: Config) -> None:
        r = cfg.robot
        self.kin = LegKinematics.from_config(cfg)
        self.mass = MassModel(r)
        self._coxa, self._thigh, self._shank = float(r.coxa_m), float(r.thigh_m), float(r.shank_m)
        self._hips = [
            (float(h[0]), float(h[1]), 1.0 if leg[1] == "l" else -1.0)
            for leg, h in zip(LEGS, self.kin.hips_m, strict=True)
        ]
        self._names = [[link_name(leg, p) for p in LINKS_PER_LEG] for leg in LEGS]
        self._perm_of: dict[tuple[str, ...], list[int] | None] = {}

    def _perm(self, names: Any) -> list[int] | None:
        """Indices into the joints payload's arrays, in (leg, joint) order (None: a joint of
        the model is not in the payload)."""
        key = tuple(names)
        perm = self._perm_of.get(key, ())
        if perm == ():
            where = {n: i for i, n in enumerate(key)}
            want = [f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG]
            perm = [where[n] for n in want] if all(n in where for n in want) else None
            self._perm_of[key] = perm
        return perm

    def leg_angles(
        self, joints: Mapping[str, Any], field: str = "position_rad"
    ) -> np.ndarray | None:
        """(4, 3) model joint angles (or another per-joint field) from a joints payload."""
        perm = self._perm(joints.get("names") or ())
        if perm is None:
            return None
        values = joints[field]
        return np.array([float(values[i]) for i in perm]).reshape(4, 3)

    def frame_transforms(
        self,
        t_ns: int,
        body: Mapping[str, Any],
        attitude: Mapping[str, Any] | None,
        joints: Mapping[str, Any] | None,
        *,
        feet_frame: str = FRAME_BODY,
    ) -> dict[str, Any]:
        """The tick's ``foxglove.FrameTransforms``: :func:`frame_transforms` and, with a
        joints payload, the URDF links' frames (the recording's /titan/tf and the live
        view's)."""
        tf = frame_transforms(t_ns, body, attitude, feet_frame=feet_frame)
        if joints is not None:
            tf["transforms"] += self.link_transforms(time_stamp(t_ns), joints)
        return tf

    def link_transforms(self, stamp: dict[str, int], joints: Mapping[str, Any]) -> list[dict]:
        """``body -> <leg>_coxa -> <leg>_thigh -> <leg>_shank -> <leg>_foot`` from the
        measured joint angles (the URDF's joints, recording/urdf.py; the passive ankle at
        -(hip_pitch + knee)). Empty when the payload lacks a joint of the model."""
        q = self.leg_angles(joints)
        if q is None:
            return []
        out = []
        for i, (q1, q2, q3) in enumerate(q.tolist()):
            hx, hy, sy = self._hips[i]
            coxa, thigh, shank, foot = self._names[i]
            a = sy * math.pi / 2 + q1  # the coxa frame's x is u(q1)
            out.append(
                _tf(
                    stamp,
                    BODY_LINK,
                    coxa,
                    (hx, hy, 0.0),
                    (0.0, 0.0, math.sin(a / 2), math.cos(a / 2)),
                )
            )
            for parent, child, length, angle in (
                (coxa, thigh, self._coxa, q2),
                (thigh, shank, self._thigh, q3),
                (shank, foot, self._shank, -(q2 + q3)),
            ):
                # about the hinge axis -y: (0, -sin, 0, cos) of the half angle
                h = angle / 2
                out.append(
                    _tf(
                        stamp,
                        parent,
                        child,
                        (length, 0.0, 0.0),
                        (0.0, -math.sin(h), 0.0, math.cos(h)),
                    )
                )
        return out

    def scene_update(
        self,
        t_ns: int,
        body: Mapping[str, Any],
        attitude: Mapping[str, Any] | None,
        joints: Mapping[str, Any] | None,
        gait: Mapping[str, Any] | None,
    ) -> dict[str, Any]:
        """``foxglove.SceneUpdate`` in ``world``: the support polygon (loop of the support
        soles), the support diagonal, the planned ZMP, the measured centre of pressure,
        the centre of mass (with its vertical to the ground) and the footholds.

        Soles, centre of pressure and centre of mass are measured quantities put into the
        world as the frame ``body`` is (``body.estimated``, attitude roll/pitch/yaw), so
        they sit on the drawn legs. Support legs: ``gait.support_legs`` (all four without
        a gait payload). The centre of pressure is the load-weighted mean of the soles,
        loads from the measured joint torques (control/mass.py ``support_loads``: no sole
        force sensor is in the payloads); the centre of mass from the joint angles and the
        link masses (``MassModel.com_offset``)."""
        stamp = time_stamp(t_ns)
        est = body.get("estimated") or {}
        ex, ey, ez = float(est.get("x", 0.0)), float(est.get("y", 0.0)), float(est.get("z", 0.0))
        if attitude is not None:
            R = rotation_matrix_rpy(
                float(attitude["roll_rad"]),
                float(attitude["pitch_rad"]),
                float(attitude["yaw_rad"]),
            )
        else:
            R = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

        def world(x: float, y: float, z: float) -> dict[str, float]:
            return _point(
                ex + R[0][0] * x + R[0][1] * y + R[0][2] * z,
                ey + R[1][0] * x + R[1][1] * y + R[1][2] * z,
                ez + R[2][0] * x + R[2][1] * y + R[2][2] * z,
            )

        feet = body.get("feet") or {}
        soles = {leg: world(f["x"], f["y"], f["z"]) for leg, f in feet.items() if f and leg in LEGS}
        support = set(LEGS if gait is None else gait.get("support_legs") or ())
        ring = [soles[leg] for leg in _POLYGON_ORDER if leg in support and leg in soles]
        diag = body.get("support_diagonal")
        diagonal = []
        if diag and all(leg in soles for leg in diag.get("legs") or ()):
            pts = [soles[leg] for leg in diag["legs"]]
            diagonal = [_line(pts, _C_DIAGONAL, _LINE_STRIP, 0.012)]
        zmp = body.get("zmp")
        zmp_mark = []
        if zmp:
            zmp_mark = [_sphere(_point(float(zmp["x"]), float(zmp["y"]), 0.0), _C_ZMP)]
        cop_mark, com_marks, com_line = [], [], []
        q = self.leg_angles(joints) if joints is not None else None
        tau = self.leg_angles(joints, "torque_nm") if q is not None else None
        if q is not None and tau is not None:
            fb = self.kin.fk(q)
            try:
                loads = np.maximum(support_loads(self.kin, self.mass, q, tau), 0.0)  # push
            except np.linalg.LinAlgError:  # a leg straight or folded flat: no statics
                loads = np.zeros(4)
            total = float(loads.sum())
            if total > _MIN_LOAD_N:
                cop_mark = [_sphere(world(*((fb.T @ loads) / total).tolist()), _C_COP)]
            com = world(*self.mass.com_offset(q).tolist())
            ground = _point(com["x"], com["y"], 0.0)
            com_marks = [_sphere(com, _C_COM, 0.04), _sphere(ground, _C_COM)]
            com_line = [_line([com, ground], _C_COM, _LINE_STRIP, 0.004)]
        # Every entity every time (empty when absent): a lifetime-0 entity stays until
        # replaced, so one left out would show a stale diagonal or polygon.
        out = [
            _entity(
                stamp,
                "support_polygon",
                lines=[_line(ring, _C_POLYGON, _LINE_LOOP, 0.008)] if len(ring) > 1 else [],
            ),
            _entity(stamp, "footholds", spheres=[_sphere(p, _C_FOOTHOLD, 0.04) for p in ring]),
            _entity(stamp, "support_diagonal", lines=diagonal),
            _entity(stamp, "zmp_planned", spheres=zmp_mark),
            _entity(stamp, "cop_measured", spheres=cop_mark),
            _entity(stamp, "com", spheres=com_marks, lines=com_line),
        ]
        return {"deletions": [], "entities": out}


def _tf(stamp, parent: str, child: str, t: tuple, r: tuple) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": t[0], "y": t[1], "z": t[2]},
        "rotation": {"x": r[0], "y": r[1], "z": r[2], "w": r[3]},
    }
