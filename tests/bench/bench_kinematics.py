"""Per-tick cost of the leg kinematics (and of the gait and swing queries of one tick).

    python -m tests.bench.bench_kinematics [--json] [--repeat N]

Every figure is the median over N timed batches of the time per call, in microseconds,
next to a baseline measured in the same run:

* 4-leg IK (closed form, scalar fast path) vs a numeric IK: scipy.optimize.least_squares
  on our FK for each leg, warm-started at the nominal stance (what one would do without a
  closed form), and vs our own vectorised numpy path called with one pose;
* 4-leg Jacobian (closed form) vs central finite differences of our FK (6 FK calls);
* joint velocity feed-forward (closed-form damped least squares) vs numpy lstsq on the
  closed-form Jacobian.

The controller tick target is < 100 us median for everything; the IK should use a small
part of it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.optimize import least_squares

from tests.bench.timing import per_call_us
from titan_daemon.config import Config
from titan_daemon.control.gait import GaitSchedule
from titan_daemon.control.kinematics import LegKinematics
from titan_daemon.control.swing import SwingProfile


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--repeat", type=int, default=15, help="timed batches per figure")
    args = ap.parse_args(argv)

    cfg = Config()
    kin = LegKinematics.from_config(cfg)
    rng = np.random.default_rng(0)
    q0 = kin.nominal_q()
    feet0 = kin.nominal_feet()
    # a pose the controller would ask for: feet a few cm off the nominal stance
    feet = feet0 + rng.uniform(-0.03, 0.03, size=(4, 3))
    q = kin.ik(feet).q_rad
    v = rng.uniform(-0.2, 0.2, size=(4, 3))
    r = args.repeat

    def numeric_ik():
        out = np.empty((4, 3))
        for i in range(4):

            def residual(qi, i=i):
                qq = q0.copy()
                qq[i] = qi
                return kin.fk(qq)[i] - feet[i]

            out[i] = least_squares(residual, q0[i], xtol=1e-12, ftol=1e-12).x
        return out

    # numeric IK agrees with the closed form (otherwise the comparison is meaningless)
    assert np.allclose(numeric_ik(), q, atol=1e-6)

    def fd_jacobian(h=1e-6):
        jac = np.empty((4, 3, 3))
        for k in range(3):
            dq = np.zeros((4, 3))
            dq[:, k] = h
            jac[:, :, k] = (kin.fk(q + dq) - kin.fk(q - dq)) / (2 * h)
        return jac

    assert np.allclose(fd_jacobian(), kin.jacobian(q), atol=1e-7)

    def lstsq_velocities():
        jac = kin.jacobian(q)
        return np.array([np.linalg.lstsq(jac[i], v[i], rcond=None)[0] for i in range(4)])

    gait = GaitSchedule("generalized", 0.65, 3.0)
    swing = SwingProfile(lift_height_m=0.06, stretch_m=0.03)
    p_lo, p_td = feet0[0] - [0.05, 0, 0], feet0[0] + [0.05, 0, 0]
    batch = feet0 + rng.uniform(-0.03, 0.03, size=(1000, 4, 3))

    rows = [
        ("ik_4legs", per_call_us(lambda: kin.ik(feet), r, 2000), "closed form, scalar path"),
        ("ik_4legs_numeric_baseline", per_call_us(numeric_ik, r, 5), "scipy least_squares"),
        (
            "ik_4legs_numpy_path",
            per_call_us(lambda: kin.ik(feet[None]), r, 1000),
            "our vectorised path, one pose",
        ),
        (
            "ik_per_pose_in_batch_of_1000",
            per_call_us(lambda: kin.ik(batch), r, 10) / 1000,
            "vectorised, per pose",
        ),
        ("fk_4legs", per_call_us(lambda: kin.fk(q), r, 2000), "closed form"),
        ("jacobian_4legs", per_call_us(lambda: kin.jacobian(q), r, 2000), "closed form"),
        (
            "jacobian_4legs_fd_baseline",
            per_call_us(fd_jacobian, r, 500),
            "central differences of FK",
        ),
        (
            "joint_velocities_4legs",
            per_call_us(lambda: kin.joint_velocities(q, v), r, 2000),
            "closed-form damped least squares",
        ),
        (
            "joint_velocities_lstsq_baseline",
            per_call_us(lstsq_velocities, r, 500),
            "numpy lstsq per leg",
        ),
        ("gait_state", per_call_us(lambda: gait.state(4.2), r, 5000), "GaitSchedule.state"),
        (
            "swing_state_one_leg",
            per_call_us(lambda: swing.state(0.4, p_lo, p_td, 1.0), r, 5000),
            "position + velocity",
        ),
    ]
    figures = {name: round(us, 3) for name, us, _ in rows}
    figures["ik_speedup_vs_numeric"] = round(
        figures["ik_4legs_numeric_baseline"] / figures["ik_4legs"], 1
    )
    figures["jacobian_speedup_vs_fd"] = round(
        figures["jacobian_4legs_fd_baseline"] / figures["jacobian_4legs"], 1
    )
    if args.json:
        json.dump({"unit": "us_per_call_median", "figures": figures}, sys.stdout, indent=2)
        print()
    else:
        for name, us, what in rows:
            print(f"{name:34s} {us:10.2f} us   {what}")
        print(f"{'ik speed-up vs numeric':34s} {figures['ik_speedup_vs_numeric']:10.1f} x")
        print(f"{'jacobian speed-up vs fd':34s} {figures['jacobian_speedup_vs_fd']:10.1f} x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
