"""The centre of mass measured from the joint torques in a stand (control.mass:
support_loads, CoMEstimator), against a stand whose sole forces are chosen by hand."""

from __future__ import annotations

import numpy as np
import pytest

from titan_daemon.config import load_config
from titan_daemon.control.kinematics import LegKinematics
from titan_daemon.control.mass import CoMEstimator, MassModel, support_loads

CFG = load_config(None)
KIN = LegKinematics.from_config(CFG)
MASS = MassModel(CFG.robot)


def _stand(com_xy, weight_n):
    """Joint angles, torques and soles of the nominal stand carrying weight_n with its
    centre of pressure at com_xy: the four loads by least squares on the lever rule."""
    q = KIN.nominal_q()
    feet = KIN.fk(q)
    A = np.vstack([np.ones(4), feet[:, 0], feet[:, 1]])
    loads = np.linalg.lstsq(A, weight_n * np.array([1.0, com_xy[0], com_xy[1]]), rcond=None)[0]
    f = np.zeros((4, 3))
    f[:, 2] = -loads  # the soles push down
    tau = KIN.joint_torques(q, f) + MASS.gravity_torques(q)
    return q, tau, feet, loads


def test_support_loads_invert_the_statics():
    q, tau, _, loads = _stand((0.01, -0.02), 200.0)
    np.testing.assert_allclose(support_loads(KIN, MASS, q, tau), loads, atol=1e-9)


@pytest.mark.parametrize("com", [(0.0, 0.0), (0.0, 0.014), (-0.02, 0.01)])
def test_the_estimate_is_the_centre_of_pressure_minus_the_models(com):
    q, tau, feet, _ = _stand(com, 206.0)
    est = CoMEstimator(model_com_xy_m=(0.0, 0.005), min_samples=3)
    for _ in range(2):
        est.update(feet, support_loads(KIN, MASS, q, tau))
    assert est.bias_m() == (0.0, 0.0) and est.weight_n() is None  # too few samples
    est.update(feet, support_loads(KIN, MASS, q, tau))
    assert est.bias_m() == pytest.approx((com[0], com[1] - 0.005), abs=1e-9)
    assert est.weight_n() == pytest.approx(206.0)


def test_a_stand_with_a_lifted_sole_or_a_huge_offset_is_not_trusted():
    _, _, feet, _ = _stand((0.0, 0.0), 190.0)
    est = CoMEstimator(min_samples=1, max_bias_m=0.03)
    est.update(feet, np.array([100.0, 100.0, -10.0, 0.0]))  # a sole pulls: skipped
    assert est.n == 0
    q, tau, feet, _ = _stand((0.0, 0.08), 190.0)
    est.update(feet, support_loads(KIN, MASS, q, tau))
    assert np.hypot(*est.bias_m()) == pytest.approx(0.03)  # clamped to max_bias_m
