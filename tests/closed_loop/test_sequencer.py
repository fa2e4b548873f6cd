"""The lockstep scenarios drive the daemon's ControlCore: a fault in a lockstep run takes
the robot to damping through the daemon's own safety checks, as in ``run --sim``."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from titan_daemon.config import load_config
from titan_daemon.lockstep.rig import LockstepRig
from titan_daemon.lockstep.sequencer import LockstepDaemon
from titan_daemon.runtime.statemachine import State

pytestmark = [pytest.mark.slow]


async def _stand_then_fault(target: str, **fault) -> LockstepDaemon:
    cfg = load_config(None)
    async with LockstepRig(cfg) as rig:
        d = LockstepDaemon(cfg, rig)
        t_fault = None
        while rig.now() < 6.0:
            t = rig.now()
            if State.STANDING_UP not in d.t_state:
                d.stand_when_ready(t)
            elif d.state is State.STANDING and t_fault is None:
                t_fault = t + 0.2
            if t_fault is not None and t >= t_fault and not rig.sim.fault(target).silent:
                rig.sim.set_fault(target, **fault)
            await d.tick()
            if d.state is State.DAMPING and t > d.t_state[State.DAMPING] + 0.1:
                break
        d.damping_targets = d.core.targets.copy()
        return d


@pytest.mark.timeout(60)
def test_a_silent_joint_in_a_lockstep_stand_damps_as_the_daemon_does():
    d = asyncio.run(_stand_then_fault("fl_knee", silent=True))
    states = [tr.target for tr in d.core.sm.transitions]
    assert states[:3] == [State.ENABLING, State.STANDING_UP, State.STANDING]
    assert d.state is State.DAMPING
    assert any("fl_knee" in f and "no reply" in f for f in d.faults), d.faults
    # the damping command: kp = 0, kd = control.damping_kd for every joint
    np.testing.assert_array_equal(d.damping_targets, d.core.damping)


@pytest.mark.timeout(60)
def test_a_stale_attitude_sensor_in_a_lockstep_stand_damps():
    d = asyncio.run(_stand_then_fault("attitude", silent=True))
    assert d.state is State.DAMPING
    assert any("stale" in f for f in d.faults), d.faults
