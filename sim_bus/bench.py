"""``titan-sim bench``: lockstep plant + nodes + bus with a trivial stand controller.

The controller side is what a real one does per tick, on python-can buses of the
``titan-virtual`` interface: encode twelve MIT commands holding the stance (the
drivers' batched codec, as JointBus does), send them, ``sim.advance(period)``, receive
and decode every reply and sensor frame. The simulator answers a period's twelve
commands in one vectorised step (``SimRobot.batched`` counts those periods). Reported:

* real-time factor of the closed loop and of the simulator alone (plant + nodes + bus);
* cost per control period, split into physics (``mj_step``), node emulation (frame
  handling, codecs, faults, sensors) and bus (the in-process channel's queues on the
  simulator's side), plus the controller side's own cost;
* the baseline measured in the same run: the bare ``mj_step`` rate of the same model
  in the same stance, i.e. the real-time factor of physics with nothing around it.
"""

from __future__ import annotations

import gc
import math
import platform
import time
from typing import Any

import can
import mujoco
import numpy as np

from drivers.codec import (
    REPLY_DLC,
    CommandBatch,
    JointBatch,
    JointCodec,
    Ranges,
    SpecialCommand,
    special_frame,
)
from drivers.sensors import decode_attitude, decode_gyro
from titan_daemon.config import Config

from .plant import Plant
from .robot import SimRobot

__all__ = ["TARGET_RTF", "format_report", "run_bench"]

TARGET_RTF = 20.0
"""Issue 4: real-time factor at least 20 at a 500 Hz control period with 1 kHz physics."""

STAND_KP = 150.0
STAND_KD = 2.0


def _bare_mj_step_rate(cfg: Config, seconds: float) -> float:
    """Steps per second of mj_step(nstep=steps per period) on the same model, standing."""
    plant = Plant(cfg)
    q0 = plant.stance_q(cfg.robot.foot_x_m, cfg.robot.foot_y_m, cfg.robot.body_height_m)
    kp = [STAND_KP] * 12
    plant.set_drive(kp, [STAND_KD] * 12, [STAND_KP * q for q in q0])
    m, d = plant.model, plant.data
    mujoco.mj_step(m, d, nstep=200)  # settle on the ground: the contacts of a stand
    n = max(200, int(seconds / plant.dt_s))
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=n)
    return n / (time.perf_counter() - t0)


