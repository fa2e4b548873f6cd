"""Fault injection: each fault has the effect it names, seen from the drivers' side."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.bus import BUS_OFF, ERROR_ACTIVE, ERROR_PASSIVE, decode_error_frame
from drivers.codec import FrameError, SpecialCommand
from drivers.sensors import SensorReader
from sim_bus.faults import Fault, parse_fault_spec
from sim_bus.robot import SimRobot
from tests.support.sim_host import Host
from titan_daemon.config import load_config

PERIOD = 0.002


class Rig:
    """A standing simulated robot and the controller's side of its buses."""

    def __init__(self, *overrides: str) -> None:
        self.sim = SimRobot(load_config(None, list(overrides)))
        self.host = Host(self.sim)
        r = self.sim.cfg.robot
        self.q0 = self.sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        self.host.special(SpecialCommand.ENTER_MOTOR_MODE)
        self.sim.advance(PERIOD)
        self.host.recv()

    def tick(self, n: int = 1) -> list:
        msgs = []
        for _ in range(n):
            self.host.hold(self.q0, 150.0, 2.0)
            self.sim.advance(PERIOD)
            msgs += self.host.recv()
        return msgs

    def reply_counts(self, msgs) -> list[int]:
        r = self.host.replies(msgs)
        return [len(r.get(i, [])) for i in range(12)]

    def close(self) -> None:
        self.host.close()
        self.sim.close()


@pytest.fixture
def rig():
    made = []

    def factory(*overrides: str) -> Rig:
        made.append(Rig(*overrides))
        return made[-1]

    yield factory
    for r in made:
        r.close()


def test_drop_tx_loses_the_nodes_replies_and_switches_off_at_run_time(rig):
    r = rig()
    r.sim.set_fault("fl_knee", drop_tx=1.0)
    counts = r.reply_counts(r.tick(20))
    assert counts[2] == 0 and all(c == 20 for i, c in enumerate(counts) if i != 2)
    assert r.sim.joints[2].frames_rx > 20  # it still receives (and obeys) the commands
    r.sim.clear_fault("fl_knee")
    assert r.reply_counts(r.tick(5))[2] == 5


def test_partial_drop_loses_about_that_fraction(rig):
    r = rig()
    r.sim.set_fault("rr_hip_pitch", drop_tx=0.3)
    n = 600
    got = r.reply_counts(r.tick(n))[10]
    sigma = math.sqrt(n * 0.3 * 0.7)
    assert abs((n - got) - 0.3 * n) < 4 * sigma


def test_drop_rx_loses_the_command_before_the_node(rig):
    r = rig()
    r.tick(50)
    before = r.sim.joints[0].command
    r.sim.set_fault("fl_hip_yaw", drop_rx=1.0)
    r.host.command(0, 0.4, 0.0, 50.0, 1.0, 0.0)
    r.sim.advance(PERIOD)
    assert r.reply_counts(r.host.recv())[0] == 0
    assert r.sim.joints[0].command == before


def test_delay_holds_frames_back_in_order(rig):
    r = rig()
    r.sim.set_fault("fr_knee", delay_s=0.01)
    t0 = r.sim.t_s
    msgs = r.tick(10)
    idx = r.host.by_id[r.sim.cfg.joints[5].id]
    stamps = [
        m.timestamp
        for _, m in msgs
        if m.arbitration_id == 0 and len(m.data) == 6 and r.host.by_id[m.data[0]] == idx
    ]
    # commands at t0, t0 + 2 ms, ...: replies leave 10 ms later; 5 are due within 20 ms
    np.testing.assert_allclose(stamps, t0 + 0.01 + PERIOD * np.arange(len(stamps)), atol=1e-9)
    assert len(stamps) == 6


