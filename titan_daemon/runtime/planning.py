"""Planning a walk off the control loop and checking that it can be walked: joint limits
and the actuators' peak and continuous torque (pure; the service runs it in a worker
thread, the daemon's ``gait`` command and the scenarios refuse what it refuses)."""

from __future__ import annotations

from typing import Any

import numpy as np

from titan_daemon.config import JOINTS_PER_LEG, LEGS, Config
from titan_daemon.control.attitude import make_feedback
from titan_daemon.control.trot import TrotController


def plan_walk(
    ctl: TrotController, params: dict[str, Any], t_start: float
) -> tuple[TrotController, dict[str, Any], float]:
    """Plan a walk starting at ``t_start`` on ``ctl`` (a copy of the standing controller:
    pure, so it may run in a worker thread; ~15 ms). Returns (ctl, params, first support
    phase start). Raises ValueError for parameters that cannot be walked."""
    ctl.feedback = make_feedback(ctl.cfg, params["feedback"])
    start = ctl.start_walk(
        t_start,
        speed_mps=params["speed_mps"],
        duty_factor=params["duty_factor"],
        cycle_s=params["cycle_s"],
    )
    return ctl, params, start


def check_gait(
    cfg: Config, params: dict[str, Any], samples: int = 200, *, torque: bool | None = None
) -> str | None:
    """Why ``params`` cannot be walked, or None: a walk is planned on a scratch controller;
    its feedforward over the pre-sway and the first two cycles must be reachable within the
    joint limits, and over the two cycles within the actuators' torque (peak:
    ``gait.max_torque_fraction`` of ``actuator.peak_torque_nm``; rms over the second
    cycle: ``actuator.continuous_torque_nm``). The pre-sway is not held to the torque
    limits: it is the controller's start, not the gait, and at the default trot it briefly
    needs about 5 % more than the peak torque (the scenarios report the saturation it
    causes). The worst joint is named. ``torque``: check the torque (default: unless
    ``gait.torque_check`` is ``report``). Pure and slow (~40 ms; the first feedback design
    ~1.5 s): run it off the loop."""
    try:
        ctl, _, start = plan_walk(TrotController(cfg), dict(params), 0.0)
        T = params["cycle_s"]
        horizon = start + 2.0 * T
        taus, times = [], []
        for k in range(samples):
            t = horizon * (k + 0.5) / samples
            targets, _, faults = ctl.step(None, t)
            if faults:
                return f"gait {params} cannot be walked: {faults[0]}"
            taus.append(targets.tau_ff_nm)
            times.append(t)
    except (ValueError, ArithmeticError) as e:
        return f"gait {params} cannot be walked: {e}"
    if torque is None:
        torque = cfg.gait.torque_check == "refuse"
    if not torque:
        return None
    tau = np.abs(np.asarray(taus))  # (samples, 4, 3)
    times_a = np.asarray(times)
    walk = tau[times_a >= start]
    rms = np.sqrt(np.mean(tau[times_a >= start + T] ** 2, axis=0))
    frac = cfg.gait.max_torque_fraction
    worst: tuple[float, str] | None = None
    for j in cfg.joints:
        leg, _, name = j.name.partition("_")
        i, k = LEGS.index(leg), JOINTS_PER_LEG.index(name)
        r = cfg.joint_ranges(j)
        peak = float(np.max(walk[:, i, k]))
        for ratio, why in (
            (
                peak / (frac * r.peak_torque_nm),
                f"{j.name} needs {peak:.1f} N m of feedforward torque, more than {frac:g} x "
                f"its peak torque {r.peak_torque_nm:g} N m (actuator.peak_torque_nm, "
                f"gait.max_torque_fraction)",
            ),
            (
                float(rms[i, k]) / r.continuous_torque_nm,
                f"{j.name} needs {rms[i, k]:.1f} N m rms of feedforward torque over a cycle, "
                f"more than its continuous torque {r.continuous_torque_nm:g} N m "
                f"(actuator.continuous_torque_nm)",
            ),
        ):
            if ratio > 1.0 and (worst is None or ratio > worst[0]):
                worst = (ratio, why)
    if worst is not None:
        return f"gait {params} cannot be walked: {worst[1]}"
    return None
