"""Lockstep determinism, isolation of parallel simulators, and the real-time loop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.codec import SpecialCommand
from sim_bus.robot import SimRobot
from tests.support.sim_host import Host
from titan_daemon.config import load_config

PERIOD = 0.002


def _closed_loop(seed: int, seconds: float = 1.0):
    """A stand with noise, a push, rough ground and faults with random draws."""
    cfg = load_config(
        None,
        [
            f"sim.seed={seed}",
            "sim.terrain=rough",
            "sim.push_time_s=0.3",
            "sim.push_force_n=[20.0, 60.0, 0.0]",
            "sim.attitude_noise_deg=0.3",
        ],
    )
    sim = SimRobot(cfg)
    host = Host(sim)
    try:
        sim.set_fault("fr_knee", drop_tx=0.2, corrupt=0.1, corrupt_mode="bits")
        r = cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        host.special(SpecialCommand.ENTER_MOTOR_MODE)
        traj, frames = [], []
        for _ in range(round(seconds / PERIOD)):
            host.hold(q0, 120.0, 1.5)
            sim.advance(PERIOD)
            t = sim.truth()
            traj.append(np.concatenate([t.body_pos_m, t.body_quat, t.q_rad, t.qd_radps]))
            frames += [(ch, m.arbitration_id, bytes(m.data), m.timestamp) for ch, m in host.recv()]
        return np.array(traj), frames
    finally:
        host.close()
        sim.close()


def test_two_lockstep_runs_with_the_same_seed_are_identical():
    a_traj, a_frames = _closed_loop(5)
    b_traj, b_frames = _closed_loop(5)
    np.testing.assert_array_equal(a_traj, b_traj)
    assert a_frames == b_frames
    assert np.ptp(a_traj[:, 1]) > 1e-3  # something happened (the push moved the body)
    c_traj, c_frames = _closed_loop(6)
    assert c_frames != a_frames  # another seed: other noise, other terrain, other drops
    assert not np.array_equal(c_traj, a_traj)


def test_parallel_simulators_do_not_hear_each_other():
    cfg = load_config(None, [])
    with SimRobot(cfg) as a, SimRobot(cfg) as b:
        assert set(a.bus_channels.values()).isdisjoint(b.bus_channels.values())
        ha, hb = Host(a), Host(b)
        try:
            ha.special(SpecialCommand.ENTER_MOTOR_MODE)
            a.advance(PERIOD)
            b.advance(PERIOD)
            assert len(ha.replies(ha.recv())) == 12
            assert hb.replies(hb.recv()) == {}
            assert all(j.motor_mode for j in a.joints) and not any(j.motor_mode for j in b.joints)
        finally:
            ha.close()
            hb.close()


def test_advance_takes_whole_physics_steps_only():
    with SimRobot(load_config(None, [])) as sim:
        for bad in (0.0, -0.002, 0.0015):
            with pytest.raises(ValueError, match="multiple of physics_dt_s"):
                sim.advance(bad)
        sim.advance(0.003)
        assert sim.plant.steps == 3 and sim.t_s == pytest.approx(0.003)


def test_channel_count_must_match_the_config():
    with pytest.raises(ValueError, match="one per config channel"):
        SimRobot(load_config(None, []), channels=["a", "b"])


@pytest.mark.timeout(30)
def test_real_time_loop_answers_every_command_as_it_arrives():
    cfg = load_config(None, [])
    sim = SimRobot(cfg)
    host = Host(sim)
    stop = threading.Event()
    runner = threading.Thread(target=sim.run_realtime, args=(stop,), kwargs={"out": None})
    try:
        r = cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        t_wall = time.monotonic()
        runner.start()
        host.special(SpecialCommand.ENTER_MOTOR_MODE)
        latencies, answered = [], 0
        n = 100
        for _ in range(n):
            t_send = time.monotonic()
            host.hold(q0, 150.0, 2.0)
            got: dict = {}
            while len(got) < 12 and time.monotonic() - t_send < 0.5:
                for i, rs in host.replies(host.recv()).items():
                    got.setdefault(i, rs)
                time.sleep(0.0002)
            latencies.append(time.monotonic() - t_send)
            answered += len(got) == 12
            time.sleep(max(0.0, 0.004 - (time.monotonic() - t_send)))
        elapsed = time.monotonic() - t_wall
    finally:
        stop.set()
        runner.join(timeout=5)
        host.close()
    assert not runner.is_alive()
    sim_t = sim.t_s
    sim.close()
    assert answered >= n - 1  # the first batch may cross the enable
    assert np.median(latencies) < 0.05  # answered within a few periods, not timed out
    # real time: never ahead of the wall clock; behind only if this shared host starves it
    assert 0.2 * elapsed < sim_t <= elapsed * 1.02
    assert all(j.motor_mode for j in sim.joints)


def _renamed(cfg, names):
    """cfg with its channels renamed (joints and sensors follow), e.g. to unique names."""
    import dataclasses

    rename = dict(zip(cfg.can.channels, names, strict=True))
    joints = tuple(dataclasses.replace(j, channel=rename[j.channel]) for j in cfg.joints)
    return dataclasses.replace(
        cfg,
        can=dataclasses.replace(cfg.can, channels=tuple(names), interface="virtual"),
        joints=joints,
        sensors=dataclasses.replace(cfg.sensors, channel=rename[cfg.sensors.channel]),
    )


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_the_drivers_run_the_robot_through_the_real_time_simulator():
    """The daemon's own drivers (BusManager, JointBus, SensorReader) cannot tell the
    simulator from the robot: enable, stand by PD for 100 cycles, fresh sensors. Their
    buses are the drivers' own ``can.Bus`` by interface name, on the in-process channels."""
    import asyncio

    from drivers.bus import BusManager, default_bus_factory
    from drivers.joint_bus import JointBus, JointTarget
    from drivers.sensors import SensorReader
    from sim_bus.canbus import unique_virtual_channels
    from sim_bus.vbus import VIRTUAL_INTERFACE

    base = load_config(None, [])
    cfg = _renamed(base, list(unique_virtual_channels(base.can.channels).values()))
    sim = SimRobot(cfg, channels=cfg.can.channels)
    stop = threading.Event()
    runner = threading.Thread(target=sim.run_realtime, args=(stop,), kwargs={"out": None})
    runner.start()
    try:
        r = cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)

        def factory(_interface, channel, filters):
            return default_bus_factory(VIRTUAL_INTERFACE, channel, filters)

        async with BusManager(cfg.can, bus_factory=factory) as buses:
            joints = JointBus(cfg, buses)
            reader = SensorReader(cfg.sensors)
            reader.attach(buses)
            assert (await joints.enable(timeout=0.2)).ok
            targets = [JointTarget(q, 0.0, 150.0, 2.0, 0.0) for q in q0]
            complete = 0
            for _ in range(100):
                res = await joints.cycle(targets, timeout=0.2)
                complete += res.complete
                await asyncio.sleep(0.002)
            snap = reader.snapshot()
            states = joints.last_states
    finally:
        stop.set()
        await asyncio.to_thread(runner.join, 5)
        sim.close()
    assert complete >= 98
    assert not snap.stale, snap
    truth = sim.truth()
    assert truth.body_pos_m[2] == pytest.approx(r.body_height_m, abs=0.015)
    np.testing.assert_allclose([s.position_rad for s in states], truth.q_rad, atol=0.02)


def test_respond_answers_at_once_and_advance_then_has_nothing_new():
    with SimRobot(load_config(None, [])) as sim:
        host = Host(sim)
        try:
            host.special(SpecialCommand.ENTER_MOTOR_MODE)
            sim.respond()
            assert len(host.replies(host.recv())) == 12
            assert sim.t_s == 0.0
            sim.advance(PERIOD)
            msgs = host.recv()
            assert host.replies(msgs) == {}  # no second answer
            assert len(msgs) == 3  # the sensor frames of this period
        finally:
            host.close()