def test_corrupt_dlc_makes_malformed_frames_the_drivers_reject(rig):
    r = rig()
    r.sim.set_fault("rl_knee", corrupt=1.0, corrupt_mode="dlc")
    r.sim.set_fault("attitude", corrupt=1.0)
    msgs = r.tick(10)
    bad = [m for _, m in msgs if m.arbitration_id == 0 and len(m.data) != 6]
    assert len(bad) == 10
    for m in bad:
        with pytest.raises(FrameError):
            r.host.codecs[8].decode_reply(m.data)
    reader = SensorReader(r.sim.cfg.sensors, clock=lambda: 0.0)
    accepted = [
        reader.on_message(m, rx_time_s=m.timestamp)
        for _, m in msgs
        if m.arbitration_id == r.sim.cfg.sensors.attitude_id
    ]
    # the first frame was sampled (and passed the fault stage) before the fault was set
    assert len(accepted) == 10 and accepted[0] and not any(accepted[1:])
    assert reader.diagnostics(now=r.sim.t_s)["attitude"]["malformed"] == 9
    assert r.sim.counters["corrupted"] >= 20


def test_corrupt_bits_flips_one_bit_and_id_mode_breaks_the_motor_id(rig):
    r = rig("sim.seed=3")
    r.tick(100)
    r.sim.set_fault("fl_hip_pitch", corrupt=1.0, corrupt_mode="bits")
    r.host.hold(r.q0, 150.0, 2.0)
    expected = r.sim.joints[1].reply(
        *(float(x[1]) for x in (r.sim.truth().q_rad, r.sim.truth().qd_radps, r.sim.truth().tau_nm))
    )
    r.sim.advance(PERIOD)
    frames = [m.data for _, m in r.host.recv() if m.arbitration_id == 0]
    flipped = [
        bin(int.from_bytes(bytes(f), "big") ^ int.from_bytes(expected, "big")).count("1")
        for f in frames
        if len(f) == 6
    ]
    assert 1 in flipped  # exactly one frame differs from the true reply in exactly one bit
    r.sim.set_fault("fl_hip_pitch", corrupt_mode="id")
    msgs = r.tick(1)
    ids = {m.data[0] for _, m in msgs if m.arbitration_id == 0}
    assert r.sim.cfg.joints[1].id not in ids and (r.sim.cfg.joints[1].id ^ 0x80) in ids


def test_silent_node_neither_answers_nor_hears_and_its_watchdog_damps_it(rig):
    r = rig("sim.watchdog_s=0.02")
    r.tick(20)
    r.sim.set_fault("fr_hip_yaw", silent=True)
    counts = r.reply_counts(r.tick(20))
    assert counts[3] == 0 and sum(counts) == 11 * 20
    node = r.sim.joints[3]
    assert node.motor_mode and node.watchdog_tripped


def test_frozen_sensor_repeats_its_last_frame_and_the_reader_calls_it_frozen(rig):
    r = rig()
    msgs = r.tick(10)
    r.sim.set_fault("attitude", frozen=True)
    msgs += r.tick(20)
    reader = SensorReader(r.sim.cfg.sensors, clock=lambda: 0.0)
    for _, m in msgs:
        reader.on_message(m, rx_time_s=m.timestamp)
    att = reader.attitude(now=r.sim.t_s)
    assert att.stale and "frozen" in att.reasons
    assert not reader.roll_rate(now=r.sim.t_s).stale
    frames = r.host.frames(msgs, r.sim.cfg.sensors.attitude_id)
    assert len({bytes(m.data) for m in frames[-15:]}) == 1


def test_status_fault_sets_the_status_bits(rig):
    r = rig()
    r.sim.set_fault("gyro_pitch", status=0x01)
    msgs = r.tick(5)
    reader = SensorReader(r.sim.cfg.sensors, clock=lambda: 0.0)
    for _, m in msgs:
        reader.on_message(m, rx_time_s=m.timestamp)
    pr = reader.pitch_rate(now=r.sim.t_s)
    assert pr.stale and "status" in pr.reasons and pr.sample.status == 0x01
    assert not reader.attitude(now=r.sim.t_s).stale


