"""``titan-daemon scenario NAME --mcap FILE``: the recording of a lockstep run.

Read back with the mcap library's own reader (not our writer's bookkeeping) and checked
against the run's JSON result, which comes from the plant's truth by another path
(scenario.Metrics); the payloads are validated against the stream schemas by a small
independent JSON-schema checker; ``titan-daemon log info`` must accept the file.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from titan_daemon.cli import main
from titan_daemon.config import Config, to_dict
from titan_daemon.control.kinematics import LegKinematics
from titan_daemon.lockstep import scenario, walks
from titan_daemon.lockstep.record import SIM_TRUTH_SCHEMA, run_paths
from titan_daemon.recording.foxglove import SCENE_RATE_HZ
from titan_daemon.recording.urdf import LINKS_PER_LEG, urdf_text
from titan_daemon.runtime.streams import STREAMS, schema_of

TICK_TOPICS = ["/titan/joints", "/titan/attitude", "/titan/body", "/titan/gait", "/titan/tf"]
TOPICS = {
    *TICK_TOPICS,
    "/titan/scene",
    "/robot_description",
    "/titan/diagnostics",
    "/titan/log",
    "/titan/sim_truth",
}
OFFICIAL_SCHEMAS = Path(__file__).resolve().parents[1] / "data" / "foxglove-schemas"


def _run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "flat.mcap"
    code, out, err = _run_cli(
        ["scenario", "flat-trot", "--duration", "2", "--json", "--mcap", str(path)]
    )
    assert code == 0, err
    result = json.loads(out)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = [
            (
                channel.topic,
                schema.name if schema else "",
                msg.log_time,
                msg.publish_time,
                json.loads(msg.data),
            )
            for schema, channel, msg in reader.iter_messages(log_time_order=False)
        ]
    return path, result, summary, metadata, messages


def _by_topic(messages, topic):
    return [m for m in messages if m[0] == topic]


def test_every_channel_is_there_with_its_schema(recorded):
    _, _, summary, metadata, _ = recorded
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == TOPICS
    for stream in STREAMS:
        ch = topics[f"/titan/{stream}"]
        sch = summary.schemas[ch.schema_id]
        assert (sch.name, sch.encoding, ch.message_encoding) == (
            f"titan.{stream}",
            "jsonschema",
            "json",
        )
        assert json.loads(sch.data) == schema_of(stream)
    tf = summary.schemas[topics["/titan/tf"].schema_id]
    assert tf.name == "foxglove.FrameTransforms"
    assert summary.schemas[topics["/titan/log"].schema_id].name == "foxglove.Log"
    assert json.loads(summary.schemas[topics["/titan/sim_truth"].schema_id].data) == (
        SIM_TRUTH_SCHEMA
    )
    assert metadata["titan.run"]["time_base"] == "sim"
    assert json.loads(metadata["titan.config"]["json"]) == json.loads(
        json.dumps(to_dict(Config()), sort_keys=True)
    )
    assert metadata["titan.scenario"]["scenario"] == "flat-trot"


def test_counts_follow_the_tick_and_telemetry_rates(recorded):
    _, result, summary, _, messages = recorded
    cfg = Config()
    ticks = result["sim_time_s"] * cfg.control.rate_hz  # every tick is observed
    counts = summary.statistics.channel_message_counts
    by_topic = {summary.channels[cid].topic: n for cid, n in counts.items()}
    for topic in (*TICK_TOPICS, "/titan/sim_truth"):
        assert by_topic[topic] == pytest.approx(ticks, abs=2), topic
    assert by_topic["/titan/scene"] == pytest.approx(result["sim_time_s"] * SCENE_RATE_HZ, abs=2)
    assert by_topic["/robot_description"] == 1
    diag = ticks * cfg.zenoh.telemetry_rate_hz / cfg.control.rate_hz
    assert by_topic["/titan/diagnostics"] == pytest.approx(diag, abs=2)
    logs = [m[4]["message"] for m in _by_topic(messages, "/titan/log")]
    assert any("walking -> stopping" in s for s in logs)
    assert logs[-1].startswith("result ")
    assert json.loads(logs[-1][len("result ") :])["distance_m"] == result["distance_m"]


def test_log_time_is_sim_time_and_monotonic(recorded):
    _, result, _, _, messages = recorded
    period_ns = round(1e9 / Config().control.rate_hz)
    end_ns = result["sim_time_s"] * 1e9
    for topic in (*TICK_TOPICS[:4], "/titan/sim_truth", "/titan/diagnostics"):
        rows = _by_topic(messages, topic)
        times = [m[2] for m in rows]
        assert all(b > a for a, b in itertools.pairwise(times)), topic
        assert times[0] >= 0 and times[-1] <= end_ns
        for _, _, log_ns, pub_ns, payload in rows:
            assert log_ns == pub_ns == round(payload["t"] * 1e9)
    joints = [m[2] for m in _by_topic(messages, "/titan/joints")]
    steps = {b - a for a, b in itertools.pairwise(joints)}
    assert max(steps) - min(steps) <= 1 and abs(min(steps) - period_ns) <= 1


def test_the_recorded_body_travels_the_result_distance(recorded):
    """The plant's centre of mass x recorded at the first and last walking tick is the
    distance of the result (the same truth, through the file); the body and leg odometry
    agree loosely (the body's offset from the centre of mass differs between the stand's
    leg configuration at the walk's start and the walk's)."""
    _, result, _, _, messages = recorded
    gait = {round(m[4]["t"], 6): m[4]["mode"] for m in _by_topic(messages, "/titan/gait")}
    walk_t = sorted(t for t, mode in gait.items() if mode == "walk")
    truth = {round(m[4]["t"], 6): m[4] for m in _by_topic(messages, "/titan/sim_truth")}
    dx = truth[walk_t[-1]]["com_pos_m"]["x"] - truth[walk_t[0]]["com_pos_m"]["x"]
    assert dx == pytest.approx(result["distance_m"], abs=1e-9)
    assert result["distance_m"] > 0.1
    body_dx = truth[walk_t[-1]]["body_pos_m"]["x"] - truth[walk_t[0]]["body_pos_m"]["x"]
    assert body_dx == pytest.approx(result["distance_m"], rel=0.15)
    body = {round(m[4]["t"], 6): m[4] for m in _by_topic(messages, "/titan/body")}
    est = body[walk_t[-1]]["estimated"]["x"] - body[walk_t[0]]["estimated"]["x"]
    assert est == pytest.approx(body_dx, rel=0.1)
    planned = body[walk_t[-1]]["planned"]["x"] - body[walk_t[0]]["planned"]["x"]
    # the plan: V times the walk's duration, plus the sway's longitudinal swing at its ends
    assert planned == pytest.approx(result["distance_commanded_m"], abs=0.03)


def _check(value, schema, where="$"):
    """A small JSON-schema (subset) checker: type, properties, required, items, min/max
    items, additionalProperties."""
    types = schema.get("type")
    if types is not None:
        types = types if isinstance(types, list) else [types]
        ok = {
            "object": isinstance(value, dict),
            "array": isinstance(value, list),
            "number": isinstance(value, (int, float)) and not isinstance(value, bool),
            "integer": isinstance(value, int) and not isinstance(value, bool),
            "string": isinstance(value, str),
            "boolean": isinstance(value, bool),
            "null": value is None,
        }
        assert any(ok[t] for t in types), f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties")
        for key, v in value.items():
            if key in props:
                _check(v, props[key], f"{where}.{key}")
            elif isinstance(extra, dict):
                _check(v, extra, f"{where}.{key}")
    if isinstance(value, list):
        assert len(value) >= schema.get("minItems", 0), where
        assert len(value) <= schema.get("maxItems", len(value)), where
        for k, v in enumerate(value):
            _check(v, schema.get("items", {}), f"{where}[{k}]")


def test_payloads_match_their_schemas(recorded):
    _, _, summary, _, messages = recorded
    schemas = {
        summary.channels[cid].topic: json.loads(summary.schemas[c.schema_id].data)
        for cid, c in summary.channels.items()
    }
    for topic, schema in schemas.items():
        rows = _by_topic(messages, topic)
        for row in rows[:: max(1, len(rows) // 50)]:
            _check(row[4], schema, topic)


def test_foxglove_messages_match_the_official_schemas(recorded):
    """Every foxglove.* message (a sample of each topic's) against the JSON schemas of
    @foxglove/schemas (tests/data/foxglove-schemas/VERSION), with the jsonschema package."""
    jsonschema = pytest.importorskip("jsonschema")
    _, _, summary, _, messages = recorded
    names = {
        summary.channels[cid].topic: summary.schemas[c.schema_id].name
        for cid, c in summary.channels.items()
    }
    checked = set()
    for topic, name in names.items():
        if not name.startswith("foxglove."):
            continue
        official = json.loads((OFFICIAL_SCHEMAS / f"{name.split('.')[1]}.json").read_text())
        validator = jsonschema.validators.validator_for(official, jsonschema.Draft7Validator)
        v = validator(official)
        rows = _by_topic(messages, topic)
        for row in rows[:: max(1, len(rows) // 100)]:
            v.validate(row[4])
        checked.add(name)
    assert checked == {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"}


def test_the_robot_is_drawn(recorded):
    """The URDF travels in the file (topic and attachment); every tick's transforms carry
    the URDF's link frames from the recorded joint angles; the scene has its entities."""
    path, _, _, _, messages = recorded
    urdf = urdf_text(Config())
    (desc,) = _by_topic(messages, "/robot_description")
    assert desc[1] == "std_msgs/String" and desc[4] == {"data": urdf}
    first_tick = min(m[2] for m in _by_topic(messages, "/titan/joints"))
    assert desc[2] == first_tick
    with open(path, "rb") as f:
        (att,) = list(make_reader(f).iter_attachments())
    assert (att.name, att.media_type, att.data.decode()) == ("titan8.urdf", "application/xml", urdf)
    links = {f"{leg}_{p}" for leg in ("fl", "fr", "rl", "rr") for p in LINKS_PER_LEG}
    kin = LegKinematics.from_config(Config())
    joints = {m[2]: m[4] for m in _by_topic(messages, "/titan/joints")}
    tfs = _by_topic(messages, "/titan/tf")
    for _, _, t_ns, _, tf in tfs[:: max(1, len(tfs) // 20)]:
        by_child = {x["child_frame_id"]: x for x in tf["transforms"]}
        assert links <= set(by_child)
        # the thigh's origin is the j2 of the recorded angles (fl: config order 0..2)
        q = np.array(joints[t_ns]["position_rad"]).reshape(4, 3)
        j2 = kin.joint_positions(q)[0, 1]
        coxa = by_child["fl_coxa"]["translation"]
        r = by_child["fl_coxa"]["rotation"]
        yaw = 2 * math.atan2(r["z"], r["w"])
        c = Config().robot.coxa_m
        got = (coxa["x"] + c * math.cos(yaw), coxa["y"] + c * math.sin(yaw))
        assert got == pytest.approx((j2[0], j2[1]), abs=1e-9)
    ids = {"support_polygon", "footholds", "support_diagonal", "zmp_planned", "cop_measured", "com"}
    scenes = _by_topic(messages, "/titan/scene")
    assert all({e["id"] for e in s[4]["entities"]} == ids for s in scenes)
    # the measured centre of pressure and the CoM are drawn while the robot stands on its feet
    last = {e["id"]: e for e in scenes[-1][4]["entities"]}
    assert last["cop_measured"]["spheres"] and last["com"]["spheres"]
    two_leg = [
        s for s in scenes if {e["id"]: e for e in s[4]["entities"]}["support_diagonal"]["lines"]
    ]
    assert two_leg, "a trot has two-leg support phases with a support diagonal"


def test_log_info_accepts_the_file(recorded):
    path, _, _summary, _, _ = recorded
    code, out, err = _run_cli(["log", "info", str(path), "--json"])
    assert code == 0, err
    info = json.loads(out)
    text = json.dumps(info)
    for topic in TOPICS:
        assert topic in text
    assert "finalized" in text or info.get("finalized") is True


def test_bad_path_exits_2_before_the_run(tmp_path, monkeypatch):
    def no_run(*_a, **_k):
        raise AssertionError("the run started")

    monkeypatch.setattr(scenario, "run_walk", no_run)
    missing = tmp_path / "no" / "such" / "dir" / "x.mcap"
    code, out, err = _run_cli(["scenario", "stand", "--json", "--mcap", str(missing)])
    assert code == 2 and out == ""
    assert "does not exist" in err and str(missing.parent) in err
    code, _, err = _run_cli(["scenario", "stand", "--mcap", str(tmp_path)])
    assert code == 2 and "is a directory" in err
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        code, _, err = _run_cli(["scenario", "stand", "--mcap", str(ro / "x.mcap")])
        assert code == 2 and "not writable" in err
    assert not missing.parent.exists()


def test_several_runs_get_one_file_each():
    paths = run_paths(Path("/data/run.mcap"), ["lateral", "3d"])
    assert paths == {"lateral": Path("/data/run-lateral.mcap"), "3d": Path("/data/run-3d.mcap")}
    assert run_paths("out/x.mcap", [""]) == {"": Path("out/x.mcap")}


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_energy_records_each_run(tmp_path, monkeypatch):
    monkeypatch.setattr(walks, "ENERGY_SWAYS", ("3d", "none"))
    path = tmp_path / "energy.mcap"
    code, out, err = _run_cli(
        [
            "scenario",
            "energy",
            "--duration",
            "0.5",
            "--json",
            "--mcap",
            str(path),
            "--set",
            "control.stand_up_s=0.5",
        ]
    )
    assert code == 0, err
    runs = json.loads(out)["runs"]
    assert [r["mcap"] for r in runs] == [
        str(tmp_path / "energy-3d.mcap"),
        str(tmp_path / "energy-none.mcap"),
    ]
    assert not path.exists()
    for r in runs:
        with open(r["mcap"], "rb") as f:
            reader = make_reader(f)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        assert meta["titan.scenario"]["scenario"] == r["scenario"]
        assert json.loads(meta["titan.scenario"]["gait"])["sway"] == r["sway"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_mass_error_records_each_plant_with_its_mass_scale(tmp_path):
    path = tmp_path / "mass.mcap"
    argv = ["scenario", "mass-error", "--duration", "0.5", "--json", "--mcap", str(path)]
    code, out, err = _run_cli([*argv, "--set", "control.stand_up_s=0.5"])
    assert code == 0, err
    runs = json.loads(out)["runs"]
    assert [r["mcap"] for r in runs] == [
        str(tmp_path / "mass-heavy.mcap"),
        str(tmp_path / "mass-light.mcap"),
    ]
    assert not path.exists()
    for r in runs:
        with open(r["mcap"], "rb") as f:
            meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        assert meta["titan.scenario"]["scenario"] == r["scenario"] == f"mass-error/{r['label']}"
        assert json.loads(meta["titan.config"]["json"])["sim"]["mass_scale"] == r["mass_scale"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_paper_scenario_records_with_its_settings_and_push_is_refused(tmp_path):
    path = tmp_path / "gt.mcap"
    argv = ["scenario", "generalized-trot", "--duration", "1", "--json", "--mcap", str(path)]
    code, out, err = _run_cli([*argv, "--set", "control.stand_up_s=0.5"])
    assert code == 0, err
    result = json.loads(out)
    assert result["mcap"] == str(path) and result["duty_factor"] == 0.65
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        n_joints = sum(1 for _ in reader.iter_messages(topics=["/titan/joints"]))
    gait = json.loads(meta["titan.scenario"]["gait"])
    assert (gait["duty_factor"], gait["cycle_s"]) == (0.65, 3.0)  # the scenario's, recorded
    assert n_joints == round(
        result["sim_time_s"] / 0.002
    )  # every tick (the daemon's, from the first)
    code, out, err = _run_cli(["scenario", "push", "--mcap", str(tmp_path / "p.mcap")])
    assert code == 2 and out == "" and "cannot be recorded" in err
    assert not (tmp_path / "p.mcap").exists()
