"""The daemon service's parts: config resolution, the per-tick core (state machine,
controller, safety, payloads), loop timing statistics, the simulator's socket CAN
transport, and short in-process runs of the whole service against the simulator.

End-to-end runs of ``titan-daemon run --sim`` as a process are in test_e2e_daemon.py.
"""

from __future__ import annotations

import asyncio
import dataclasses
import errno
import math
import socket
from pathlib import Path

import can
import numpy as np
import pytest

import titan_daemon.config
from drivers.joint_bus import JointState
from drivers.sensors import AttitudeSample, GyroSample, SensorReading, SensorSnapshot
from tests.support.schema_check import check_schema
from titan_daemon.cli import main
from titan_daemon.config import (
    JOINTS_PER_LEG,
    LEGS,
    SIM_CONFIG_PATH,
    Config,
    ConfigError,
    load_config,
)
from titan_daemon.control.trot import TrotController
from titan_daemon.runtime.core import ControlCore
from titan_daemon.runtime.statemachine import State
from titan_daemon.runtime.streams import SCHEMAS, STREAMS
from titan_daemon.service.app import Service
from titan_daemon.service.command import resolve_config, sim_config
from titan_daemon.service.simproc import IpcCanBus, decode_frame, encode_frame
from titan_daemon.service.timing import LoopTiming, percentile_from_histogram

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- helpers


def snapshot(roll=0.0, pitch=0.0, stale=(), frozen=False) -> SensorSnapshot:
    """Sensor readings as the drivers' SensorReader reports them."""

    def reading(name, sample):
        reasons = (
            ("frozen",) if frozen and name in stale else (("too_old",) if name in stale else ())
        )
        return SensorReading(name, sample, 0.001, bool(reasons), reasons)

    att = AttitudeSample(roll, pitch, 0.0, 1, 0, 0.0, 0.0)
    gyro = GyroSample(0.0, 1, 0, 0.0, 0.0)
    return SensorSnapshot(
        reading("attitude", att), reading("roll_rate", gyro), reading("pitch_rate", gyro)
    )


def states_for(core: ControlCore, q_legs: np.ndarray) -> list[JointState]:
    """Joint replies (config order) reporting LEGS-order angles q_legs."""
    out = [None] * core.n
    for m, i in enumerate(core.perm):
        out[i] = JointState(float(q_legs.reshape(12)[m]), 0.0, 0.0, 0.0, 0.0)
    return out


def drive(core: ControlCore, t0: float, t1: float, dt: float, q_of=None, missing=(), **snap):
    """Run the core's tick (command, observe with perfect tracking) from t0 to t1."""
    t = t0
    while t < t1 - 1e-12:
        targets = core.command(t)
        q = targets[core.perm, 0].reshape(4, 3) if q_of is None else q_of(t)
        core.observe(t, states_for(core, q), missing, snapshot(**snap))
        t += dt
    return t


def standing_core(cfg: Config | None = None) -> tuple[ControlCore, float]:
    """A core that enabled, stood up (perfect tracking) and is standing."""
    cfg = cfg or load_config(None, ["control.stand_up_s=0.2"])
    core = ControlCore(cfg)
    sit = core.kin.ik(np.column_stack([core.kin.nominal_feet()[:, :2], np.full(4, -0.06)])).q_rad
    core.observe(0.0, states_for(core, sit), (), snapshot())
    assert core.handle_command(0.0, "mode", {"mode": "stand"})["ok"]
    assert core.state is State.ENABLING and core.need_enable
    core.enabled(0.01)
    assert core.state is State.STANDING_UP
    t = drive(core, 0.01, 0.4, 0.002)
    assert core.state is State.STANDING
    return core, t


# --------------------------------------------------------------------------- config


