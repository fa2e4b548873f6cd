"""Fixtures for the SocketCAN suite: real vcan links, peer processes, link faults.

The suite needs the links vcan0..vcan3 up (``scripts/test-vcan`` creates them natively as
root or inside a throwaway VM). Without them every test skips, unless the environment sets
``TITAN_VCAN_REQUIRED=1`` (the script does): then a missing link, or any skip, is a failure,
so a green run always means the frames really crossed a kernel CAN socket.
"""

from __future__ import annotations

import os
import selectors
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
PEER = Path(__file__).with_name("vcan_peer.py")
VCAN_CHANNELS: tuple[str, ...] = tuple(
    os.environ.get("TITAN_VCAN_CHANNELS", "vcan0,vcan1,vcan2,vcan3").split(",")
)
REQUIRED = os.environ.get("TITAN_VCAN_REQUIRED") == "1"
# Kernel ARPHRD_CAN (include/uapi/linux/if_arp.h): the link type of every CAN netdev.
ARPHRD_CAN = 280
IFF_UP = 0x1
# Under TCG emulation a Python start-up with python-can takes seconds: generous, but bounded.
READY_TIMEOUT_S = 90.0


def _link_problem(channel: str) -> str | None:
    """Why ``channel`` is not a usable CAN link, or None when it is up."""
    sysdir = Path("/sys/class/net") / channel
    if not sysdir.exists():
        return f"no network interface {channel}"
    if int((sysdir / "type").read_text()) != ARPHRD_CAN:
        return f"{channel} is not a CAN interface"
    if not int((sysdir / "flags").read_text(), 16) & IFF_UP:
        return f"{channel} is down"
    return None


def _socketcan_problem() -> str | None:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError) as exc:
        return f"this kernel has no CAN_RAW sockets ({exc})"
    return None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """With TITAN_VCAN_REQUIRED=1 a skipped vcan test is reported as a failure."""
    outcome = yield
    report = outcome.get_result()
    if REQUIRED and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = f"skipped although TITAN_VCAN_REQUIRED=1: {reason}"


@pytest.fixture(scope="session")
def vcan_channels() -> tuple[str, ...]:
    """The four vcan channel names, after checking that each link exists and is up."""
    problems = [p for p in [_socketcan_problem(), *map(_link_problem, VCAN_CHANNELS)] if p]
    if problems:
        message = "; ".join(problems) + " (run scripts/test-vcan)"
        if REQUIRED:
            pytest.fail(message, pytrace=False)
        pytest.skip(message)
    return VCAN_CHANNELS


def open_bus(channel: str, **kwargs) -> can.BusABC:
    """A raw python-can SocketCAN bus that ignores every can.conf / CAN_* setting."""
    return can.Bus(interface="socketcan", channel=channel, ignore_config=True, **kwargs)


@pytest.fixture
def raw_bus(vcan_channels) -> Iterator:
    """Factory for raw SocketCAN buses, all shut down at teardown."""
    buses: list[can.BusABC] = []

    def make(channel: str, **kwargs) -> can.BusABC:
        bus = open_bus(channel, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


class Peer:
    """A child process on the vcan links, started and ready (it printed its ready line).

    Its stdout is drained by a thread into ``lines`` so the child never blocks on a full
    pipe and its last words (counters, errors) are there for assertions and diagnostics.
    """

    def __init__(self, argv: list[str], ready: str, env: dict[str, str] | None = None):
        """Start ``argv``; wait for a line containing ``ready`` (case-insensitive)."""
        self.argv = argv
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            argv,
            cwd=REPO_ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self._wait_ready(ready)
        self._drain = threading.Thread(target=self._drain_stdout, daemon=True)
        self._drain.start()

    def _wait_ready(self, ready: str) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while time.monotonic() < deadline:
                if not sel.select(timeout=deadline - time.monotonic()):
                    break
                line = self.proc.stdout.readline()
                if not line:  # EOF: the child died before it was ready
                    break
                self.lines.append(line.rstrip("\n"))
                if ready.lower() in line.lower():
                    return
        self.stop()
        output = "\n".join(self.lines)
        raise RuntimeError(f"peer {self.argv} not ready within {READY_TIMEOUT_S} s:\n{output}")

    def _drain_stdout(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait(self, timeout_s: float) -> int:
        """Wait for the child to exit by itself; returns its exit status."""
        rc = self.proc.wait(timeout=timeout_s)
        self._drain.join(timeout=5.0)
        return rc

    def stop(self) -> None:
        """Terminate (then kill) the child if it still runs."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10.0)
        if self.proc.stdout:
            self.proc.stdout.close()

    @property
    def output(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def spawn(vcan_channels) -> Iterator:
    """Factory: ``spawn(argv, ready="READY")`` starts a child and waits for its ready line.

    ``argv`` starting with "-m" or a path runs under this interpreter. Every child is
    stopped at teardown.
    """
    peers: list[Peer] = []

    def start(argv: list[str], ready: str = "READY", env: dict[str, str] | None = None) -> Peer:
        peer = Peer([sys.executable, *argv], ready, env)
        peers.append(peer)
        return peer

    yield start
    for peer in peers:
        peer.stop()


@pytest.fixture
def titan_sim(spawn, vcan_channels):
    """Factory: ``titan_sim(*overrides)`` starts ``titan-sim`` on the vcan links (no status
    lines, a generous silence limit) with extra ``--set`` overrides, and waits until it is
    ready."""

    def start(*overrides: str) -> Peer:
        argv = ["-m", "sim_bus.cli", "--interface", "socketcan"]
        argv += ["--channels", ",".join(vcan_channels), "--status-interval", "0"]
        for o in ("can.silent_after_s=30", *overrides):
            argv += ["--set", o]
        return spawn(argv, ready="SIGTERM or SIGINT stops")

    return start


@pytest.fixture
def peer_script() -> str:
    """Path of tests/support/vcan_peer.py, the plain python-can helper process."""
    return str(PEER)


def vcan_config(*overrides: str):
    """The default robot config on vcan0..vcan3 (``--set`` style overrides applied).

    Deadlines are widened for the emulated VM, where a round trip through another process
    takes milliseconds, not the 1.5 ms of the real robot: the tests are about I/O
    behaviour, not latency. Silence supervision is pushed out of the way unless a test
    sets it.
    """
    from tests.support.responder import remap_channels
    from titan_daemon.config import load_config

    config = load_config(None, ["can.silent_after_s=30", *overrides])
    return remap_channels(config, VCAN_CHANNELS)


@pytest.fixture
def make_config(vcan_channels):
    """:func:`vcan_config` as a fixture (after checking the links)."""
    return vcan_config


def set_link(channel: str, state: str) -> None:
    """``ip link set dev <channel> up|down`` (needs CAP_NET_ADMIN)."""
    ip = shutil.which("ip") or "/sbin/ip"
    subprocess.run([ip, "link", "set", "dev", channel, state], check=True, timeout=30)


@pytest.fixture
def link_control(vcan_channels) -> Iterator:
    """``down(ch)`` / ``up(ch)`` for vcan links; every link is brought back up at teardown."""
    if os.geteuid() != 0:
        message = "taking a vcan link down needs root (CAP_NET_ADMIN)"
        if REQUIRED:
            pytest.fail(message, pytrace=False)
        pytest.skip(message)
    touched: set[str] = set()

    class Links:
        @staticmethod
        def down(channel: str) -> None:
            touched.add(channel)
            set_link(channel, "down")

        @staticmethod
        def up(channel: str) -> None:
            set_link(channel, "up")

    yield Links
    for channel in touched:
        set_link(channel, "up")
