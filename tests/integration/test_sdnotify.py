"""sd_notify against a fake NOTIFY_SOCKET (path and abstract), as systemd would read it."""

from __future__ import annotations

import itertools
import os
import socket
import uuid

import pytest

from titan_daemon.service.sdnotify import Notifier


class FakeSystemd:
    """The receiving end of NOTIFY_SOCKET: one datagram per notification."""

    def __init__(self, address: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(1.0)

    def recv(self) -> dict[str, str]:
        data = self.sock.recv(4096).decode()
        return dict(line.split("=", 1) for line in data.split("\n"))

    def pending(self) -> int:
        self.sock.setblocking(False)
        n = 0
        try:
            while True:
                self.sock.recv(4096)
                n += 1
        except BlockingIOError:
            return n
        finally:
            self.sock.settimeout(1.0)

    def close(self):
        self.sock.close()


@pytest.fixture(params=["path", "abstract"])
def fake(request, tmp_path):
    if request.param == "path":
        path = str(tmp_path / "notify")
        sd, env = FakeSystemd(path), path
    else:
        name = f"titan-test-{uuid.uuid4().hex}"
        sd, env = FakeSystemd("\0" + name), "@" + name
    yield sd, env
    sd.close()


@pytest.mark.timeout(5)
def test_ready_status_watchdog_stopping_arrive_as_systemd_reads_them(fake):
    sd, address = fake
    n = Notifier({"NOTIFY_SOCKET": address})
    assert n.enabled
    assert n.ready("standing, 500 Hz")
    assert sd.recv() == {"READY": "1", "STATUS": "standing, 500 Hz"}
    assert n.status("walking\n 499.8 Hz")  # one line: systemd shows STATUS verbatim
    assert sd.recv() == {"STATUS": "walking 499.8 Hz"}
    assert n.watchdog()
    assert sd.recv() == {"WATCHDOG": "1"}
    assert n.stopping("sitting down")
    assert sd.recv() == {"STOPPING": "1", "STATUS": "sitting down"}
    assert n.extend_timeout(2.5)
    assert sd.recv() == {"EXTEND_TIMEOUT_USEC": "2500000"}
    assert n.sent == 5 and n.errors == 0
    n.close()


def test_no_notify_socket_is_a_noop():
    n = Notifier({})
    assert not n.enabled and not n.watchdog_enabled
    assert n.ready() is False and n.watchdog() is False and n.stopping() is False
    n.on_tick(0.0, healthy=True)
    assert n.sent == 0 and not n.ready_sent


def test_unsupported_notify_socket_is_ignored():
    assert not Notifier({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


def test_send_failure_is_counted_not_raised(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert n.ready() is False
    assert n.watchdog() is False
    assert n.errors == 2 and not n.ready_sent


def test_bad_lines_are_a_programming_error():
    n = Notifier({"NOTIFY_SOCKET": "/nonexistent"})
    with pytest.raises(ValueError):
        n.notify("READY")
    with pytest.raises(ValueError):
        n.notify("STATUS=a\nREADY=1")


@pytest.mark.parametrize(
    ("env", "timeout"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, None),  # for another process
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_from_environment(env, timeout):
    n = Notifier({"NOTIFY_SOCKET": "/run/x", **env})
    assert n.watchdog_timeout_s == timeout
    assert n.watchdog_interval_s == (None if timeout is None else timeout / 2)


def test_watchdog_pid_compares_with_the_given_pid():
    env = {"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "4242"}
    assert Notifier(env, pid=4242).watchdog_enabled
    assert not Notifier(env, pid=4243).watchdog_enabled


@pytest.mark.timeout(5)
def test_on_tick_ready_after_first_healthy_tick_and_pings_only_while_healthy(fake):
    sd, address = fake
    n = Notifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "1000000"})  # ping every 0.5 s
    n.on_tick(0.000, healthy=False)  # starting up: nothing yet
    assert sd.pending() == 0
    n.on_tick(0.002, healthy=True, status="standing 500 Hz")
    assert sd.recv() == {"READY": "1", "WATCHDOG": "1", "STATUS": "standing 500 Hz"}
    t, sent = 0.002, []
    for k in range(1, 1501):  # 3 s at 500 Hz; unhealthy between 1.0 s and 2.0 s
        t = 0.002 + k * 0.002
        before = n.sent
        n.on_tick(t, healthy=not 1.0 <= t < 2.0)
        if n.sent > before:
            sent.append(round(t, 3))
    assert all(sd.recv() == {"WATCHDOG": "1"} for _ in sent)
    before_fault = [s for s in sent if s < 1.0]
    after_fault = [s for s in sent if s >= 2.0]
    assert len(before_fault) + len(after_fault) == len(sent), "pinged while unhealthy"
    for window in (before_fault, after_fault):
        gaps = [b - a for a, b in itertools.pairwise(window)]
        assert all(0.5 <= g <= 0.5 + 0.0021 for g in gaps), gaps  # every 0.5 s, to a tick
    assert before_fault and 0.5 <= before_fault[0] - 0.002 <= 0.5021
    assert after_fault[0] == pytest.approx(2.0, abs=0.0021)  # at once when healthy again
    assert len(after_fault) == 3  # 2.0, 2.5, 3.0
