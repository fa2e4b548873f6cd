"""The walking scenarios (stand, flat-trot, energy and the paper's walks): the daemon's
sequence on the lockstep rig.

:func:`run_walk` drives the daemon's per-tick logic (:class:`LockstepDaemon`, i.e.
ControlCore with its state machine and safety checks) as ``run --sim`` with
``stand_on_start`` does: ``stand`` once every joint answers and the sensors are fresh
(enable, the stand-up), ``walk`` 1 s after the stand pose is reached, ``stop`` after
``walk_s`` (at the next four-leg support), and the run ends 0.5 s after the robot stands
again (without a walk: ``STAND_HOLD_S`` after the walk would have started). A fault ends
it 0.5 s into the damping. The figures are :class:`titan_daemon.lockstep.metrics.Metrics`.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from collections.abc import Callable
from typing import Any

from titan_daemon.config import Config
from titan_daemon.lockstep.metrics import Metrics
from titan_daemon.lockstep.rig import LockstepRig
from titan_daemon.lockstep.sequencer import LockstepDaemon
from titan_daemon.runtime.planning import gait_params, gait_verdict
from titan_daemon.runtime.statemachine import State

__all__ = [
    "ENERGY_SWAYS",
    "FLAT_TROT_S",
    "SETTINGS",
    "STAND_HOLD_S",
    "GaitRefused",
    "ObserverFor",
    "TickObserver",
    "run_walk",
    "scenario_runs",
]

log = logging.getLogger("titan_daemon.lockstep")


class GaitRefused(ValueError):
    """The scenario's gait cannot be walked (joint limits, actuator torque): its reason."""


STAND_HOLD_S = 5.0
FLAT_TROT_S = 20.0
ENERGY_SWAYS = ("lateral", "lateral_longitudinal", "3d", "none")
SETTINGS = {"energy": {"gait": {"torque_check": "report"}}}
"""The walks' own settings (as paper_scenarios.SETTINGS): energy compares body trajectories
of which the conventional ones ask more torque than the actuators give at 0.2 m/s (the
lateral sway: 21.6 N m at a knee), so it walks them and reports the excess."""
WALK_AFTER_STAND_S = 1.0  # standing before the walk request
REST_S = 0.5  # the run goes on this long after the robot stands again (or damps)
READY_TIMEOUT_S = 5.0  # stand_on_start's wait for every joint and fresh sensors

# Called once per control tick after the replies and sensors of that tick are in:
# observer(t_s, daemon, truth): truth is the plant's after the tick (the metrics' own;
# with the sole forces while walking). Recording hooks here.
TickObserver = Callable[[float, LockstepDaemon, Any], None]

# observer_for(label, cfg, run name) -> the observer of that run (or None): label "" for a
# single-run scenario, the body trajectory for each run of energy.
ObserverFor = Callable[[str, Config, str], "TickObserver | None"]


# velocity(t) -> the velocity command at t seconds into the walk (vx_mps, wz_radps), sent
# as an operator's teleop would, VELOCITY_RATE_HZ times a second (the dead-man holds).
VelocityScript = Callable[[float], dict[str, float]]
VELOCITY_RATE_HZ = 10.0