def test_channel_fault_hits_every_node_on_that_channel(rig):
    r = rig()
    r.sim.set_fault("can1", drop_tx=1.0)
    counts = r.reply_counts(r.tick(10))
    fr = [i for i, j in enumerate(r.sim.cfg.joints) if j.channel == "can1"]
    assert [counts[i] for i in fr] == [0, 0, 0]
    assert all(counts[i] == 10 for i in range(12) if i not in fr)


def test_bus_off_sends_error_frames_then_silence_then_restarts(rig):
    r = rig()
    r.tick(5)
    t_off = r.sim.t_s
    r.sim.bus_off("can0", off_s=0.02)
    msgs = r.tick(20)
    errors = [
        (m.timestamp, decode_error_frame(m)) for ch, m in msgs if ch == "can0" and m.is_error_frame
    ]
    assert [e.state for _, e in errors] == [ERROR_PASSIVE, BUS_OFF, ERROR_ACTIVE]
    assert errors[0][0] == pytest.approx(t_off) and errors[2][0] == pytest.approx(t_off + 0.02)
    data_can0 = [m.timestamp for ch, m in msgs if ch == "can0" and not m.is_error_frame]
    assert not [t for t in data_can0 if t_off <= t < t_off + 0.02 - 1e-9]  # silent while off
    assert [t for t in data_can0 if t > t_off + 0.02]  # and back after the restart
    others = [m for ch, m in msgs if ch == "can1" and not m.is_error_frame]
    assert len(others) == 3 * 20  # the other channels are unaffected
    assert r.sim.counters["dropped_bus_off"] > 0


def test_scheduled_fault_switches_on_and_off_at_the_given_times(rig):
    r = rig()
    start = r.sim.t_s + 0.01
    r.sim.schedule_fault("rl_hip_yaw", {"silent": True}, start, 0.02)
    msgs = r.tick(25)
    idx = 6
    stamps = [
        m.timestamp
        for _, m in msgs
        if m.arbitration_id == 0 and len(m.data) == 6 and r.host.by_id[m.data[0]] == idx
    ]
    assert len(stamps) == 25 - 10
    assert not [t for t in stamps if start - 1e-9 <= t < start + 0.02 - 1e-9]
    assert r.sim.fault("rl_hip_yaw").healthy


def test_fault_targets_and_values_are_checked():
    sim = SimRobot(load_config(None, []))
    try:
        with pytest.raises(ValueError, match="no fault target"):
            sim.set_fault("fl_ankle", silent=True)
        with pytest.raises(ValueError, match="probability"):
            sim.set_fault("fl_knee", drop_tx=1.5)
        with pytest.raises(ValueError, match="no channel"):
            sim.bus_off("can9")
        assert "can2" in sim.targets() and "gyro_roll" in sim.targets()
    finally:
        sim.close()


def test_fault_specs_parse_and_bad_ones_say_why():
    assert parse_fault_spec("fl_knee:silent=true@5+2") == ("fl_knee", {"silent": True}, 5.0, 2.0)
    assert parse_fault_spec("can1:bus_off=0.3@10") == ("can1", {"bus_off": 0.3}, 10.0, None)
    assert parse_fault_spec("attitude:drop_tx=0.5,delay_s=0.01") == (
        "attitude",
        {"drop_tx": 0.5, "delay_s": 0.01},
        None,
        None,
    )
    assert parse_fault_spec("gyro_roll:status=0x01")[1] == {"status": 1}
    for bad, why in [
        ("fl_knee", "TARGET:KEY"),
        ("fl_knee:loud=1", "unknown key"),
        ("fl_knee:drop_tx=2", "probability"),
        ("x:silent=maybe", "true or false"),
        ("can0:bus_off=1,silent=true", "cannot be combined"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_fault_spec(bad)
    assert Fault().healthy and not Fault(frozen=True).healthy
