"""The MCAP recorder in a child process: what it writes is read back with the mcap reader;
bad directories, a daemon killed mid-run and a stalled writer."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.reader import make_reader

from titan_daemon.config import load_config
from titan_daemon.recording.process import RecorderProcess
from titan_daemon.recording.writer import RecorderError


def _cfg(tmp_path, *extra):
    return load_config(None, [f"recorder.dir={tmp_path}", *extra])


def _payloads(k: int) -> dict:
    head = {"t": k * 0.002, "seq": k, "schema": 1}
    return {
        "attitude": {**head, "roll_rad": 0.001 * k, "pitch_rad": -0.002 * k, "yaw_rad": 0.0},
        "gait": {**head, "phase": k // 250, "duty_factor": 0.5},
    }


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    return summary, msgs


@pytest.mark.timeout(60)
def test_what_the_process_writes_is_what_was_recorded(tmp_path):
    rec = RecorderProcess(_cfg(tmp_path)).start()
    try:
        t0 = time.time_ns()
        n = 300
        for k in range(n):
            assert rec.record(t0 + k * 2_000_000, _payloads(k))
        assert rec.log("warning", "a warning from the test", t_ns=t0 + 1)
        assert rec.flush(timeout=10.0)
        st = rec.stats()
        assert st["samples"] == n and st["dropped"] == 0 and st["process"]
        assert rec.writer_alive and len(rec.files) == 1
    finally:
        rec.close()
    assert not rec.writer_alive or rec._proc.poll() is not None
    summary, msgs = _read(rec.files[0])
    assert summary is not None  # finalized: summary and index
    att = [(t, json.loads(d)) for topic, t, d in msgs if topic == "/titan/attitude"]
    assert [t for t, _ in att] == [t0 + k * 2_000_000 for k in range(n)]
    assert [p["roll_rad"] for _, p in att] == [0.001 * k for k in range(n)]
    logs = [json.loads(d) for topic, _, d in msgs if topic == "/titan/log"]
    assert any(entry["message"] == "a warning from the test" for entry in logs)


@pytest.mark.timeout(60)
def test_a_directory_that_cannot_be_made_fails_at_start(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(RecorderError) as e:
        RecorderProcess(_cfg(tmp_path / "file" / "rec")).start()
    assert "file" in str(e.value)


@pytest.mark.timeout(60)
def test_disabled_records_nothing(tmp_path):
    rec = RecorderProcess(_cfg(tmp_path, "recorder.enabled=false")).start()
    assert not rec.record(0, _payloads(0)) and rec.files == [] and rec.writer_alive
    rec.close()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.timeout(90)
def test_the_file_is_finalized_when_the_daemon_is_killed(tmp_path):
    script = textwrap.dedent(
        f"""
        import os, signal, sys, time
        from titan_daemon.config import load_config
        from titan_daemon.recording.process import RecorderProcess
        rec = RecorderProcess(load_config(None, ["recorder.dir={tmp_path}"])).start()
        for k in range(200):
            rec.record(time.time_ns(), {{"gait": {{"t": k, "seq": k, "phase": k}}}})
        print(rec.files[0], flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == -signal.SIGKILL
    path = r.stdout.strip()
    deadline = time.monotonic() + 30
    summary = None
    while time.monotonic() < deadline:  # the orphaned writer sees end of file and finalizes
        try:
            summary, msgs = _read(path)
        except Exception:
            summary = None
        if summary is not None:
            break
        time.sleep(0.2)
    assert summary is not None, "the killed daemon's recording was not finalized"
    assert sum(1 for topic, _, _ in msgs if topic == "/titan/gait") == 200


@pytest.mark.timeout(90)
def test_a_stalled_writer_drops_and_counts_and_never_blocks(tmp_path):
    rec = RecorderProcess(_cfg(tmp_path)).start()
    big = {"joints": {"t": 0.0, "seq": 0, "position_rad": [0.123456789] * 4000}}
    os.kill(rec._proc.pid, signal.SIGSTOP)
    try:
        sent = dropped = 0
        t = time.monotonic()
        while dropped == 0 and time.monotonic() - t < 30:
            if rec.record(time.time_ns(), big):
                sent += 1
            else:
                dropped += 1
        assert dropped == 1 and sent > 0  # full: refused at once, not waited for
        assert time.monotonic() - t < 30
    finally:
        os.kill(rec._proc.pid, signal.SIGCONT)
    assert rec.flush(timeout=30.0)
    st = rec.stats()
    assert st["samples"] == sent and st["dropped_socket"]["samples"] == 1
    assert rec.dropped == 1
    rec.close()
    _, msgs = _read(rec.files[0])
    assert sum(1 for topic, _, _ in msgs if topic == "/titan/joints") == sent
