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
        yaw_rate_radps=params.get("yaw_rate_radps", 0.0),
    )
    return ctl, params, start


def plan_speed(
    ctl: TrotController, params: dict[str, Any], speed_mps: float
) -> tuple[Any, str | None]:
    """The straight walk of the walking controller ``ctl`` at a new speed (a velocity
    command) with ``params``, the walk's gait: (the plan for
    :meth:`TrotController.add_steady`, None) or (None, why that speed cannot be walked:
    :func:`check_gait`'s refusal). Pure and slow (~0.15 s): the service runs it off the
    loop."""
    why = check_gait(ctl.cfg, {**params, "speed_mps": float(speed_mps)})
    if why is not None:
        return None, why
    return ctl.build_steady(speed_mps), None


def gait_params(cfg: Config) -> dict[str, Any]:
    """The gait parameters of the config, as ``gait`` commands and :func:`plan_walk`
    take them."""
    g = cfg.gait
    return {
        "speed_mps": g.speed_mps,
        "duty_factor": g.duty_factor,
        "cycle_s": g.cycle_s,
        "feedback": cfg.control.feedback,
    }


def check_gait(cfg: Config, params: dict[str, Any], samples: int = 200) -> str | None:
    """Why ``params`` cannot be walked, or None (:func:`gait_verdict`'s refusal)."""
    return gait_verdict(cfg, params, samples)[0]


def gait_verdict(
    cfg: Config, params: dict[str, Any], samples: int = 200
) -> tuple[str | None, str | None]:
    """(why ``params`` cannot be walked or None, why the actuators cannot carry it or None).

    A walk is planned on a scratch controller; its feedforward over the pre-sway and the
    first two cycles must be reachable within the joint limits, and over the two cycles
    within the actuators' torque (peak: ``gait.max_torque_fraction`` of
    ``actuator.peak_torque_nm``; rms over the second cycle:
    ``actuator.continuous_torque_nm``), naming the worst joint. A torque excess refuses the
    walk unless ``gait.torque_check`` is ``report``; it is the second element either way.
    The pre-sway is not held to the torque limits: it is the controller's start, not the
    gait, and at the default trot it briefly needs about 5 % more than the peak torque (the
    scenarios report the saturation it causes). Pure and slow (~40 ms; the first feedback
    design ~1.5 s): run it off the loop."""
    try:
        ctl, _, start = plan_walk(TrotController(cfg), dict(params), 0.0)
        T = params["cycle_s"]
        horizon = start + 2.0 * T
        taus, times = [], []
        for k in range(samples):
            t = horizon * (k + 0.5) / samples
            targets, _, faults = ctl.step(None, t)
            if faults:
                return f"gait {params} cannot be walked: {faults[0]}", None
            taus.append(targets.tau_ff_nm)
            times.append(t)
    except (ValueError, ArithmeticError) as e:
        return f"gait {params} cannot be walked: {e}", None
    excess = _torque_excess(cfg, np.abs(np.asarray(taus)), np.asarray(times), start, T)
    if excess is None:
        return None, None
    excess = f"gait {params} cannot be walked: {excess}"
    return (excess if cfg.gait.torque_check == "refuse" else None), excess


def _torque_excess(
    cfg: Config, tau: np.ndarray, times: np.ndarray, start: float, T: float
) -> str | None:
    """The worst joint's torque beyond its actuator, from |feedforward| samples
    ``tau`` (samples, 4, 3) at ``times``; None when every joint is within."""
    walk = tau[times >= start]
    rms = np.sqrt(np.mean(tau[times >= start + T] ** 2, axis=0))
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
    return None if worst is None else worst[1]