def run_bench(
    cfg: Config | None = None, *, seconds: float = 2.0, control_hz: float = 500.0
) -> dict[str, Any]:
    """Run the benchmark for ``seconds`` of simulated time; returns the figures."""
    cfg = cfg or Config()
    sim = SimRobot(cfg, profile=False)
    period = 1.0 / control_hz
    steps_per_period = round(period / sim.dt_s)
    if steps_per_period < 1 or abs(steps_per_period * sim.dt_s - period) > 1e-9:
        sim.close()
        raise ValueError(
            f"control period 1/{control_hz} s is not a whole number of physics steps ({sim.dt_s} s)"
        )
    host = {ch: sim.open_host_bus(ch) for ch in cfg.can.channels}
    try:
        codecs = [JointCodec(j.id, Ranges.from_config(cfg.joint_ranges(j))) for j in cfg.joints]
        joints = [(host[j.channel], j.id) for j in cfg.joints]
        encoder = CommandBatch(
            codecs, [j.direction for j in cfg.joints], [j.offset_rad for j in cfg.joints]
        )
        decoder = JointBatch(codecs)
        index = {j.id: i for i, j in enumerate(cfg.joints)}
        r = cfg.robot
        q0 = sim.plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
        targets = np.array([(q, 0.0, STAND_KP, STAND_KD, 0.0) for q in q0])  # model space
        enter = special_frame(SpecialCommand.ENTER_MOTOR_MODE)
        for bus, cid in joints:
            bus.send(can.Message(arbitration_id=cid, data=enter, is_extended_id=False))
        s = cfg.sensors
        buses = list(host.values())
        stats = {"replies": 0, "sensor_frames": 0, "advance_s": 0.0}
        n_joints = len(codecs)

        def tick() -> None:
            for (bus, cid), data in zip(joints, encoder.encode(targets), strict=True):
                bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
            t0 = time.perf_counter()
            sim.advance(period)
            stats["advance_s"] += time.perf_counter() - t0
            replies: list = [None] * n_joints
            got = 0
            for bus in buses:
                while (msg := bus.recv(0.0)) is not None:
                    a = msg.arbitration_id
                    if a == cfg.can.master_id and len(msg.data) == REPLY_DLC:
                        i = index.get(msg.data[0])
                        if i is not None and replies[i] is None:
                            replies[i] = msg.data
                            got += 1
                        stats["replies"] += 1
                    elif a == s.attitude_id:
                        decode_attitude(msg.data)
                        stats["sensor_frames"] += 1
                    elif a in (s.gyro_roll_id, s.gyro_pitch_id):
                        decode_gyro(msg.data)
                        stats["sensor_frames"] += 1
            if got == n_joints:
                decoder.decode_replies(replies)
            else:
                for codec, data in zip(codecs, replies, strict=True):
                    if data is not None:
                        codec.decode_reply(data)

        for _ in range(max(1, round(0.2 / period))):  # warm-up: settle, fill caches
            tick()
        n = max(1, round(seconds / period))

        def timed(instrumented: bool) -> float:
            sim.profiling = instrumented
            sim.reset_profile()
            gc_was = gc.isenabled()
            gc.disable()
            try:
                t0 = time.perf_counter()
                for _ in range(n):
                    tick()
                return time.perf_counter() - t0
            finally:
                sim.profiling = False
                if gc_was:
                    gc.enable()

        # The real-time factors come from a plain pass (the simulator's share: the time
        # inside sim.advance()); the split from a second pass with the simulator's own
        # timers on (a perf_counter pair per frame and per physics call).
        stats.update(replies=0, sensor_frames=0, advance_s=0.0)
        batched0 = sim.batched
        wall = timed(False)
        batched = sim.batched - batched0
        frames = dict(stats)
        wall_instr = timed(True)
        prof = dict(sim.profile)
        truth = sim.truth()
    finally:
        for b in host.values():
            b.shutdown()
        sim.close()
    bare = _bare_mj_step_rate(cfg, min(seconds, 2.0))
    sim_time = n * period
    sim_total = prof["total_s"]
    us = 1e6 / n
    per = {
        "physics": prof["physics_s"] * us,
        "nodes": (sim_total - prof["physics_s"] - prof["bus_s"]) * us,
        "bus": prof["bus_s"] * us,
        "simulator": sim_total * us,
        "controller": (wall_instr - sim_total) * us,
        "total": wall_instr * us,
    }
    rtf = sim_time / wall
    rtf_sim = sim_time / frames["advance_s"]  # time inside sim.advance(), plain pass
    bare_rtf = bare * sim.dt_s
    return {
        "control_hz": control_hz,
        "physics_hz": 1.0 / sim.dt_s,
        "periods": n,
        "sim_time_s": sim_time,
        "wall_s": wall,
        "rtf_closed_loop": rtf,
        "rtf_simulator": rtf_sim,
        "per_period_us": {k: round(v, 2) for k, v in per.items()},
        "frames_per_period": {
            "commands": len(cfg.joints),
            "replies": frames["replies"] / n,
            "sensor": frames["sensor_frames"] / n,
        },
        "vectorised_periods": batched / n,
        "baseline": {
            "bare_mj_step_per_s": round(bare, 1),
            "bare_mj_step_rtf": round(bare_rtf, 2),
            "physics_in_loop_per_step_us": round(per["physics"] / steps_per_period, 2),
            "bare_mj_step_us": round(1e6 / bare, 2),
        },
        "target": {
            "rtf_min": TARGET_RTF,
            "simulator_met": rtf_sim >= TARGET_RTF,
            "closed_loop_met": rtf >= TARGET_RTF,
        },
        "stand_check": {
            "body_height_m": round(float(truth.body_pos_m[2]), 4),
            "tilt_deg": round(
                math.degrees(math.hypot(truth.body_rpy_rad[0], truth.body_rpy_rad[1])), 4
            ),
        },
        "host": {
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "python_can": can.__version__,
            "numpy": np.__version__,
            "machine": platform.machine(),
        },
    }


def format_report(r: dict[str, Any]) -> str:
    """The figures as a few human-readable lines."""
    p, b = r["per_period_us"], r["baseline"]
    ok = "met" if r["target"]["simulator_met"] else "NOT met"
    return "\n".join(
        [
            f"titan-sim bench: {r['control_hz']:g} Hz control, {r['physics_hz']:g} Hz physics, "
            f"{r['periods']} periods ({r['sim_time_s']:.2f} s simulated in {r['wall_s']:.2f} s)",
            f"  real-time factor: simulator {r['rtf_simulator']:.1f} (target >= "
            f"{r['target']['rtf_min']:g}: {ok}), closed loop with the controller's "
            f"python-can side {r['rtf_closed_loop']:.1f}",
            f"  per control period [us]: physics {p['physics']:.1f}, nodes {p['nodes']:.1f}, "
            f"bus {p['bus']:.1f} = simulator {p['simulator']:.1f}; controller side "
            f"{p['controller']:.1f}; total {p['total']:.1f} (periods answered vectorised: "
            f"{100 * r['vectorised_periods']:.0f} %)",
            f"  baseline (same run): bare mj_step {b['bare_mj_step_per_s']:.0f} steps/s = "
            f"{b['bare_mj_step_us']:.1f} us/step = real-time factor {b['bare_mj_step_rtf']:.1f}; "
            f"in the loop {b['physics_in_loop_per_step_us']:.1f} us/step",
        ]
    )
