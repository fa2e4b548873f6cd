"""drivers.robot_buses: BusManager, JointBus and SensorReader wired once, on virtual buses."""

from __future__ import annotations

import asyncio

import can

from drivers.robot_buses import RobotBuses
from drivers.sensors import encode_attitude
from titan_daemon.config import Config


def test_the_wiring_shares_buses_clock_and_config():
    cfg = Config()
    opened: list[tuple[str, str]] = []

    def factory(interface: str, channel: str, _filters):
        opened.append((interface, channel))
        return can.Bus(interface="virtual", channel=f"rb-{channel}", receive_own_messages=False)

    t = [5.0]
    robot = RobotBuses.create(cfg, bus_factory=factory, clock=lambda: t[0], timer_slack_s=2e-4)
    assert robot.joints.buses is robot.buses
    assert robot.joints.damping_kd == cfg.control.damping_kd
    assert robot.joints.timer_slack_s == 2e-4
    assert robot.buses.clock() == 5.0
    assert set(robot.buses.channels) == set(cfg.can.channels)

    async def run() -> None:
        async with robot:
            assert sorted(c for _, c in opened) == sorted(cfg.can.channels)
            # a frame on the sensor channel reaches the reader, stamped with our clock
            sensors = cfg.sensors
            peer = can.Bus(interface="virtual", channel=f"rb-{sensors.channel}")
            try:
                peer.send(
                    can.Message(
                        arbitration_id=sensors.attitude_id,
                        data=encode_attitude(0.01, -0.02, 0.0, seq=1),
                        is_extended_id=False,
                    )
                )
                for _ in range(100):
                    await asyncio.sleep(0.01)
                    if robot.reader.snapshot().attitude.sample is not None:
                        break
            finally:
                peer.shutdown()
            reading = robot.reader.snapshot().attitude
            assert reading.sample is not None
            assert abs(reading.sample.roll_rad - 0.01) < 1e-3
            assert reading.sample.rx_time_s == 5.0  # our clock, not the monotonic one

    asyncio.run(run())
