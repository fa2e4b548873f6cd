"""Plan-time feasibility of a walk (runtime.planning.check_gait): the feedforward torque of
every joint against its actuator's peak and continuous torque, as the daemon's ``gait``
command and the scenarios apply it."""

from __future__ import annotations

import re

import pytest

from titan_daemon.config import load_config
from titan_daemon.runtime.core import ControlCore
from titan_daemon.runtime.planning import check_gait, gait_params

GENERALIZED = {"speed_mps": 0.07, "duty_factor": 0.65, "cycle_s": 3.0, "feedback": "none"}


def _params(cfg, **kw):
    return {**gait_params(cfg), **kw}


def test_the_default_trot_and_the_two_leg_window_generalized_trot_are_feasible():
    cfg = load_config(None)
    assert check_gait(cfg, _params(cfg)) is None
    assert check_gait(cfg, dict(GENERALIZED)) is None


def test_the_half_cycle_sway_generalized_trot_is_refused_naming_joint_torque_and_limit():
    cfg = load_config(None, ["gait.sway_window=half"])
    why = check_gait(cfg, dict(GENERALIZED))
    assert why is not None
    m = re.search(r"(\w+_knee) needs ([0-9.]+) N m of feedforward torque.*peak torque 18 N m", why)
    assert m, why
    assert 19.0 < float(m.group(2)) < 23.0


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        (["actuator.peak_torque_nm=10", "actuator.continuous_torque_nm=9"], r"peak torque 10 N m"),
        (["actuator.continuous_torque_nm=5"], r"N m rms .* continuous torque 5 N m"),
    ],
)
def test_weaker_actuators_refuse_the_default_trot(overrides, pattern):
    cfg = load_config(None, overrides)
    why = check_gait(cfg, _params(cfg))
    assert why is not None and re.search(pattern, why), why


def test_one_weak_joint_is_named():
    cfg = load_config(
        None,
        [
            "joints[5].ranges.peak_torque_nm=8",
            "joints[5].ranges.continuous_torque_nm=8",
        ],
    )
    weak = cfg.joints[5].name
    why = check_gait(cfg, _params(cfg))
    assert why is not None and weak in why, why


def test_the_gait_command_refuses_an_infeasible_walk():
    core = ControlCore(load_config(None, ["gait.sway_window=half"]))
    reply = core.handle_command(0.0, "gait", dict(GENERALIZED))
    assert reply["ok"] is False and "feedforward torque" in reply["error"]
    ok = ControlCore(load_config(None)).handle_command(0.0, "gait", dict(GENERALIZED))
    assert ok["ok"] is True, ok


def test_peak_torque_must_fit_the_protocols_torque_range():
    from titan_daemon.config import ConfigError

    with pytest.raises(ConfigError, match="peak_torque_nm"):
        load_config(None, ["actuator.peak_torque_nm=20"])
    with pytest.raises(ConfigError, match="continuous_torque_nm"):
        load_config(None, ["actuator.continuous_torque_nm=19"])
