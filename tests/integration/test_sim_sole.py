"""The soles' restoring moment in two-leg support (paper Sec. 4.1, Fig. 15).

The ankle keeps the sole parallel to the body, so a robot standing on one diagonal
pair, tilted about the support diagonal and released, returns by itself if the tilt
is below about 8 deg (this model: 8.1 deg). Protocol: stand on fl + rr (fr, rl lifted
10 cm), rotate the whole robot rigidly about the line through the two support soles,
put it down on the lowest sole edge at rest, release, and watch the tilt about the
diagonal.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bus.plant import Plant
from titan_daemon.config import Config

KP, KD = 150.0, 2.0


def _tilt_and_release(phi_deg: float, seconds: float = 2.0) -> np.ndarray:
    """Tilt about the fl-rr support diagonal [deg] over time after release."""
    plant = Plant(Config())
    m, d = plant.model, plant.data
    r = plant.cfg.robot
    q = plant.stance_q(r.foot_x_m, r.foot_y_m, r.body_height_m)
    for leg in (1, 2):  # fr and rl become swing legs
        g = plant.legs[leg]
        q[3 * leg : 3 * leg + 3] = g.ik(
            np.array([g.sx * r.foot_x_m, g.sy * r.foot_y_m, -r.body_height_m + 0.10])
        )
    plant.set_drive([KP] * 12, [KD] * 12, [KP * x for x in q])
    plant.step(1000)  # settle in two-leg support
    a = d.site_xpos[m.site("fl_sole").id].copy()
    b = d.site_xpos[m.site("rr_sole").id].copy()
    u = (a - b) / np.linalg.norm(a - b)
    n = np.cross([0.0, 0.0, 1.0], u)
    n /= np.linalg.norm(n)
    plant.tilt_rigidly((a + b) / 2, u, math.radians(phi_deg))
    out = []
    torso = m.body("torso").id
    for _ in range(round(seconds / 0.01)):
        plant.step(10)
        zb = d.xmat[torso].reshape(3, 3)[:, 2]
        out.append(math.degrees(math.atan2(float(zb @ n), float(zb[2]))))
    return np.array(out)


@pytest.mark.parametrize("phi", [4.0, -6.0, 7.0])
def test_small_tilt_in_two_leg_support_recovers_by_itself(phi):
    tilt = _tilt_and_release(phi)
    assert abs(tilt[0]) == pytest.approx(abs(phi), abs=1.0)
    assert abs(tilt[-1]) < 1.0  # back to upright
    assert np.abs(tilt).max() <= abs(phi) + 0.1  # no overshoot beyond the release tilt


@pytest.mark.parametrize("phi", [9.5, -11.0])
def test_large_tilt_in_two_leg_support_falls_onto_a_swing_leg(phi):
    tilt = _tilt_and_release(phi)
    assert abs(tilt[-1]) > 8.0  # it keeps falling until a lifted leg stops it
    assert np.sign(tilt[-1]) == np.sign(tilt[0])
