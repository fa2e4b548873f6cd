"""The robot's drivers wired together: one :class:`~drivers.bus.BusManager` for the config's
channels, the :class:`~drivers.joint_bus.JointBus` of its joints and the
:class:`~drivers.sensors.SensorReader` of its sensor frames, attached to the same buses.

Every user (the daemon on SocketCAN or on the simulator's sockets, the lockstep rig on its
in-process buses) wires them the same way and differs only in where the python-can buses
come from (``bus_factory``) and whose clock stamps the frames (``clock``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from titan_daemon.config import Config

from .bus import BusFactory, BusManager
from .joint_bus import TIMER_SLACK_S, JointBus
from .sensors import SensorReader

__all__ = ["RobotBuses"]


@dataclass
class RobotBuses:
    """The buses, joints and sensors of one robot (see the module doc). Start and stop
    through :attr:`buses` (or ``async with``)."""

    buses: BusManager
    joints: JointBus
    reader: SensorReader

    @classmethod
    def create(
        cls,
        cfg: Config,
        *,
        bus_factory: BusFactory | None = None,
        clock: Callable[[], float] = time.monotonic,
        timer_slack_s: float = TIMER_SLACK_S,
    ) -> RobotBuses:
        """Wire the drivers for ``cfg``: ``bus_factory`` opens each channel's python-can
        bus (default: ``cfg.can.interface``), ``clock`` stamps frames and staleness,
        ``timer_slack_s`` is how early the joints' reply timer is armed (the event
        loop's timer granularity). The joints' damping command uses
        ``control.damping_kd``."""
        buses = BusManager(cfg.can, bus_factory=bus_factory, clock=clock)
        joints = JointBus(
            cfg, buses, damping_kd=cfg.control.damping_kd, timer_slack_s=timer_slack_s
        )
        reader = SensorReader(cfg.sensors, clock=clock)
        reader.attach(buses)
        return cls(buses, joints, reader)

    async def __aenter__(self) -> RobotBuses:
        await self.buses.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.buses.stop()
