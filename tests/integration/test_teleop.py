"""``titan-daemon teleop`` against a real server on loopback: the Zenoh transport (replies,
refusals, no reply) and the whole command on a pseudo-terminal (keys in, velocity
commands at the rate, the final zero, the terminal restored, the status line)."""

from __future__ import annotations

import argparse
import io
import itertools
import json
import os
import sys
import termios
import threading
import time

import pytest

from tests.support.daemon import stand_in_server
from titan_daemon.runtime.streams import example_payload
from titan_daemon.telemetry import teleop as tp
from titan_daemon.telemetry.commands import CommandLimits
from titan_daemon.telemetry.server import TelemetryServer
from titan_daemon.telemetry.session import KeySpace, client_config
from titan_daemon.telemetry.teleop import ZERO, Teleop, ZenohTransport


class Handler:
    def __init__(self):
        self.calls = []
        self.lock = threading.Lock()

    def handle_command(self, verb, payload):
        with self.lock:
            self.calls.append((time.monotonic(), verb, payload))
        if verb == "velocity":
            return {
                "ok": True,
                "state": "walking",
                "velocity": {"vx_mps": 0.0, "vy_mps": 0.0, "wz_radps": 0.0, **payload},
                "applies": "at the next cycle boundary",
            }
        return {"ok": True, "state": "damping"}


@pytest.fixture
def daemon():
    """A server with a handler, publishing a gait stream that has the velocity object."""
    handler = Handler()

    def tick(i: int) -> dict:
        gait = example_payload("gait", t=i * 0.01, seq=i)
        gait["state"] = "walking"
        gait["velocity"] = {
            "commanded": {"vx_mps": 0.05, "vy_mps": 0.0, "wz_radps": 0.0},
            "measured": {"vx_mps": 0.048, "vy_mps": 0.001, "wz_radps": -0.002},
        }
        return {"gait": gait}

    with stand_in_server(handler, {"state": "walking"}, tick, 0.01) as ep:
        yield ep, handler


@pytest.mark.timeout(20)
def test_transport_replies_refusals_and_no_reply(daemon):
    import zenoh

    ep, handler = daemon
    replies = []
    session = zenoh.open(client_config(ep))
    try:
        transport = ZenohTransport(
            session, KeySpace("t1"), lambda v, r: replies.append((v, r)), timeout_s=1.0
        )
        transport.send("velocity", {"vx_mps": 0.1, "wz_radps": 0.0})
        transport.send("velocity", {"vy_mps": 0.1})  # refused by the server's parser
        transport.send("estop", {})
        assert transport.flush(5.0)
        nobody = ZenohTransport(
            session, KeySpace("other"), lambda v, r: replies.append((v, r)), timeout_s=0.5
        )
        nobody.send("velocity", ZERO)
        assert nobody.flush(5.0)
    finally:
        session.close()
    by_payload = {json.dumps(r, sort_keys=True): v for v, r in replies}
    assert len(replies) == 4
    ok = next(r for v, r in replies if v == "velocity" and r and r["ok"])
    assert ok["applies"] == "at the next cycle boundary"
    refused = next(r for v, r in replies if v == "velocity" and r and not r["ok"])
    assert "lateral stepping is not built" in refused["error"]
    assert any(v == "estop" and r["ok"] for v, r in replies if r)
    assert by_payload["null"] == "velocity"  # no reply from robot "other"
    assert [c[1:] for c in handler.calls if c[1] == "velocity"] == [
        ("velocity", {"vx_mps": 0.1, "wz_radps": 0.0})
    ]


@pytest.mark.timeout(30)
def test_teleop_on_a_terminal_drives_the_daemon(daemon, monkeypatch):
    ep, handler = daemon
    master, slave = os.openpty()
    stdin = os.fdopen(slave, "r")
    monkeypatch.setattr(sys, "stdin", stdin)
    before = termios.tcgetattr(slave)
    out = io.StringIO()
    monkeypatch.setenv("COLUMNS", "200")  # the status line is cut to the terminal's width

    def type_keys():
        time.sleep(0.5)
        os.write(master, b"w")
        time.sleep(1.0)
        os.write(master, b"q")

    typist = threading.Thread(target=type_keys, daemon=True)
    p = argparse.ArgumentParser()
    tp.register(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["teleop", "--connect", ep, "--robot", "t1", "--rate-hz", "10"])
    try:
        typist.start()
        assert tp.run_teleop(args, out=out) == 0
        assert termios.tcgetattr(slave) == before  # the terminal's mode is back
    finally:
        typist.join(timeout=5)
        stdin.close()
        os.close(master)
    sent = [(t, p) for t, v, p in handler.calls if v == "velocity"]
    moving = [t for t, p in sent if p == {"vx_mps": 0.05, "wz_radps": 0.0}]
    assert 7 <= len(moving) <= 12  # 1 s at 10 Hz
    gaps = [b - a for a, b in itertools.pairwise(moving)]
    assert max(gaps) < 0.3  # steady, well within the 1 s dead-man
    assert sent[-1][1] == ZERO  # quit sends zero
    text = out.getvalue()
    assert "w/↑ faster" in text  # the keys' help
    last = text.rsplit("\r", 1)[-1]
    assert "state walking" in last and "send vx 0.00 wz +0.00" in last  # after quit
    assert "robot vx 0.05 wz +0.00" in last and "measured vx 0.05 vy 0.00 wz -0.00" in last
    assert "applies at the next cycle boundary" in last


def test_the_teleop_limits_are_the_configs():
    # the same limits object the daemon's server builds from that config
    from titan_daemon.config import load_config

    cfg = load_config(None, ["gait.max_speed_mps=0.1"])
    t = Teleop(CommandLimits.from_config(cfg))
    for _ in range(5):
        t.key("w")
    assert t.vx_mps == 0.1
    assert TelemetryServer.from_config(cfg).limits == CommandLimits.from_config(cfg)
