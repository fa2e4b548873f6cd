"""A lasting two-leg stand: the plan of the push experiments (Sec. 4.1, Fig. 15-19).

:class:`TwoLegLift` is a :class:`titan_daemon.control.trot.PlanOverride`: from time
``t0`` the legs not in ``support`` (a diagonal pair) rise by ``lift_m`` and stretch
outward by ``gait.stretch_m`` (the model pose of control/attitude.py) along a quintic
smoothstep over ``duration_s``, then stay there. The plan is a two-leg support phase
("walk" mode, the support diagonal set) that never ends, so the attitude feedback acts
as in a trot's two-leg phase. The body stays at the stand pose: its centre of mass stays
on the diagonal, the lifted legs being point-symmetric about the body centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from titan_daemon.config import LEGS
from titan_daemon.control.gait import PAIRS
from titan_daemon.control.plan import Plan
from titan_daemon.control.support import support_line
from titan_daemon.control.swing import smoothstep5, smoothstep5_d
from titan_daemon.control.trot import TrotController

__all__ = ["TwoLegLift"]

_LEFT = ("fl", "rl")


@dataclass(frozen=True)
class TwoLegLift:
    """Stand on ``support`` and lift the other pair from ``t0`` (module doc)."""

    t0: float
    support: tuple[str, str]
    lift_m: float
    duration_s: float

    def __post_init__(self) -> None:
        if tuple(self.support) not in PAIRS:
            raise ValueError(f"support must be one of {PAIRS}, got {self.support!r}")
        if self.duration_s <= 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")

    def plan(self, ctl: TrotController, t: float) -> Plan | None:
        """The two-leg stand at time t; None (the ordinary stand) before t0."""
        if t < self.t0:
            return None
        dur = self.duration_s
        s = (t - self.t0) / dur
        h, hd = smoothstep5(s), smoothstep5_d(s) / dur
        feet = ctl.stand_feet_m
        feet_v = np.zeros((4, 3))
        heights = np.zeros(4)
        stretch = ctl.cfg.gait.stretch_m
        sup = tuple(leg in self.support for leg in LEGS)
        for i, leg in enumerate(LEGS):
            if sup[i]:
                continue
            sy = 1.0 if leg in _LEFT else -1.0
            feet[i, 1] += sy * stretch * h
            feet[i, 2] += self.lift_m * h
            feet_v[i, 1] = sy * stretch * hd
            feet_v[i, 2] = self.lift_m * hd
            heights[i] = feet[i, 2]
        i, j = (LEGS.index(leg) for leg in self.support)
        theta, d = support_line(feet[i, :2], feet[j, :2])
        body = ctl.stand_body_m
        com = body + ctl.stand_offset
        zero = np.zeros(3)
        return Plan(
            t,
            "walk",
            body,
            zero,
            zero,
            com[:2].copy(),
            (theta, d, tuple(self.support)),
            feet,
            feet_v,
            sup,
            tuple(None if sup[k] else 0.5 for k in range(4)),
            heights,
            None,
            com,
            zero,
            zero,
        )