def test_the_sim_config_ships_in_the_package_and_is_what_run_sim_loads():
    # one file, package data (pyproject's package-data names it), loaded by run --sim
    assert SIM_CONFIG_PATH.is_file()
    assert SIM_CONFIG_PATH.parent == Path(titan_daemon.config.__file__).parent
    assert not (ROOT / "configs" / "sim.toml").exists()
    assert load_config(SIM_CONFIG_PATH) == sim_config()
    assert resolve_config(None, [], True) == sim_config()
    cfg = sim_config()
    assert cfg.can.interface == "virtual" and cfg.service.stand_on_start
    assert cfg.service.walk_on_start is True
    assert cfg != Config()  # it does change the defaults


def test_a_bad_sim_override_names_the_key():
    with pytest.raises(ConfigError, match=r"gait\.speed_mps"):
        sim_config(["gait.speed_mps=fast"])


def test_run_config_resolution(tmp_path):
    missing = str(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match=r"does not exist.*--sim"):
        resolve_config(None, [], False, default_path=missing)
    assert resolve_config(None, ["gait.speed_mps=0.05"], True).gait.speed_mps == 0.05
    # --config with --sim keeps the file's values but always runs on the virtual bus
    cfg = resolve_config(str(ROOT / "configs" / "titan8.toml"), [], True)
    assert cfg.can.interface == "virtual"
    assert cfg.robot == load_config(ROOT / "configs" / "titan8.toml").robot


def test_run_cli_usage_errors_exit_2(monkeypatch, tmp_path, capsys):
    import titan_daemon.service.command as command

    monkeypatch.setattr(command, "DEFAULT_CONFIG_PATH", str(tmp_path / "titan8.toml"))
    assert main(["run"]) == 2
    assert "titan8.toml does not exist" in capsys.readouterr().err
    assert main(["run", "--sim", "--duration", "0"]) == 2
    assert main(["run", "--sim-fault", "fl_knee:silent=true"]) == 2
    assert "needs --sim" in capsys.readouterr().err
    assert main(["run", "--sim", "--sim-fault", "fl_knee:bogus=1"]) == 2
    assert "unknown key 'bogus'" in capsys.readouterr().err
    assert main(["run", "--sim", "--set", "control.rate_hz=5"]) == 2
    assert "control.rate_hz" in capsys.readouterr().err


# --------------------------------------------------------------------------- core: states


def test_stand_up_interpolates_from_the_measured_soles_to_the_nominal_stance():
    cfg = load_config(None, ["control.stand_up_s=1.0"])
    core = ControlCore(cfg)
    kin = core.kin
    feet0 = np.column_stack([kin.nominal_feet()[:, :2], np.full(4, -0.06)])
    q_sit = kin.ik(feet0).q_rad
    core.observe(0.0, states_for(core, q_sit), (), snapshot())
    core.handle_command(0.0, "mode", {"mode": "stand"})
    core.enabled(0.0)
    first = core.command(0.0)
    np.testing.assert_allclose(first[core.perm, 0].reshape(4, 3), q_sit, atol=1e-9)
    mid = _command_at(core, 0.0, 0.5)[core.perm, 0].reshape(4, 3)
    fk = kin.fk(mid)
    # the soles stay put in x, y while the body rises: half way by symmetry of the quintic
    np.testing.assert_allclose(fk[:, :2], feet0[:, :2], atol=1e-9)
    np.testing.assert_allclose(fk[:, 2], 0.5 * (-0.06 - cfg.robot.body_height_m), atol=1e-9)
    end = _command_at(core, 0.5, 1.0)
    np.testing.assert_allclose(end[core.perm, 0].reshape(4, 3), kin.nominal_q(), atol=1e-9)
    assert core.state is State.STANDING
    # the controller's gains and its standing feed-forward at the end (ramped in from 0)
    ref = TrotController(cfg).step(None, 0.0)[0]
    np.testing.assert_allclose(end[core.perm, 2].reshape(4, 3), ref.kp)
    np.testing.assert_allclose(end[core.perm, 3].reshape(4, 3), ref.kd)
    assert np.all(first[:, 4] == 0.0)
    np.testing.assert_allclose(end[core.perm, 4].reshape(4, 3), ref.tau_ff_nm, atol=1e-9)


