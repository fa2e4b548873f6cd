"""ControlCore and velocity commands, with synthetic measurements (perfect tracking, the
attitude sensor reporting the planned heading): walk from standing, speed steps at cycle
boundaries, turning, zero stops, the dead-man, the states that refuse."""

from __future__ import annotations

import math

import pytest

from drivers.sensors import AttitudeSample, GyroSample, SensorReading, SensorSnapshot
from titan_daemon.config import load_config
from titan_daemon.runtime.core import ControlCore
from titan_daemon.runtime.statemachine import State

from .test_service import standing_core, states_for

pytestmark = pytest.mark.timeout(120)

DT = 0.002


def snapshot(yaw: float) -> SensorSnapshot:
    att = AttitudeSample(0.0, 0.0, yaw, 1, 0, 0.0, 0.0)
    gyro = GyroSample(0.0, 1, 0, 0.0, 0.0)
    return SensorSnapshot(
        SensorReading("attitude", att, 0.001, False, ()),
        SensorReading("roll_rate", gyro, 0.001, False, ()),
        SensorReading("pitch_rate", gyro, 0.001, False, ()),
    )


def drive(core: ControlCore, t0: float, t1: float, *, every=None, yaw_offset=0.0):
    """Ticks from t0 to t1 with perfect tracking; the sensor's yaw is the plan's plus
    yaw_offset; every = (period, args): a velocity command that often (teleop)."""
    t, next_cmd = t0, t0
    while t < t1 - 1e-12:
        if every is not None and t >= next_cmd:
            next_cmd = t + every[0]
            core.handle_command(t, "velocity", every[1])
        targets = core.command(t)
        yaw = (core.plan.yaw_rad if core.plan is not None else 0.0) + yaw_offset
        core.observe(t, states_for(core, targets[core.perm, 0].reshape(4, 3)), (), snapshot(yaw))
        t += DT
    return t


def core_standing(*sets: str) -> tuple[ControlCore, float]:
    return standing_core(load_config(None, ["control.stand_up_s=0.2", *sets]))


def test_a_velocity_from_standing_starts_a_walk_at_its_speed():
    core, t = core_standing()
    r = core.handle_command(t, "velocity", {"vx_mps": 0.15})
    assert r["ok"] and "starting a walk" in r["applies"]
    assert core.state is State.WALKING
    core.command(t)
    assert core.ctl.walking and core.walk_gait["speed_mps"] == 0.15
    # zero while standing is acknowledged and changes nothing
    core2, t2 = core_standing()
    r = core2.handle_command(t2, "velocity", {"vx_mps": 0.0, "wz_radps": 0.0})
    assert r["ok"] and core2.state is State.STANDING and "standing" in r["applies"]


def test_the_speed_follows_the_target_in_bounded_steps_at_cycle_boundaries():
    core, t = core_standing("gait.heading_gain_per_s=0")
    T = core.cfg.gait.cycle_s
    a = core.cfg.gait.max_accel_mps2
    cmd = (0.1, {"vx_mps": 0.1})
    core.handle_command(t, "velocity", cmd[1])
    t = drive(core, t, t + 3.0, every=cmd)
    assert core.ctl.walk_velocity == (0.1, 0.0)
    r = core.handle_command(t, "velocity", {"vx_mps": 0.2})
    assert r["ok"] and "next cycle boundary" in r["applies"]
    speeds = []
    for _ in range(6):
        t = drive(core, t, t + T, every=(0.1, {"vx_mps": 0.2}))
        speeds.append(core.ctl.walk_velocity[0])
    steps = [b - a_ for a_, b in zip([0.1, *speeds], speeds, strict=False)]
    assert max(steps) <= a * T + 1e-9
    assert speeds[-1] == pytest.approx(0.2)
    st = core.velocity.status(True, core.ctl.walk_velocity)
    assert st["commanded"]["vx_mps"] == 0.2
    assert st["measured"]["vx_mps"] == pytest.approx(0.2 * 0.97, rel=0.08)  # leg odometry