async def run_walk(
    cfg: Config,
    *,
    walk_s: float | None,
    name: str,
    progress: bool = False,
    observer: TickObserver | None = None,
    velocity: VelocityScript | None = None,
) -> dict[str, Any]:
    """Enable, stand up, (walk for walk_s and stop,) hold (module doc); the JSON result.
    With ``velocity`` the walk starts, changes and stops by velocity commands (zero at
    walk_s) instead of ``mode walk`` / ``stop``. Raises :class:`GaitRefused` before
    anything runs when the gait cannot be walked (the daemon's own plan-time check,
    :func:`titan_daemon.runtime.planning.gait_verdict`)."""
    torque_check = None  # with gait.torque_check = report: the excess the walk runs with
    if walk_s is not None:
        why, torque_check = gait_verdict(cfg, gait_params(cfg))
        if why is not None:
            raise GaitRefused(f"{name}: {why}")
    t_wall = time.perf_counter()
    metrics = Metrics.for_config(cfg)
    stand_up_s = cfg.control.stand_up_s
    async with LockstepRig(cfg) as rig:
        d = LockstepDaemon(cfg, rig)
        started = stopped = False
        next_print = 0.0
        next_velocity = 0.0
        while True:
            t = rig.now()
            t_up = d.t_state.get(State.STANDING_UP)
            t_walk = None if t_up is None else t_up + stand_up_s + WALK_AFTER_STAND_S
            if t_up is None:
                if not d.stand_when_ready(t) and t > READY_TIMEOUT_S:
                    raise RuntimeError(f"{name}: the robot is not ready to stand up: {d.faults}")
            elif velocity is not None and walk_s is not None and t >= t_walk and not stopped:
                if t >= next_velocity:
                    next_velocity = t + 1.0 / VELOCITY_RATE_HZ
                    stopped = t >= t_walk + walk_s
                    v = {"vx_mps": 0.0, "wz_radps": 0.0} if stopped else velocity(t - t_walk)
                    started = bool(d.command(t, "velocity", v).get("ok")) or started
            elif walk_s is not None and not started and t >= t_walk:
                started = True
                d.mode(t, "walk")
            elif started and not stopped and t >= t_walk + walk_s:
                stopped = True
                d.mode(t, "stop")
            await d.tick()
            core = d.core
            # the soles' forces (the centre of pressure) only while walking: their decode
            # is half the cost of a truth
            walking = core.plan is not None and core.plan.mode == "walk"
            truth = rig.sim.truth(forces=walking)
            if core.plan is not None:
                metrics.update(truth, core.plan, rig.period_s, t)
            if observer is not None:
                observer(t, d, truth)
            state = d.state
            if progress and time.perf_counter() >= next_print:
                next_print = time.perf_counter() + 0.5
                print(f"\r{name}: sim t = {t:6.2f} s  {state.value:12s}", end="", file=sys.stderr)
            if metrics.fell:
                break
            if state is State.DAMPING and t >= d.t_state[State.DAMPING] + REST_S:
                log.warning("%s: damping (%s)", name, "; ".join(d.faults) or core.sm.reason)
                break
            if walk_s is None and t_walk is not None and t >= t_walk + STAND_HOLD_S:
                break
            if stopped and state is State.STANDING and t >= d.t_state[State.STANDING] + REST_S:
                break
        sim_t = rig.now()
        counters = rig.joints.diagnostics()
        ik_faults = d.core.ik_faults
        final_state = d.state.value
        faults = list(d.faults)
    if progress:
        print(file=sys.stderr)
    out = {
        "scenario": name,
        "feedback": cfg.control.feedback,
        "sway": cfg.gait.sway,
        "speed_mps_commanded": cfg.gait.speed_mps,
        "sim_time_s": sim_t,
        "wall_time_s": time.perf_counter() - t_wall,
    }
    out.update(metrics.result())
    out["realtime_factor"] = sim_t / out["wall_time_s"]
    out["torque_check"] = torque_check  # why the actuators cannot carry the plan, or None
    out["final_state"] = final_state
    out["faults"] = faults  # the daemon's fault reasons (each led to damping)
    out["ik_faults"] = ik_faults
    out["missing_replies"] = sum(
        int(v.get("missing", 0)) for v in counters.get("joints", {}).values()
    )
    return out


def scenario_runs(
    cfg: Config, name: str, duration_s: float | None = None
) -> list[tuple[str, Config, float | None, str]]:
    """``(label, cfg, walk_s, run name)`` of each :func:`run_walk` run of scenario
    ``name`` (stand, flat-trot, energy); [] for the others."""
    walk = FLAT_TROT_S if duration_s is None else duration_s
    if name == "stand":
        return [("", cfg, None, name)]
    if name == "flat-trot":
        return [("", cfg, walk, name)]
    if name == "energy":
        return [
            (sway, dataclasses.replace(cfg, gait=dataclasses.replace(cfg.gait, sway=sway)), walk,
             f"energy/{sway}")
            for sway in ENERGY_SWAYS
        ]  # fmt: skip
    return []