def _command_at(core: ControlCore, t0: float, t1: float) -> np.ndarray:
    """The targets at t1, ticking from t0 in 10 ms steps: a stand-up or sit-down advances
    by at most 20 ms per tick (a longer gap is a stall, which it does not jump over)."""
    n = max(1, math.ceil((t1 - t0) / 0.01 - 1e-9))
    for k in range(1, n):
        core.command(t0 + (t1 - t0) * k / n)
    return core.command(t1)


def test_sit_down_starts_from_the_last_command_and_ends_at_the_sit_height():
    core, t = standing_core()
    last = core.command(t)
    core.observe(t, states_for(core, last[core.perm, 0].reshape(4, 3)), (), snapshot())
    assert core.handle_command(t, "mode", {"mode": "sit"})["ok"]
    first = core.command(t)
    np.testing.assert_allclose(first, last, atol=1e-9)  # continuous: q, qd = 0, tau_ff
    end = _command_at(core, t, t + core.cfg.control.sit_down_s)
    fk = core.kin.fk(end[core.perm, 0].reshape(4, 3))
    np.testing.assert_allclose(fk[:, 2], -core.cfg.control.sit_height_m, atol=1e-9)
    assert np.all(end[:, 4] == 0.0)
    assert core.state is State.DISABLED and core.need_disable


def test_walk_stop_sit_disable_sequence_follows_the_state_machine():
    core, t = standing_core()
    ref = TrotController(core.cfg)
    r = core.handle_command(t, "mode", {"mode": "walk"})
    assert r["ok"] and core.state is State.WALKING
    targets = core.command(t)
    assert core.ctl.walking
    ref.start_walk(t, speed_mps=core.gait["speed_mps"])
    jt = ref.step(core.robot_state, t)[0]
    np.testing.assert_allclose(targets[core.perm, 0].reshape(4, 3), jt.q_rad, atol=1e-12)
    t = drive(core, t, t + 2.5, 0.002)
    assert core.state is State.WALKING
    assert not core.handle_command(t, "mode", {"mode": "sit"})["ok"]  # stop first
    assert core.handle_command(t, "mode", {"mode": "stop"})["ok"]
    assert core.state is State.STOPPING
    t = drive(core, t, t + 3.5, 0.002)
    assert core.state is State.STANDING and not core.ctl.walking
    assert core.distance_m > 0.05  # leg odometry with perfect tracking follows the plan
    assert core.handle_command(t, "mode", {"mode": "sit"})["ok"]
    t = drive(core, t, t + core.cfg.control.sit_down_s + 0.01, 0.002)
    assert core.state is State.DISABLED and core.need_disable
    reasons = [tr.reason for tr in core.sm.transitions]
    assert reasons[-3:] == ["four-leg support reached", "sit requested", "sat down"]


def test_commands_refused_by_state_change_nothing():
    core = ControlCore(load_config(None))
    before = list(core.sm.transitions)
    r = core.handle_command(0.0, "mode", {"mode": "walk"})
    assert not r["ok"] and "stand first" in r["error"]
    assert core.sm.transitions == before and core.state is State.DISABLED
    gait = dict(core.gait)
    # a 2 m stride: within each key's range, but the feet cannot reach
    r = core.handle_command(0.0, "gait", {"speed_mps": 1.0, "cycle_s": 2.0})
    assert not r["ok"] and "cannot be walked" in r["error"]
    assert core.gait == gait
    r = core.handle_command(0.0, "gait", {"speed_mps": 0.15})
    assert r["ok"] and core.gait == {**gait, "speed_mps": 0.15}
    r = core.handle_command(0.0, "gait", {"feedback": "b"})
    assert r["ok"] and core.gait["feedback"] == "b"  # attitude feedback ships


