"""What Foxglove shows of a recording besides the streams: the topics, the frame tree
(world -> body, body_planned, zmp, feet) as ``foxglove.FrameTransforms``, ``foxglove.Log``
levels and the JSON schemas of the raw CAN frames and the log."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

from titan_daemon.config import LEGS
from titan_daemon.control.vectors import xyz

TOPIC_PREFIX = "/titan/"
TF_TOPIC = "/titan/tf"
LOG_TOPIC = "/titan/log"
CAN_TOPIC_PREFIX = "/titan/can/"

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
