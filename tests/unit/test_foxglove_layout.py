"""configs/foxglove/titan8-layout.json: every panel of the layout tree is configured, and
every topic it names is one the recorder writes (a renamed topic would leave it empty)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from titan_daemon.recording.foxglove import (
    LOG_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    SCENE_TOPIC,
    TF_TOPIC,
    stream_topic,
)
from titan_daemon.runtime.streams import STREAMS

LAYOUT = Path(__file__).resolve().parents[2] / "configs" / "foxglove" / "titan8-layout.json"


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_panels_and_topics():
    layout = json.loads(LAYOUT.read_text())
    panels = _leaves(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {p.split("!")[0] for p in panels}
    assert {"3D", "Plot", "Table", "RosOut"} <= kinds
    topics = set(re.findall(r'"(/[A-Za-z0-9_/]+?)(?:[."])', LAYOUT.read_text()))
    known = {stream_topic(s) for s in STREAMS} | {
        TF_TOPIC,
        SCENE_TOPIC,
        LOG_TOPIC,
        ROBOT_DESCRIPTION_TOPIC,
    }
    assert topics and topics <= known, topics - known
    three_d = layout["configById"]["3D!titan"]
    assert three_d["layers"]["urdf"]["topic"] == ROBOT_DESCRIPTION_TOPIC


def test_the_scene_without_statics_draws_no_centre_of_pressure_instead_of_failing(
    monkeypatch,
):
    """A leg whose Jacobian is singular has no statics: no centre of pressure is drawn
    (the recorder rejected the whole scene update with a LinAlgError, in a CI run where
    the robot collapsed)."""
    import numpy as np

    from titan_daemon.config import JOINTS_PER_LEG, LEGS, Config
    from titan_daemon.recording import foxglove
    from titan_daemon.recording.foxglove import RobotDrawing

    def singular(*_a):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(foxglove, "support_loads", singular)
    drawing = RobotDrawing(Config())
    names = [f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG]
    q = np.tile([0.0, 0.3, -0.8], 4)
    joints = {"names": names, "position_rad": q.tolist(), "torque_nm": [1.0] * 12}
    scene = drawing.scene_update(0, {}, None, joints, None)
    ents = {e["id"]: e for e in scene["entities"]}
    assert ents["cop_measured"]["spheres"] == []
    assert ents["com"]["spheres"]  # the centre of mass is still drawn