def test_gait_parameters_apply_at_the_next_walk_start():
    core, t = standing_core()
    assert core.handle_command(t, "gait", {"speed_mps": 0.15, "cycle_s": 1.2})["ok"]
    core.handle_command(t, "mode", {"mode": "walk"})
    core.command(t)
    assert core.walk_gait["speed_mps"] == 0.15 and core.walk_gait["cycle_s"] == 1.2
    r = core.handle_command(t, "gait", {"speed_mps": 0.05})
    assert r["ok"] and "next cycle boundaries" in r["applies"]
    assert core.walk_gait["speed_mps"] == 0.15  # the walk's start; the route changes speed


def test_estop_damps_and_only_reset_leaves_damping():
    core, t = standing_core()
    assert core.handle_command(t, "estop", {})["ok"]
    assert core.state is State.DAMPING and core.targets_outdated
    damp = core.command(t)
    assert np.all(damp[:, 2] == 0) and np.all(damp[:, 3] == core.cfg.control.damping_kd)
    assert not core.handle_command(t, "mode", {"mode": "stand"})["ok"]
    assert core.handle_command(t, "mode", {"mode": "reset"})["ok"]
    # the recovery motion first (enter-motor-mode again, tests/unit/test_recovery.py)
    assert core.state is State.RECOVERING and core.need_enable


# --------------------------------------------------------------------------- core: safety


def test_missing_replies_fault_after_exactly_max_missed_cycles():
    core, t = standing_core()
    n = core.cfg.control.max_missed_replies
    idx = core.names.index("fr_knee")
    q = core.targets[core.perm, 0].reshape(4, 3)
    for k in range(n):
        core.command(t)
        faults = core.observe(t, states_for(core, q), (idx,), snapshot())
        assert (faults != []) == (k == n - 1)
        t += 0.002
    assert core.state is State.DAMPING
    assert core.sm.reason == f"joint fr_knee: no reply for {n} consecutive cycles"


@pytest.mark.parametrize(
    ("snap", "reason"),
    [
        ({"stale": ("attitude",), "frozen": True}, "sensor attitude stale (frozen)"),
        ({"stale": ("pitch_rate",)}, "sensor pitch_rate stale (too_old)"),
        ({"roll": math.radians(31)}, "tilt over the limit: roll +31.0 deg"),
        ({"pitch": math.radians(-30.5)}, "pitch -30.5 deg"),
    ],
)
def test_sensor_and_tilt_faults_damp_with_the_reason(snap, reason):
    core, t = standing_core()
    q = core.targets[core.perm, 0].reshape(4, 3)
    core.command(t)
    assert core.observe(t, states_for(core, q), (), snapshot(**snap))
    assert core.state is State.DAMPING and reason in core.sm.reason


def test_tilt_just_under_the_limit_is_no_fault():
    core, t = standing_core()
    q = core.targets[core.perm, 0].reshape(4, 3)
    core.command(t)
    assert core.observe(t, states_for(core, q), (), snapshot(roll=math.radians(29.9))) == []
    assert core.state is State.STANDING


def test_joint_limit_fault_only_beyond_the_margin():
    core, t = standing_core()
    i = core.names.index("rl_hip_yaw")
    upper, margin = core.cfg.joints[i].upper_rad, core.cfg.control.joint_limit_margin_rad
    q = core.targets[core.perm, 0].reshape(4, 3).copy()
    m = int(np.flatnonzero(core.perm == i)[0])
    q.reshape(12)[m] = upper + 0.9 * margin
    core.command(t)
    assert core.observe(t, states_for(core, q), (), snapshot()) == []
    q.reshape(12)[m] = upper + 1.1 * margin
    assert core.observe(t, states_for(core, q), (), snapshot())
    assert (
        core.sm.reason.startswith("joint rl_hip_yaw at +") and "beyond its limit" in core.sm.reason
    )