def test_a_turn_and_zero_velocity_stop_at_four_legs_with_the_turned_heading():
    core, t = core_standing()
    cmd = {"vx_mps": 0.1, "wz_radps": 0.2}
    core.handle_command(t, "velocity", cmd)
    t0 = t
    t = drive(core, t, t + 8.0, every=(0.1, cmd))
    yaw_walk = core.plan.yaw_rad
    # 8 s: pre-sway 1 s, the first cycle straight, the ramp: at least 4 s at 0.2 rad/s
    assert yaw_walk > 0.8
    # the heading steered to: the commanded rate a cycle late, 0.2 rad/s x 7 s; the walk
    # turns from its first support phase (1 s in), its heading correction keeps it there
    assert core.velocity.heading_target == pytest.approx(1.4, abs=0.002)  # ticks
    assert yaw_walk == pytest.approx(1.4, abs=0.03)
    r = core.handle_command(t, "velocity", {"vx_mps": 0.0, "wz_radps": 0.0})
    assert r["ok"] and "stopping" in r["applies"] and core.state is State.STOPPING
    t = drive(core, t, t + 3.0)
    assert core.state is State.STANDING and not core.ctl.walking
    assert core.ctl.stand_yaw_rad == pytest.approx(core.plan.yaw_rad)
    assert core.ctl.stand_yaw_rad > yaw_walk  # the turn coasts to rest
    assert t - t0 < 12.0


def test_the_dead_man_stops_a_velocity_walk_but_not_a_mode_walk():
    core, t = core_standing("control.velocity_timeout_s=0.5")
    core.handle_command(t, "velocity", {"vx_mps": 0.1})
    t_last = t
    t = drive(core, t, t + 0.49)
    assert core.state is State.WALKING
    t = drive(core, t, t_last + 0.52)
    assert core.state is State.STOPPING
    walk, tw = core_standing("control.velocity_timeout_s=0.5")
    walk.handle_command(tw, "mode", {"mode": "walk"})
    drive(walk, tw, tw + 3.0)
    assert walk.state is State.WALKING


def test_velocity_needs_standing_or_walking():
    core = ControlCore(load_config(None))
    r = core.handle_command(0.0, "velocity", {"vx_mps": 0.1})
    assert not r["ok"] and "standing or walking" in r["error"] and "disabled" in r["error"]
    assert core.state is State.DISABLED
    core2, t = core_standing()
    core2.handle_command(t, "estop", {})
    r = core2.handle_command(t, "velocity", {"vx_mps": 0.1})
    assert not r["ok"] and "damping" in r["error"]


def test_the_heading_correction_takes_out_a_measured_heading_error():
    core, t = core_standing("gait.heading_gain_per_s=0.5")
    core.handle_command(t, "mode", {"mode": "walk"})
    t = drive(core, t, t + 2.0)
    # the soles slipped: the robot heads 3 deg left of the plan from now on
    off = math.radians(3.0)
    rates = []
    for _ in range(4):
        t = drive(core, t, t + 1.0, yaw_offset=off)
        rates.append(core.plan.yaw_rate_radps)
    assert all(r < 0.0 for r in rates[1:])  # it turns right
    lim = core.cfg.gait.max_heading_correction_radps
    assert max(abs(r) for r in rates) <= lim + 1e-9


def test_cmd_gait_while_walking_changes_the_speed_or_walks_on_with_a_new_cycle():
    core, t = core_standing("gait.heading_gain_per_s=0")
    core.handle_command(t, "mode", {"mode": "walk"})
    t = drive(core, t, t + 2.0)
    r = core.handle_command(t, "gait", {"speed_mps": 0.1})
    assert r["ok"] and "cycle boundaries" in r["applies"] and core.state is State.WALKING
    t = drive(core, t, t + 4.0)
    assert core.ctl.walk_velocity[0] == pytest.approx(0.1)
    r = core.handle_command(t, "gait", {"cycle_s": 0.8})
    assert r["ok"] and "starts again" in r["applies"] and core.state is State.STOPPING
    t = drive(core, t, t + 3.0)
    assert core.state is State.WALKING and core.ctl.walk_cycle_s == 0.8
    assert core.walk_gait["speed_mps"] == 0.1
