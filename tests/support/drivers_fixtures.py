"""Test rig for the drivers: config, bus manager, joint bus, sensor reader, scripted
responder and fault injection, on python-can's ``virtual`` interface by default.

The same test bodies run over SocketCAN (vcan) when the environment says so::

    TITAN_TEST_CAN_INTERFACE=socketcan TITAN_VCAN_CHANNELS=vcan0,vcan1,vcan2,vcan3 \\
        pytest tests/integration/test_joint_bus.py tests/integration/test_bus.py \\
            tests/integration/test_sensors.py

(``TITAN_TEST_CAN_TIMEOUT_S`` raises the reply timeout for slow emulated machines.)
On virtual every rig gets unique channel names, so rigs never hear each other.
Test modules import this file as ``tests.support.drivers_fixtures``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import errno
import os
import time
import uuid
from collections.abc import Callable
from typing import Any

import can

from drivers.bus import BusManager
from drivers.joint_bus import JointBus
from drivers.sensors import SensorReader
from tests.support.responder import JointSim, Script, ScriptedResponder, open_buses, remap_channels
from titan_daemon.config import Config

INTERFACE = os.environ.get("TITAN_TEST_CAN_INTERFACE", "virtual")
VCAN_CHANNELS = tuple(os.environ.get("TITAN_VCAN_CHANNELS", "vcan0,vcan1,vcan2,vcan3").split(","))
TIMEOUT_S = float(os.environ.get("TITAN_TEST_CAN_TIMEOUT_S", "0.25"))
"""Reply timeout of the tests' cycles: generous (the virtual bus runs on threads and the
machine is shared); a complete cycle returns as soon as the last reply is in, so only
tests that expect missing replies wait, and those pass their own short timeout."""


def make_config(base: Config | None = None, **can_overrides: Any) -> Config:
    """``base`` (default ``Config()``) on the test interface, with fresh channel names on
    virtual (vcan names on socketcan) and ``can`` keys overridden."""
    base = base if base is not None else Config()
    if INTERFACE == "socketcan":
        names = list(VCAN_CHANNELS)
    else:
        tag = uuid.uuid4().hex[:8]
        names = [f"t{tag}-{c}" for c in base.can.channels]
    cfg = remap_channels(base, names)
    can_cfg = dataclasses.replace(cfg.can, interface=INTERFACE, **can_overrides)
    return dataclasses.replace(cfg, can=can_cfg)


class FaultyBus:
    """A python-can bus wrapper whose send / recv fail on command (see FaultInjector)."""

    def __init__(self, bus: can.BusABC, injector: FaultInjector, channel: str) -> None:
        self.bus = bus
        self.injector = injector
        self.channel = channel
        self.channel_info = f"faulty {getattr(bus, 'channel_info', channel)}"
        self.can_filters = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        inj = self.injector
        code = inj.send_errno.get(self.channel)
        if code is not None:
            left = inj.send_fail_count.get(self.channel)
            if left is None or left > 0:
                if left is not None:
                    inj.send_fail_count[self.channel] = left - 1
                raise can.CanOperationError(f"Failed to transmit: {os.strerror(code)}", code)
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        exc = self.injector.recv_error.pop(self.channel, None)
        if exc is not None:
            raise exc
        return self.bus.recv(timeout)

    def fileno(self) -> int:
        return self.bus.fileno()

    def set_filters(self, filters: Any) -> None:
        self.can_filters = filters
        self.bus.set_filters(filters)

    def shutdown(self) -> None:
        self.bus.shutdown()


class FaultInjector:
    """Bus factory for BusManager that wraps every bus in a :class:`FaultyBus`.

    ``send_errno[ch] = errno.ENOBUFS`` makes sends on ``ch`` fail (``send_fail_count[ch]``
    times, or forever without a count); ``recv_error[ch] = exc`` makes the next receive
    raise; ``open_fail[ch] = k`` makes the next k opens fail with ENODEV.
    """

    def __init__(self) -> None:
        self.send_errno: dict[str, int | None] = {}
        self.send_fail_count: dict[str, int] = {}
        self.recv_error: dict[str, BaseException] = {}
        self.open_fail: dict[str, int] = {}
        self.opened: dict[str, list[FaultyBus]] = {}
        self.filters: dict[str, Any] = {}

    def factory(self, interface: str, channel: str, can_filters: Any) -> FaultyBus:
        left = self.open_fail.get(channel, 0)
        if left > 0:
            self.open_fail[channel] = left - 1
            raise OSError(errno.ENODEV, f"No such device: {channel}")
        self.filters[channel] = can_filters
        bus = can.Bus(
            channel=channel,
            interface=interface,
            ignore_config=True,
            can_filters=can_filters,
            receive_own_messages=False,
        )
        fb = FaultyBus(bus, self, channel)
        self.opened.setdefault(channel, []).append(fb)
        return fb

    def current(self, channel: str) -> FaultyBus:
        return self.opened[channel][-1]


class Rig:
    """Everything a drivers test needs; ``async with Rig(...) as rig:``."""

    def __init__(
        self,
        *,
        config: Config | None = None,
        script: Script | None = None,
        sensors_hz: float = 0.0,
        supervise_interval_s: float | None = 0.005,
        joint_kwargs: dict[str, Any] | None = None,
        **can_overrides: Any,
    ) -> None:
        can_overrides.setdefault("reply_timeout_s", TIMEOUT_S)
        self.config = make_config(config, **can_overrides)
        self.script = script if script is not None else Script()
        self.sensors_hz = sensors_hz
        self.supervise_interval_s = supervise_interval_s
        self.joint_kwargs = joint_kwargs or {}
        self.faults = FaultInjector()
        self.channels = self.config.can.channels

    async def __aenter__(self) -> Rig:
        cfg = self.config
        self.buses = BusManager(
            cfg.can, bus_factory=self.faults.factory, supervise_interval_s=self.supervise_interval_s
        )
        self.joints = JointBus(cfg, self.buses, **self.joint_kwargs)
        self.sensors = SensorReader(cfg.sensors)
        self.sensors.attach(self.buses)
        self.responder_buses = open_buses(cfg.can.interface, cfg.can.channels)
        self.responder = ScriptedResponder(
            cfg, self.responder_buses, script=self.script, sensors_hz=self.sensors_hz
        )
        self.responder.start()
        await self.buses.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.buses.stop()
        self.responder.stop()
        self.responder.shutdown_buses()

    def inject(self, channel: str, *msgs: can.Message) -> None:
        """Put frames on ``channel`` from a third node (a bus opened for the purpose:
        an idle peer bus would queue every frame on virtual)."""
        bus = open_buses(self.config.can.interface, [channel])[channel]
        try:
            for msg in msgs:
                bus.send(msg)
        finally:
            bus.shutdown()

    def sim(self, joint: int | str) -> JointSim:
        i = self.joints.index(joint)
        return self.responder.joints[self.config.joints[i].id]

    def counters(self, channel: str) -> dict[str, Any]:
        return self.buses.channel(channel).diagnostics()


async def cycle_until_complete(rig: Rig, targets: Any, tries: int = 50) -> Any:
    """Cycle until one cycle is complete (after a fault); returns that result or the last."""
    r = None
    for _ in range(tries):
        r = await rig.joints.cycle(targets)
        if r.complete:
            return r
        await asyncio.sleep(0.01)
    return r


async def wait_for(pred: Callable[[], bool], timeout_s: float = 2.0, step_s: float = 0.002) -> bool:
    """Poll ``pred`` on the loop until true or ``timeout_s`` passed; returns its value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(step_s)
    return pred()