def test_bus_off_is_a_fault_and_faults_are_ignored_while_disabled():
    core = ControlCore(load_config(None))
    q = core.kin.nominal_q()
    core.observe(0.0, states_for(core, q), (), snapshot(roll=1.0), bus_off=("can1",))
    assert core.state is State.DISABLED and core.sm.faults == []
    core, t = standing_core()
    core.command(t)
    assert core.observe(t, states_for(core, q), (), snapshot(), bus_off=("can1",))
    assert core.sm.reason == "bus-off on can1"


def test_reordered_joint_table_maps_targets_by_name():
    base = load_config(None, ["control.stand_up_s=0.2"])
    shuffled = dataclasses.replace(base, joints=tuple(reversed(base.joints)))
    a, ta = standing_core(base)
    b, tb = standing_core(shuffled)
    qa = a.command(ta)
    qb = b.command(tb)
    for leg in LEGS:
        for j in JOINTS_PER_LEG:
            name = f"{leg}_{j}"
            np.testing.assert_allclose(qa[a.names.index(name)], qb[b.names.index(name)])


# --------------------------------------------------------------------------- payloads


def test_payloads_match_the_stream_schemas_in_every_state():
    core, t = standing_core()
    core.handle_command(t, "mode", {"mode": "walk"})
    seen = set()
    for _ in range(700):  # pre-sway and into the walk
        targets = core.command(t)
        q = targets[core.perm, 0].reshape(4, 3)
        core.observe(t, states_for(core, q), (), snapshot())
        p = core.payloads(t, 1_700_000_000_000_000_000)
        assert set(p) == set(STREAMS) - {"diagnostics"}
        for stream, payload in p.items():
            check_schema(SCHEMAS[stream], payload, stream)
        seen.add((p["gait"]["state"], p["body"]["support_diagonal"] is None))
        t += 0.002
    assert ("walking", False) in seen and ("walking", True) in seen
    core.handle_command(t, "estop", {})
    core.command(t)
    for stream, payload in core.payloads(t, 1_700_000_000_000_000_000).items():
        check_schema(SCHEMAS[stream], payload, stream)


def test_body_planned_follows_the_stand_up_and_the_sit_down():
    """body.planned's height is where the posture motion puts the body (soles commanded
    in the body frame on the ground), not the standing height, during both motions."""
    cfg = load_config(None, ["control.stand_up_s=0.2", "control.sit_down_s=0.2"])
    core = ControlCore(cfg)
    sit = core.kin.ik(np.column_stack([core.kin.nominal_feet()[:, :2], np.full(4, -0.06)])).q_rad
    core.observe(0.0, states_for(core, sit), (), snapshot())
    assert core.handle_command(0.0, "mode", {"mode": "stand"})["ok"]
    core.enabled(0.01)
    heights, t = [], 0.01
    for state in (State.STANDING_UP, State.SITTING_DOWN):
        if state is State.SITTING_DOWN:
            assert core.handle_command(t, "mode", {"mode": "sit"})["ok"]
        while True:
            targets = core.command(t)
            if core.state is not state:
                break
            q = targets[core.perm, 0].reshape(4, 3)
            core.observe(t, states_for(core, q), (), snapshot())
            planned = core.payloads(t, 0)["body"]["planned"]["z"]
            heights.append((state, planned, -float(core.kin.fk(q)[:, 2].mean())))
            t += 0.002
    up = [h for s, h, _ in heights if s is State.STANDING_UP]
    down = [h for s, h, _ in heights if s is State.SITTING_DOWN]
    assert up[0] == pytest.approx(0.06, abs=0.005) and up[-1] == pytest.approx(0.25, abs=0.005)
    assert down[0] == pytest.approx(0.25, abs=0.005)
    assert down[-1] == pytest.approx(cfg.control.sit_height_m, abs=0.01)
    for _, planned, commanded in heights:  # the commanded soles' height, tick by tick
        assert planned == pytest.approx(commanded, abs=1e-9)


# --------------------------------------------------------------------------- timing


