"""MCAP recorder and the ``log`` commands, checked against the mcap library's own readers."""

from __future__ import annotations

import base64
import dataclasses
import importlib.metadata
import json
import logging
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from scipy.spatial.transform import Rotation

from titan_daemon.cli import main
from titan_daemon.config import LEGS, Config, to_dict
from titan_daemon.recording import logtools
from titan_daemon.recording import writer as recorder
from titan_daemon.recording.foxglove import (
    LOG_TOPIC,
    TF_TOPIC,
    frame_transforms,
    quaternion_from_rpy,
    stream_topic,
)
from titan_daemon.recording.writer import Recorder, RecorderError, RecorderLogHandler
from titan_daemon.runtime import streams
from titan_daemon.runtime.streams import SCHEMA_VERSION, STREAMS, example_payload, schema_of

T0_NS = 1_765_000_000 * 10**9  # a Unix time in 2025
DT_NS = 2_000_000  # 500 Hz


def make_config(tmp_path: Path, **recorder_keys) -> Config:
    cfg = Config()
    rec = dataclasses.replace(cfg.recorder, dir=str(tmp_path / "rec"), **recorder_keys)
    return dataclasses.replace(cfg, recorder=rec)


def tick(i: int) -> dict[str, dict]:
    """Varied, schema-shaped payloads of tick i (values differ per tick and field)."""
    t = i * DT_NS / 1e9
    out = {s: example_payload(s, t, i) for s in STREAMS}
    j = out["joints"]
    for k, name in enumerate(("position_rad", "velocity_radps", "torque_nm", "kp")):
        j[name] = [math.sin(0.01 * i + 0.3 * n + k) for n in range(12)]
    j["answered"] = [(i + n) % 7 != 0 for n in range(12)]
    a = out["attitude"]
    a.update(
        roll_rad=0.05 * math.sin(0.02 * i),
        pitch_rad=0.04 * math.cos(0.03 * i),
        yaw_rad=0.3 * math.sin(0.001 * i),
        phi1_rad=0.08 * math.sin(0.05 * i) * math.exp(-0.002 * i),
        stale=i % 50 == 0,
    )
    b = out["body"]
    b["planned"] = {"x": 0.001 * i, "y": 0.02 * math.sin(0.02 * i), "z": 0.25}
    b["estimated"] = {"x": 0.001 * i + 0.003, "y": 0.021 * math.sin(0.02 * i), "z": 0.249}
    b["zmp"] = {"x": 0.001 * i + 0.01, "y": 0.01 * math.cos(0.02 * i)}
    two_leg = (i // 100) % 2 == 0
    b["support_diagonal"] = (
        {"theta_rad": math.radians(30), "d_m": 0.002 * (i % 5), "legs": ["fl", "rr"]}
        if two_leg
        else None
    )
    b["feet"] = {
        leg: {"x": 0.2 * sx, "y": 0.35 * sy, "z": -0.25 + 0.01 * (k == i % 4)}
        for k, (leg, sx, sy) in enumerate(
            (("fl", 1, 1), ("fr", 1, -1), ("rl", -1, 1), ("rr", -1, -1))
        )
    }
    out["gait"].update(state="walking", phase=i // 100, swing_legs=["fr", "rl"])
    out["diagnostics"]["queue_drops"] = {"zenoh": i // 10}
    out["diagnostics"]["faults"] = ["none"] if i % 3 else []
    return out


def read_all(path: Path) -> list[tuple[str, str, int, int, dict]]:
    """(topic, schema name, log_time, sequence, decoded JSON) via mcap's seeking reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [
            (ch.topic, sc.name if sc else "", m.log_time, m.sequence, json.loads(m.data))
            for sc, ch, m in reader.iter_messages(log_time_order=False)
        ]


def summary_of(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def record_ticks(rec: Recorder, ticks: range) -> list[dict]:
    sent = []
    for i in ticks:
        p = tick(i)
        assert rec.record(T0_NS + i * DT_NS, p)
        sent.append(p)
    return sent


# --------------------------------------------------------------------------- content


def test_every_stream_comes_back_with_identical_json(tmp_path):
    rec = Recorder(make_config(tmp_path)).start()
    sent = record_ticks(rec, range(300))
    rec.close()
    [path] = rec.files
    msgs = read_all(path)
    for stream in STREAMS:
        got = [m for m in msgs if m[0] == stream_topic(stream)]
        assert [m[4] for m in got] == [p[stream] for p in sent]
        assert [m[2] for m in got] == [T0_NS + i * DT_NS for i in range(300)]
        assert [m[3] for m in got] == list(range(300))  # sequence = payload seq
        assert {m[1] for m in got} == {f"titan.{stream}"}
    assert rec.stats()["samples"] == 300 and rec.dropped == 0


def test_schemas_are_valid_json_named_as_documented(tmp_path):
    rec = Recorder(make_config(tmp_path, raw_can=True)).start()
    record_ticks(rec, range(3))
    rec.record_can(T0_NS, "can1", 0x12, b"\x01", True)
    rec.close()
    s = summary_of(rec.files[0])
    by_topic = {ch.topic: (ch, s.schemas[ch.schema_id]) for ch in s.channels.values()}
    for stream in STREAMS:
        ch, schema = by_topic[stream_topic(stream)]
        assert schema.name == f"titan.{stream}" and schema.encoding == "jsonschema"
        assert ch.message_encoding == "json"
        assert ch.metadata["schema_version"] == SCHEMA_VERSION
        assert json.loads(schema.data) == schema_of(stream)
    for topic, name in (
        (TF_TOPIC, "foxglove.FrameTransforms"),
        (LOG_TOPIC, "foxglove.Log"),
        ("/titan/can/can1", "titan.can_frame"),
    ):
        ch, schema = by_topic[topic]
        doc = json.loads(schema.data)
        assert schema.name == name == doc["title"] and schema.encoding == "jsonschema"
        assert doc["type"] == "object" and ch.message_encoding == "json"


def test_frame_transforms_have_foxglove_shape_and_scipy_rotation(tmp_path):
    rec = Recorder(make_config(tmp_path)).start()
    sent = record_ticks(rec, range(200))
    rec.close()
    tfs = [m for m in read_all(rec.files[0]) if m[0] == TF_TOPIC]
    assert len(tfs) == 200 and {m[1] for m in tfs} == {"foxglove.FrameTransforms"}
    for (_, _, log_time, _, msg), p in zip(tfs, sent, strict=True):
        assert set(msg) == {"transforms"}
        frames = {}
        for tr in msg["transforms"]:
            assert set(tr) == {
                "timestamp",
                "parent_frame_id",
                "child_frame_id",
                "translation",
                "rotation",
            }
            ts = tr["timestamp"]
            assert set(ts) == {"sec", "nsec"} and 0 <= ts["nsec"] < 10**9
            assert ts["sec"] * 10**9 + ts["nsec"] == log_time
            q = tr["rotation"]
            assert set(q) == {"x", "y", "z", "w"} and set(tr["translation"]) == {"x", "y", "z"}
            assert math.isclose(math.hypot(*q.values()), 1.0, rel_tol=1e-12)
            frames[tr["child_frame_id"]] = tr
        assert set(frames) == {"body", "body_planned", "zmp"} | {f"foot_{leg}" for leg in LEGS}
        body = frames["body"]
        assert body["parent_frame_id"] == "world"
        assert body["translation"] == p["body"]["estimated"]
        a = p["attitude"]
        ref = Rotation.from_euler("ZYX", [a["yaw_rad"], a["pitch_rad"], a["roll_rad"]])
        got = Rotation.from_quat([body["rotation"][k] for k in "xyzw"])
        assert (ref.inv() * got).magnitude() < 1e-9
        assert frames["body_planned"]["translation"] == p["body"]["planned"]
        assert frames["zmp"]["translation"] == {**p["body"]["zmp"], "z": 0.0}
        for leg in LEGS:
            foot = frames[f"foot_{leg}"]
            assert foot["parent_frame_id"] == "body"
            assert foot["translation"] == p["body"]["feet"][leg]
            assert foot["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def test_quaternion_matches_scipy_over_random_angles():
    rng = np.random.default_rng(7)
    for roll, pitch, yaw in rng.uniform(-3, 3, size=(200, 3)):
        q = quaternion_from_rpy(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12


def test_feet_in_world_frame_and_missing_parts():
    body = tick(3)["body"]
    msg = frame_transforms(5, body, None, feet_frame="world")
    feet = [t for t in msg["transforms"] if t["child_frame_id"].startswith("foot_")]
    assert {t["parent_frame_id"] for t in feet} == {"world"} and len(feet) == 4
    body_tf = next(t for t in msg["transforms"] if t["child_frame_id"] == "body")
    assert body_tf["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}  # no attitude yet
    assert body_tf["timestamp"] == {"sec": 0, "nsec": 5}
    partial = frame_transforms(0, {"estimated": body["estimated"]})
    assert [t["child_frame_id"] for t in partial["transforms"]] == ["body"]
    with pytest.raises(ValueError, match="feet_frame"):
        Recorder(Config(), feet_frame="hip")


def test_log_records_are_foxglove_logs(tmp_path):
    clock = iter(range(T0_NS, T0_NS + 10**12, 1_500_000_001))
    rec = Recorder(make_config(tmp_path), clock_ns=lambda: next(clock)).start()
    logger = logging.getLogger("titan_daemon.test_recorder")
    logger.setLevel(logging.DEBUG)
    handler = RecorderLogHandler(rec, level=logging.DEBUG)
    logger.addHandler(handler)
    try:
        logger.debug("d %d", 1)
        logger.info("i")
        logger.warning("w")
        line = sys._getframe().f_lineno + 1
        logger.error("e")
        logger.critical("c")
        try:
            raise KeyError("boom")
        except KeyError:
            logger.exception("failed")
    finally:
        logger.removeHandler(handler)
    rec.log("warning", "by hand", "service", t_ns=T0_NS + 7, file="x.py", line=3)
    rec.close()
    logs = [m for m in read_all(rec.files[0]) if m[0] == LOG_TOPIC]
    assert {m[1] for m in logs} == {"foxglove.Log"}
    msgs = [m[4] for m in logs]
    assert [m["level"] for m in msgs] == [1, 2, 3, 4, 5, 4, 3]
    assert [m["message"].split("\n")[0] for m in msgs] == [
        "d 1",
        "i",
        "w",
        "e",
        "c",
        "failed",
        "by hand",
    ]
    assert "KeyError: 'boom'" in msgs[5]["message"]
    assert msgs[3]["file"] == __file__ and msgs[3]["line"] == line
    assert msgs[0]["name"] == "titan_daemon.test_recorder" and msgs[6]["name"] == "service"
    for (_, _, log_time, _, m), expected in zip(
        logs[:6], range(T0_NS, 10**30, 1_500_000_001), strict=False
    ):
        assert set(m) == {"timestamp", "level", "message", "name", "file", "line"}
        assert m["timestamp"] == {"sec": expected // 10**9, "nsec": expected % 10**9}
        assert log_time == expected
    assert logs[6][2] == T0_NS + 7


def test_raw_can_frames(tmp_path):
    rec = Recorder(make_config(tmp_path, raw_can=True)).start()
    frames = [
        (T0_NS + k, f"can{k % 2}", 0x100 + k, bytes(range(k % 9)), k % 3 == 0) for k in range(40)
    ]
    for f in frames:
        assert rec.record_can(*f)
    assert rec.record_can(T0_NS, "can0", 0x1FFFFFFF, b"\xff" * 8, False, extended=True)
    rec.close()
    got = [m for m in read_all(rec.files[0]) if m[0].startswith("/titan/can/")]
    assert len(got) == 41
    for (topic, schema, log_time, _, msg), (t, ch, fid, data, rx) in zip(
        got[:40], frames, strict=True
    ):
        assert topic == f"/titan/can/{ch}" and schema == "titan.can_frame"
        assert log_time == t and msg["channel"] == ch and msg["id"] == fid
        assert msg["is_rx"] is rx and msg["extended"] is False and msg["dlc"] == len(data)
        assert base64.b64decode(msg["data"]) == data
        assert msg["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
    assert got[-1][4]["extended"] is True and got[-1][4]["id"] == 0x1FFFFFFF
    # without recorder.raw_can the call is refused and nothing is recorded
    rec2 = Recorder(make_config(tmp_path / "b")).start()
    assert not rec2.record_can(T0_NS, "can0", 1, b"", True)
    rec2.close()
    assert not [m for m in read_all(rec2.files[0]) if m[0].startswith("/titan/can/")]


@pytest.mark.parametrize("encoder", ["stdlib", "default"])
def test_nan_numpy_and_unknown_streams(tmp_path, monkeypatch, encoder):
    if encoder == "stdlib":
        monkeypatch.setattr(recorder, "encode_json", streams._encode_stdlib)
    rec = Recorder(make_config(tmp_path)).start()
    p = tick(1)
    p["attitude"]["phi1_rad"] = float("nan")
    p["attitude"]["roll_rate_radps"] = float("inf")
    p["joints"]["torque_nm"] = np.arange(12, dtype=np.float32) / 4
    p["joints"]["seq"] = np.int64(1)
    rec.record(T0_NS, {**p, "extra": {"seq": 5, "v": [1, 2]}})
    rec.record(T0_NS + 1, {"joints": {"bad": object()}})  # not JSON: rejected, counted
    rec.record(-5, tick(2))  # negative log time: rejected
    rec.close()
    msgs = {m[0]: m for m in read_all(rec.files[0])}
    att = msgs[stream_topic("attitude")][4]
    assert att["phi1_rad"] is None and att["roll_rate_radps"] is None
    assert att["pitch_rad"] == p["attitude"]["pitch_rad"]
    assert msgs[stream_topic("joints")][4]["torque_nm"] == [k / 4 for k in range(12)]
    assert msgs["/titan/extra"][4] == {"seq": 5, "v": [1, 2]} and msgs["/titan/extra"][1] == ""
    assert rec.stats()["rejected"] == 2
    assert rec.stats()["samples"] == 2  # the tick with the bad joints payload still counts


def test_metadata_has_config_and_versions(tmp_path):
    cfg = make_config(tmp_path)
    rec = Recorder(cfg, time_base="sim").start()
    rec.close()
    with open(rec.files[0], "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["titan.config"]["json"]) == to_dict(cfg)
    run = meta["titan.run"]
    assert run["version.mcap"] == importlib.metadata.version("mcap")
    assert run["version.numpy"] == np.__version__
    assert run["version.titan_daemon"] and run["version.python"] == sys.version.split()[0]
    assert run["time_base"] == "sim" and run["file_index"] == "0"
    assert rec.files[0].name.startswith(f"{cfg.robot.id}_") and rec.files[0].suffix == ".mcap"


def test_disabled_recorder_makes_no_file(tmp_path):
    rec = Recorder(make_config(tmp_path, enabled=False)).start()
    assert not rec.record(T0_NS, tick(0)) and not rec.log("info", "x")
    rec.close()
    assert rec.files == [] and not (tmp_path / "rec").exists()


def test_unusable_directory_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("x")
    cfg = make_config(tmp_path)
    cfg = dataclasses.replace(
        cfg, recorder=dataclasses.replace(cfg.recorder, dir=str(tmp_path / "file" / "sub"))
    )
    with pytest.raises(RecorderError, match=r"recorder\.dir"):
        Recorder(cfg).start()


# --------------------------------------------------------------------------- rotation


def _check_rotated(files: list[Path], sent: list[dict]) -> list[list]:
    assert len(files) >= 3
    per_file = []
    for k, path in enumerate(files):
        s = summary_of(path)  # finalized and indexed, or this raises
        assert s is not None and s.statistics.message_count > 0 and s.chunk_indexes
        assert {ch.topic for ch in s.channels.values()} >= {stream_topic(x) for x in STREAMS}
        with open(path, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        assert meta["titan.run"]["file_index"] == str(k) and "titan.config" in meta
        assert meta["titan.run"]["previous_file"] == (files[k - 1].name if k else "")
        assert path.name.endswith(f"_{k:03d}.mcap")
        per_file.append(read_all(path))
    union = [m for msgs in per_file for m in msgs]
    for stream in STREAMS:
        got = [m[4] for m in union if m[0] == stream_topic(stream)]
        assert got == [p[stream] for p in sent]  # every message once, in order
    assert sum(1 for m in union if m[0] == TF_TOPIC) == len(sent)
    return per_file


def test_rotation_by_size(tmp_path):
    rec = Recorder(
        make_config(tmp_path, rotate_mb=1.0), compression="none", chunk_size=64 << 10
    ).start()
    sent = record_ticks(rec, range(700))  # ~4 MiB uncompressed
    rec.close()
    for path in rec.files[:-1]:
        assert 1 << 20 <= path.stat().st_size < (1 << 20) + (200 << 10)
    _check_rotated(rec.files, sent)


def test_rotation_by_time(tmp_path):
    rec = Recorder(make_config(tmp_path, rotate_s=1.0, raw_can=True)).start()
    sent = []
    for i in range(1600):  # 3.2 s of log time -> 4 files
        sent += record_ticks(rec, range(i, i + 1))
        if i % 10 == 0:
            rec.record_can(T0_NS + i * DT_NS, "can2", i, b"\x07", False)
    rec.log("info", "rotation does not follow the log clock", t_ns=T0_NS + 10**13)
    rec.close()
    per_file = _check_rotated(rec.files, sent)
    assert len(rec.files) == 4
    for msgs in per_file:
        times = [m[2] for m in msgs if m[0] != LOG_TOPIC]
        assert max(times) - min(times) < 10**9
        # the CAN channel is registered again in every file (each file stands alone)
        assert {m[1] for m in msgs if m[0] == "/titan/can/can2"} == {"titan.can_frame"}
    can = [m[4]["id"] for msgs in per_file for m in msgs if m[0] == "/titan/can/can2"]
    assert can == list(range(0, 1600, 10))


# --------------------------------------------------------------------------- queue


@pytest.mark.timeout(20)
def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    gate = threading.Event()
    rec = Recorder(make_config(tmp_path, queue_size=16), write_hook=lambda item: gate.wait(10))
    rec.start()
    accepted = [i for i in range(200) if rec.record(T0_NS + i * DT_NS, tick(i))]
    logs_ok = sum(rec.log("info", f"m{k}") for k in range(10))
    assert len(accepted) + rec.stats()["dropped_samples"] == 200
    assert 16 <= len(accepted) <= 17  # the queue, plus the one the writer holds
    assert logs_ok == 0 and rec.stats()["dropped_logs"] == 10
    assert rec.dropped == 200 - len(accepted) + 10
    gate.set()
    rec.close()
    got = [m[3] for m in read_all(rec.files[0]) if m[0] == stream_topic("joints")]
    assert got == accepted


@pytest.mark.timeout(20)
def test_flushes_by_itself_every_flush_s(tmp_path):
    rec = Recorder(make_config(tmp_path, flush_s=0.2)).start()
    record_ticks(rec, range(50))
    copy = tmp_path / "copy.mcap"
    deadline = time.monotonic() + 10
    saved = 0
    while saved < 50 and time.monotonic() < deadline:
        time.sleep(0.1)
        copy.write_bytes(rec.files[0].read_bytes())  # what a crash now would leave
        r = logtools.recover(copy, tmp_path / "out.mcap", force=True)
        saved = r.topics.get(stream_topic("joints"), 0)
    rec.close()
    assert saved == 50 and rec.stats()["flushes"] >= 1


# --------------------------------------------------------------------------- recovery


def _nonseeking_count(path: Path) -> int:
    """Messages mcap's own NonSeekingReader gets out of a damaged file."""
    n = 0
    with open(path, "rb") as f:
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += 1
        except (McapError, struct.error, Exception):  # zstd raises its own error types
            pass
    return n


@pytest.mark.timeout(60)
def test_truncated_anywhere_recovers_everything_before_the_last_flush(tmp_path):
    rec = Recorder(make_config(tmp_path, raw_can=True), chunk_size=8 << 10).start()
    flushed: list[tuple[int, int]] = []  # (file size after a flush, messages up to it)
    for batch in range(6):
        for i in range(batch * 15, batch * 15 + 15):
            rec.record(T0_NS + i * DT_NS, tick(i))
            rec.record_can(T0_NS + i * DT_NS, "can0", i, bytes([i % 256]), True)
        rec.log("info", f"batch {batch}")
        assert rec.flush()
        flushed.append((rec.files[0].stat().st_size, rec.stats()["messages"]))
    rec.close()
    full_path = rec.files[0]
    full = full_path.read_bytes()
    reference = read_all(full_path)  # file order = the order of the flushes
    total = len(reference)
    assert total == flushed[-1][1]

    positions = set(range(0, 40)) | set(range(0, len(full), max(1, len(full) // 120)))
    for size, _ in flushed:
        positions |= set(range(max(0, size - 25), min(len(full), size + 25)))
    positions.add(len(full))
    cut = tmp_path / "cut.mcap"
    out = tmp_path / "cut.recovered.mcap"
    for p in sorted(positions):
        cut.write_bytes(full[:p])
        if p < 8:  # not even the magic
            with pytest.raises(logtools.NotMcapError):
                logtools.recover(cut, out, force=True)
            continue
        r = logtools.recover(cut, out, force=True)
        expected_min = max([n for size, n in flushed if size <= p], default=0)
        assert expected_min <= r.messages <= total, p
        got = read_all(out)  # the output is finalized and indexed
        assert len(got) == r.messages and summary_of(out).statistics.message_count == r.messages
        # a prefix of what was written, byte for byte in content and timing
        assert [(m[0], m[2], m[3], m[4]) for m in got] == [
            (m[0], m[2], m[3], m[4]) for m in reference[: r.messages]
        ], p
        if p % 7 == 0:  # mcap's NonSeekingReader as an independent count
            assert r.messages == _nonseeking_count(cut), p
    with open(out, "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert names == ["titan.run", "titan.config", "titan.recovery"]


def test_a_corrupt_chunk_is_skipped_and_the_rest_kept(tmp_path):
    rec = Recorder(make_config(tmp_path)).start()
    bounds = [0]  # cumulative message counts at each flush: one chunk per batch
    for batch in range(5):
        record_ticks(rec, range(batch * 20, batch * 20 + 20))
        assert rec.flush()
        bounds.append(rec.stats()["messages"])
    rec.close()
    path = rec.files[0]
    reference = read_all(path)
    chunks = sorted(summary_of(path).chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) == 5
    data = bytearray(path.read_bytes())
    bad = chunks[2]
    data[bad.chunk_start_offset + bad.chunk_length - 10] ^= 0xFF  # in the compressed data
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data[: len(data) - 100]))  # and cut off the summary too
    r = logtools.recover(broken, tmp_path / "fixed.mcap")
    assert r.bad_chunks == 1
    kept = reference[: bounds[2]] + reference[bounds[3] :]
    assert [(m[0], m[2], m[4]) for m in read_all(tmp_path / "fixed.mcap")] == [
        (m[0], m[2], m[4]) for m in kept
    ]


CHILD = textwrap.dedent(
    """
    import dataclasses, os, struct, sys, time
    from titan_daemon.config import Config
    from titan_daemon.recording.writer import Recorder
    from titan_daemon.runtime.streams import STREAMS, example_payload
    cfg = Config()
    cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(
        cfg.recorder, dir=sys.argv[1], flush_s=float(sys.argv[3])))
    rec = Recorder(cfg).start()
    fd = os.open(sys.argv[2], os.O_RDWR)
    period = 0.002
    start = time.monotonic()
    for i in range(10**6):
        rec.record(time.time_ns(), {s: example_payload(s, i * period, i) for s in STREAMS})
        os.pwrite(fd, struct.pack("<q", i), 0)  # the last tick handed to the recorder
        delay = start + (i + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    """
)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_sigkill_loses_at_most_the_last_flush_period(tmp_path):
    flush_s = 0.5
    seq_file = tmp_path / "seq"
    seq_file.write_bytes(struct.pack("<q", -1))
    rec_dir = tmp_path / "rec"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(rec_dir), str(seq_file), str(flush_s)]
    )
    try:
        deadline = time.monotonic() + 30
        while struct.unpack("<q", seq_file.read_bytes())[0] < 0:
            assert child.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        time.sleep(2.0)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
    last = struct.unpack("<q", seq_file.read_bytes())[0]
    [path] = list(rec_dir.glob("*.mcap"))
    assert not logtools.file_info(path)["finalized"]
    r = logtools.recover(path)
    assert Path(r.output) == path.with_name(path.name[:-5] + ".recovered.mcap")
    for stream in STREAMS:
        seqs = [m[3] for m in read_all(Path(r.output)) if m[0] == stream_topic(stream)]
        assert seqs == list(range(len(seqs)))  # no gap, no duplicate
        lost = last + 1 - len(seqs)
        # the last flush period, plus scheduling slack on a loaded machine
        assert 0 <= lost <= (flush_s + 0.3) / 0.002, (stream, last, len(seqs))
    assert last > 500  # it really ran at about 500 Hz for about 2 s


# --------------------------------------------------------------------------- commands


def _finished_file(tmp_path: Path, n: int = 400, streams=STREAMS) -> Path:
    rec = Recorder(make_config(tmp_path)).start()
    for i in range(n):
        p = tick(i)
        rec.record(T0_NS + i * DT_NS, {s: p[s] for s in streams})
    rec.log("info", "hello")
    rec.close()
    return rec.files[0]


def test_log_info_matches_the_reader(tmp_path, capsys):
    path = _finished_file(tmp_path)
    msgs = read_all(path)
    times = [m[2] for m in msgs]
    counts: dict[str, int] = {}
    for m in msgs:
        counts[m[0]] = counts.get(m[0], 0) + 1
    assert main(["log", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["finalized"] is True and info["messages"] == len(msgs)
    assert info["start_ns"] == min(times) and info["end_ns"] == max(times)
    assert info["duration_s"] == pytest.approx((max(times) - min(times)) / 1e9)
    assert {t["topic"]: t["messages"] for t in info["topics"]} == counts
    joints = next(t for t in info["topics"] if t["topic"] == stream_topic("joints"))
    assert joints["schema"] == "titan.joints"
    assert joints["rate_hz"] == pytest.approx(400 / info["duration_s"])
    assert info["missing_streams"] == [] and set(info["metadata"]) == {"titan.run", "titan.config"}
    # the text form shows the same numbers
    assert main(["log", "info", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"{len(msgs)} in" in text and "finalized" in text and "NOT" not in text
    assert f"({info['duration_s']:.3f} s)" in text

    # cut mid-file: the scan agrees with mcap's NonSeekingReader and says what to do
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    info = logtools.file_info(cut)
    assert info["finalized"] is False and info["messages"] == _nonseeking_count(cut)
    assert info["scan"]["unreadable_tail_bytes"] > 0
    assert main(["log", "info", str(cut)]) == 0
    assert "log recover" in capsys.readouterr().out


def test_log_info_says_what_is_missing(tmp_path, capsys):
    path = _finished_file(tmp_path, n=10, streams=("joints", "gait"))
    assert main(["log", "info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "missing     streams attitude, body, diagnostics" in text
    info = logtools.file_info(path)
    assert info["has_transforms"] is False and info["can_topics"] == []


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def test_log_plot_writes_a_png(tmp_path, capsys):
    path = _finished_file(tmp_path)
    png = tmp_path / "plot.png"
    assert main(["log", "plot", str(path), "--out", str(png)]) == 0
    assert _png_size(png) == (1000, 1100) and png.stat().st_size > 20_000
    assert "missing" not in capsys.readouterr().err
    # a file without the plotted streams still gives a PNG and says what is missing
    sparse = _finished_file(tmp_path / "sparse", n=10, streams=("joints",))
    png2 = tmp_path / "sparse.png"
    assert main(["log", "plot", str(sparse), "--out", str(png2)]) == 0
    assert _png_size(png2) == (1000, 1100)
    err = capsys.readouterr().err
    assert "/titan/attitude (phi1)" in err and "/titan/body" in err


def test_log_plot_data_against_payloads(tmp_path):
    path = _finished_file(tmp_path, n=250)
    data = logtools._collect_plot_data(path)
    sent = [tick(i) for i in range(250)]
    assert [row[1] for row in data["attitude"]] == [p["attitude"]["phi1_rad"] for p in sent]
    for row, p in zip(data["body"], sent, strict=True):
        sd, z = p["body"]["support_diagonal"], p["body"]["zmp"]
        if sd is None:
            assert math.isnan(row[1])
        else:  # distance of the ZMP from the line cos(th) x + sin(th) y = d
            th = sd["theta_rad"]
            n = np.array([math.cos(th), math.sin(th)])
            foot = n * sd["d_m"]  # the point of the line nearest the origin
            assert row[1] == pytest.approx(float(n @ (np.array([z["x"], z["y"]]) - foot)))


def test_exit_codes_for_bad_files(tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    missing = tmp_path / "missing.mcap"
    for action in (["info"], ["recover"], ["plot", "--out", str(tmp_path / "x.png")]):
        assert main(["log", action[0], str(missing), *action[1:]]) == 2
        assert "no such file" in capsys.readouterr().err
        assert main(["log", action[0], str(text), *action[1:]]) == 1
        assert "not an MCAP file" in capsys.readouterr().err
        assert main(["log", action[0], str(empty), *action[1:]]) == 1
        assert main(["log", action[0], str(tmp_path), *action[1:]]) == 2
        assert "not a regular file" in capsys.readouterr().err
    good = _finished_file(tmp_path / "g", n=5)
    assert main(["log", "recover", str(good)]) == 0
    assert "saved" in capsys.readouterr().out
    assert main(["log", "recover", str(good)]) == 2  # the default output exists now
    assert "--force" in capsys.readouterr().err
    assert main(["log", "recover", str(good), "-o", str(good)]) == 2
    assert main(["log", "recover", str(good), "--force"]) == 0
    assert not list(good.parent.glob("*.part"))


def test_recover_of_a_complete_file_keeps_everything(tmp_path, capsys):
    path = _finished_file(tmp_path, n=50)
    out = tmp_path / "again.mcap"
    assert main(["log", "recover", str(path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    n = len(read_all(path))
    assert f"saved {n} messages" in text and "complete" in text
    assert [m[1:] for m in read_all(out)] == [m[1:] for m in read_all(path)]
    s_in, s_out = summary_of(path), summary_of(out)
    assert sorted(x.name for x in s_in.schemas.values()) == sorted(
        x.name for x in s_out.schemas.values()
    )
    assert os.path.getsize(out) > 0
