"""Emulated attitude sensor and gyros against the plant's truth."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from drivers.codec import SpecialCommand
from drivers.sensors import (
    ANGLE_LSB_RAD,
    RATE_LSB_RADPS,
    SensorReader,
    decode_attitude,
    decode_gyro,
)
from sim_bus.robot import SimRobot
from tests.support.sim_host import Host
from titan_daemon.config import load_config

PERIOD = 0.002


def _run(overrides, seconds, push=True):
    """Stand under PD, pushed sideways so the attitude moves; returns frames and truth."""
    sim = SimRobot(load_config(None, list(overrides)))
    host = Host(sim)
    try:
        r = sim.cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        host.special(SpecialCommand.ENTER_MOTOR_MODE)
        if push:
            sim.push([0.0, 120.0, 0.0], 0.08, at_s=0.1)
        truth = {}
        msgs = []
        for _ in range(round(seconds / PERIOD)):
            truth[round(sim.t_s * 1e6)] = sim.truth()
            host.hold(q0, 60.0, 1.0)
            sim.advance(PERIOD)
            msgs += host.recv()
        truth[round(sim.t_s * 1e6)] = sim.truth()
        return sim, host, msgs, truth
    finally:
        host.close()
        sim.close()


def test_frames_come_at_the_configured_rate_with_a_running_sequence_counter():
    sim, host, msgs, _ = _run(["sim.sensor_rate_hz=250", "sim.sensor_latency_s=0.004"], 1.2)
    s = sim.cfg.sensors
    for can_id, dlc in ((s.attitude_id, 8), (s.gyro_roll_id, 4), (s.gyro_pitch_id, 4)):
        frames = host.frames(msgs, can_id)
        times = np.array([m.timestamp for m in frames])
        assert len(frames) == pytest.approx(1.2 * 250, abs=2)
        np.testing.assert_allclose(np.diff(times), 1 / 250, atol=1e-9)
        assert times[0] == pytest.approx(0.004)  # first sample at t = 0, plus the latency
        seqs = [m.data[-2] for m in frames]
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
        assert {len(m.data) for m in frames} == {dlc}
        assert {m.data[-1] for m in frames} == {0}  # status ok


def test_noiseless_frames_carry_the_truth_at_sample_time_after_the_latency():
    latency = 0.006
    sim, host, msgs, truth = _run(
        [
            "sim.attitude_noise_deg=0",
            "sim.gyro_noise_degps=0",
            "sim.gyro_bias_degps=0",
            f"sim.sensor_latency_s={latency}",
        ],
        0.5,
    )
    s = sim.cfg.sensors
    moved = 0
    for m in host.frames(msgs, s.attitude_id):
        a = decode_attitude(m.data)
        sample = truth[round((m.timestamp - latency) * 1e6)]
        np.testing.assert_allclose(
            [a.roll_rad, a.pitch_rad, a.yaw_rad],
            sample.body_rpy_rad,
            atol=ANGLE_LSB_RAD / 2 + 1e-12,
        )
        at_arrival = truth.get(round(m.timestamp * 1e6))
        if at_arrival is not None and abs(at_arrival.body_rpy_rad[0] - a.roll_rad) > 3e-4:
            moved += 1
    assert moved > 10  # the latency is visible while the body rocks
    for can_id, axis in ((s.gyro_roll_id, 0), (s.gyro_pitch_id, 1)):
        for m in host.frames(msgs, can_id):
            g = decode_gyro(m.data)
            sample = truth[round((m.timestamp - latency) * 1e6)]
            assert g.rate_radps == pytest.approx(
                sample.body_angvel_radps[axis], abs=RATE_LSB_RADPS / 2 + 1e-12
            )


def test_noise_and_bias_have_the_configured_statistics():
    sigma_att, sigma_gyro, bias = 0.5, 2.0, 1.0
    sim, host, msgs, truth = _run(
        [
            f"sim.attitude_noise_deg={sigma_att}",
            f"sim.gyro_noise_degps={sigma_gyro}",
            f"sim.gyro_bias_degps={bias}",
            "sim.sensor_latency_s=0.002",
            "sim.seed=7",
        ],
        2.0,
    )
    s = sim.cfg.sensors
    err = []
    for m in host.frames(msgs, s.attitude_id):
        a = decode_attitude(m.data)
        t = truth[round((m.timestamp - 0.002) * 1e6)]
        err.append(np.array([a.roll_rad, a.pitch_rad]) - t.body_rpy_rad[:2])
    err = np.degrees(np.array(err))
    n = len(err)
    assert n > 900
    assert np.std(err, axis=0) == pytest.approx([sigma_att] * 2, rel=0.1)
    assert np.abs(np.mean(err, axis=0)).max() < 4 * sigma_att / math.sqrt(n)
    for can_id, axis in ((s.gyro_roll_id, 0), (s.gyro_pitch_id, 1)):
        e = []
        for m in host.frames(msgs, can_id):
            t = truth[round((m.timestamp - 0.002) * 1e6)]
            e.append(decode_gyro(m.data).rate_radps - t.body_angvel_radps[axis])
        e = np.degrees(np.array(e))
        assert np.std(e) == pytest.approx(sigma_gyro, rel=0.1)
        assert np.mean(e) == pytest.approx(bias, abs=4 * sigma_gyro / math.sqrt(len(e)))


def test_the_drivers_sensor_reader_takes_the_frames_as_fresh_and_valid():
    sim, _host, msgs, _truth = _run([], 0.3, push=False)
    reader = SensorReader(sim.cfg.sensors, clock=lambda: 0.0)
    for _, m in msgs:
        reader.on_message(m, rx_time_s=m.timestamp)
    snap = reader.snapshot(now=0.3)
    assert not snap.stale, reader.diagnostics(now=0.3)
    d = reader.diagnostics(now=0.3)
    for name in ("attitude", "roll_rate", "pitch_rate"):
        assert d[name]["samples_lost"] == 0 and d[name]["malformed"] == 0
        assert d[name]["frames"] == pytest.approx(0.3 * sim.cfg.sim.sensor_rate_hz, abs=2)