def test_loop_timing_statistics_against_numpy():
    rng = np.random.default_rng(3)
    period = 0.002
    timing = LoopTiming(period, window=512)
    wake = np.cumsum(period + rng.normal(0, 50e-6, 2000)) + 10.0
    deadlines = 10.0 + period * np.arange(1, 2001)
    work = rng.uniform(200e-6, 2.2e-3, 2000)
    for w, d, k in zip(wake, deadlines, work, strict=True):
        timing.tick(float(w), float(d))
        timing.tick_end(float(w + k), float(d + period))
    periods = np.diff(wake)
    live = timing.stats()
    recent = periods[-511:]  # the window holds the last 512 ticks, 511 of them with a period
    assert live["period_p99_s"] == pytest.approx(np.percentile(np.r_[periods[-512], recent], 99))
    assert live["period_max_s"] == pytest.approx(max(periods[-512:].max(), 0))
    run = timing.run_stats()
    err = np.abs(periods - period)
    assert abs(run["period_error_p99_s"] - np.percentile(err, 99)) <= 2e-6
    assert abs(run["period_p50_s"] - np.percentile(periods, 50)) <= 2e-6
    overruns = int(np.sum(wake + work > deadlines + period))
    assert timing.overruns == overruns and run["ticks"] == 2000


def test_histogram_percentile_is_the_upper_bin_edge():
    h = np.zeros(10, dtype=np.int64)
    h[[2, 5]] = [99, 1]
    assert percentile_from_histogram(h, 99, 1.0) == 3.0
    assert percentile_from_histogram(h, 100, 1.0) == 6.0
    assert math.isnan(percentile_from_histogram(np.zeros(3), 50))


# --------------------------------------------------------------------------- transport


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x7FF, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE0F, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x12, is_remote_frame=True, dlc=0, is_extended_id=False),
        can.Message(arbitration_id=0x40, data=bytes(8), is_error_frame=True),
    ],
)
def test_ipc_frames_round_trip(msg):
    msg.timestamp = 1234.5
    out = decode_frame(encode_frame(msg))
    assert out.equals(msg, timestamp_delta=0.0, check_channel=False, check_direction=False)
    assert decode_frame(b"short") is None


@pytest.mark.timeout(10)
def test_ipc_bus_full_buffer_and_closed_peer_raise_can_errors():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    bus = IpcCanBus(f"fd:{a.detach()}")
    peer = IpcCanBus(f"fd:{b.detach()}", can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}])
    try:
        bus.send(can.Message(arbitration_id=0x11, data=b"x", is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x10, data=b"y", is_extended_id=False))
        got = peer.recv(1.0)
        assert got.arbitration_id == 0x10 and got.data == b"y"  # 0x11 filtered out
        assert peer.recv(0.0) is None
        assert bus.fileno() >= 0
        with pytest.raises(can.CanOperationError, match="Transmit buffer full") as e:
            for _ in range(1_000_000):
                bus.send(can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False))
        assert e.value.error_code == errno.ENOBUFS
    finally:
        peer.shutdown()
    with pytest.raises(can.CanOperationError, match=r"closed|reset by peer"):
        while True:
            bus.recv(0.5)
    bus.shutdown()


# --------------------------------------------------------------------------- in-process runs


def _quick(tmp_path, *extra: str) -> Config:
    return sim_config(
        [
            "service.telemetry=false",
            "service.lock_memory=false",
            "service.sched_fifo_priority=0",
            "service.status_interval_s=0",
            "control.stand_up_s=0.5",
            # a sit-down of 0.5 s lands the body hard enough to fold the knees past their
            # limit now and then (all four at -2.65..-2.69 rad, a fault: 2 of 4 CI runs)
            "control.sit_down_s=1.0",
            "sim.initial_pose=stand",
            # the wiring is under test here, not the machine's timing: a busy machine
            # (the whole suite, other jobs) must not cause missing-reply or stale faults
            "control.max_missed_replies=100",
            "control.max_late_replies=100",
            "sensors.stale_after_s=0.2",
            "sensors.max_delay_s=0.05",
            # nor a stall of this test process: the simulated actuators' watchdog (0.1 s)
            # damps every joint while no command comes and the robot collapses onto its
            # folded knees (-2.65 rad, beyond their limit: a fault, as in a CI run; a 0.6 s
            # stall at the start of the sit-down does it in lockstep)
            "sim.watchdog_s=1.0",
            f"recorder.dir={tmp_path}",
            *extra,
        ]
    )


class _Null:
    def write(self, s):
        return len(s)

    def flush(self):
        pass


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_service_stands_walks_and_stops_cleanly_on_its_own(tmp_path):
    from titan_daemon.service.timing import run_precise

    svc = Service(_quick(tmp_path), sim=True, duration_s=3.0, install_signals=False, out=_Null())
    assert run_precise(svc.run()) == 0
    d = svc.summary_data
    assert d["state"] == "disabled" and d["faults"] == [] and d["walks"] == 1
    states = [tr.target for tr in svc.core.sm.transitions]
    for s in (State.STANDING_UP, State.STANDING, State.WALKING, State.STOPPING, State.SITTING_DOWN):
        assert s in states
    assert d["recorder"]["samples"] == d["loop"]["ticks"] and d["recorder"]["dropped"] == 0
    assert d["sim_travel_m"] > 0.0


class _DyingRecorderTask(Service):
    async def _recorder_task(self) -> None:
        await asyncio.sleep(1.5)
        raise OSError("disk on fire")


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_dying_task_damps_and_exits_non_zero(tmp_path):
    from titan_daemon.service.timing import run_precise

    svc = _DyingRecorderTask(_quick(tmp_path), sim=True, install_signals=False, out=_Null())
    assert run_precise(svc.run()) == 1
    d = svc.summary_data
    assert d["state"] == "damping"
    assert d["reason"] == "task recorder died: OSError: disk on fire"
    assert d["failures"] == ["task recorder died: OSError: disk on fire"]


class _LocalEstop(Service):
    """Calls handle_command("estop") on the loop once the robot stands or walks."""

    reply: dict | None = None
    state_after: State | None = None

    async def _command_task(self) -> None:
        async def estop_when_up() -> None:
            while self.core.state not in (State.STANDING, State.WALKING):
                await asyncio.sleep(0.01)
            self.reply = await self.handle_command("estop", {})
            self.state_after = self.core.state

        side = asyncio.ensure_future(estop_when_up())
        try:
            await super()._command_task()
        finally:
            side.cancel()


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_an_estop_through_handle_command_takes_the_one_estop_path(tmp_path):
    from titan_daemon.service.timing import run_precise

    svc = _LocalEstop(
        _quick(tmp_path), sim=True, duration_s=3.0, install_signals=False, out=_Null()
    )
    assert run_precise(svc.run()) == 3  # ended in damping after an e-stop
    # answered by the loop's tick (request_estop's reply carries the tick's t and t_ns),
    # with damping already commanded, not queued behind the commands task
    assert svc.reply is not None and svc.reply["ok"], svc.reply
    assert "t" in svc.reply and "t_ns" in svc.reply
    assert svc.state_after is State.DAMPING
    assert svc.summary_data["state"] == "damping"


@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "module, cls, target, why",
    [
        (
            "titan_daemon.recording.writer",
            "Recorder",
            "_run",
            "the MCAP writer (thread or process) died",
        ),
        (
            "titan_daemon.telemetry.server",
            "TelemetryServer",
            "_run_worker",
            "the telemetry publisher",
        ),
    ],
)
def test_a_dead_worker_thread_damps_and_exits_non_zero(
    tmp_path, monkeypatch, module, cls, target, why
):
    import importlib
    import threading

    from titan_daemon.service.timing import run_precise

    klass = getattr(importlib.import_module(module), cls)
    real = getattr(klass, target)

    def dies_later(self, *a, **kw):
        # runs as the thread's target: die a second after the start
        threading.Event().wait(1.0)
        raise RuntimeError("worker bug")

    monkeypatch.setattr(klass, target, dies_later)
    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # expected, keep quiet
    port = _free_port()
    cfg = _quick(
        tmp_path,
        "service.telemetry=true",
        f'zenoh.listen=["tcp/127.0.0.1:{port}"]',
        "recorder.process=false",  # the writer thread (the process: the next test)
    )
    svc = Service(cfg, sim=True, duration_s=20.0, install_signals=False, out=_Null())
    assert run_precise(svc.run()) == 1  # well before the 20 s: the death ends the run
    d = svc.summary_data
    assert d["state"] == "damping" and d["uptime_s"] < 15.0
    assert any(why in f for f in d["failures"]), d["failures"]
    assert real is not dies_later


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _GcWatch(Service):
    async def _recorder_task(self) -> None:
        import gc

        await asyncio.sleep(0.5)
        self.gc_threshold_running = gc.get_threshold()
        await super()._recorder_task()


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_no_automatic_full_gc_while_running_and_thresholds_restored(tmp_path):
    import gc

    from titan_daemon.service.timing import run_precise

    before = gc.get_threshold()
    svc = _GcWatch(_quick(tmp_path), sim=True, duration_s=1.5, install_signals=False, out=_Null())
    assert run_precise(svc.run()) == 0
    running = svc.gc_threshold_running
    assert running[:2] == before[:2]  # the young generations stay automatic
    assert running[2] >= 1 << 30  # no full collection on its own (13-19 ms at start-up)
    assert gc.get_threshold() == before


class _KilledRecorderProcess(Service):
    async def _recorder_task(self) -> None:
        await asyncio.sleep(1.0)
        self.recorder._proc.kill()  # the writer process dies (OOM killer, a bug)
        await super()._recorder_task()


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_dead_recorder_process_damps_and_exits_non_zero(tmp_path):
    from titan_daemon.recording.process import RecorderProcess
    from titan_daemon.service.timing import run_precise

    cfg = _quick(tmp_path, "recorder.process=true")
    svc = _KilledRecorderProcess(cfg, sim=True, duration_s=20.0, install_signals=False, out=_Null())
    assert run_precise(svc.run()) == 1
    assert isinstance(svc.recorder, RecorderProcess)
    d = svc.summary_data
    assert d["state"] == "damping" and d["uptime_s"] < 15.0
    assert any("the MCAP writer (thread or process) died" in f for f in d["failures"])


def test_diagnostics_refresh_runs_in_parts_only_in_a_ticks_slack(tmp_path):
    svc = Service(_quick(tmp_path), sim=True, install_signals=False, out=_Null())
    parts = []
    svc._refresh_diagnostics = parts.append  # record which part ran
    slack = svc._diag_min_slack_s
    assert slack == pytest.approx(min(0.0006, 0.3 * svc.period_s))
    svc._next_diag = 1.0
    svc._diagnostics_step(0.99, 0.99 + 2 * slack)  # not due yet
    assert parts == []
    svc._diagnostics_step(1.0, 1.0 + 0.5 * slack)  # due, but no room before the deadline
    assert parts == []
    for k in range(4):  # one part per tick with room: loop timing, channels, joints, sensors
        svc._diagnostics_step(1.0 + 0.002 * k, 1.0 + 0.002 * k + 2 * slack)
    assert parts == [0, 1, 2, 3]
    assert svc._next_diag == pytest.approx(1.1)  # the next round 0.1 s after it began
    svc._diagnostics_step(1.05, 1.05 + 2 * slack)
    assert parts == [0, 1, 2, 3]  # round done, not due
    svc._diagnostics_step(1.7, 1.7)  # overdue by > 5 intervals: runs even without room
    assert parts[-1] == 0
