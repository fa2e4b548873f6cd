"""Per-tick cost of the attitude feedback (Sec. 3) in the trot controller.

    python -m tests.bench.bench_attitude [--json] [--repeat N]

Every figure is the median over N timed batches of the time per call, in microseconds,
next to a baseline measured in the same run:

* ``AttitudeFeedback.correct`` with feedback bc (body translation + vertical swing) in
  two-leg support with a valid tilted attitude and both swing soles above the 5 cm gate
  (every branch active) vs the controller's ``NoFeedback.correct``;
* one full ``TrotController.step`` (plan + feedback + IK + feed-forward torques) with bc
  vs without feedback, over consecutive 2 ms ticks of a generalized trot (the feedback's
  integrator advances as in the loop).

Target: ``correct`` with bc, median under 150 us per tick. The swing lift is raised to
8 cm here (gait.lift_height_m) so that the swing-leg part is not gated off.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace

import numpy as np

from tests.bench.timing import per_call_us
from titan_daemon.config import load_config
from titan_daemon.control.attitude import make_feedback
from titan_daemon.control.plan import NoFeedback, RobotState
from titan_daemon.control.trot import TrotController

TARGET_US = 150.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--repeat", type=int, default=15, help="timed batches per figure")
    args = ap.parse_args(argv)

    cfg = load_config(None, ["gait.lift_height_m=0.08", "gait.duty_factor=0.65"])
    dt = 1.0 / cfg.control.rate_hz
    q = np.zeros((4, 3))
    tilt = math.radians(2.0)
    state = RobotState(
        q,
        q,
        roll_rad=-0.5 * tilt,
        pitch_rad=0.87 * tilt,
        roll_rate_radps=0.01,
        pitch_rate_radps=0.02,
    )

    # a plan in two-leg support with both swing soles above the gate
    probe = TrotController(cfg)
    t0 = probe.start_walk(0.0)
    plan = None
    for k in range(int(3 * cfg.gait.cycle_s / dt)):
        p = probe.plan(t0 + k * dt)
        if (
            p.mode == "walk"
            and p.support_diagonal is not None
            and sum(p.support) == 2
            and min(p.swing_height_m[i] for i in range(4) if not p.support[i]) > 0.07
        ):
            plan = p
            break
    if plan is None:
        print(
            "bench_attitude: no two-leg support plan with the soles above the gate", file=sys.stderr
        )
        return 1

    fb = make_feedback(cfg, "bc")
    fb.correct(state, plan)
    assert fb.diagnostics()["b_active"] and fb.diagnostics()["c_active"]
    clock = {"t": plan.t}

    def correct_bc():
        clock["t"] += dt  # the integrator advances one tick per call
        fb.correct(state, replace(plan, t=clock["t"]))

    none = NoFeedback()

    def correct_none():  # same call shape, incl. building the tick's plan
        none.correct(state, replace(plan, t=plan.t))

    ctl_bc = TrotController(cfg, feedback=make_feedback(cfg, "bc"))
    ctl_none = TrotController(cfg)
    start = ctl_bc.start_walk(0.0)
    ctl_none.start_walk(0.0)
    ticks = {"bc": start, "none": start}

    def step(ctl, key):
        def run():
            ticks[key] += dt
            ctl.step(state, ticks[key])

        return run

    r = args.repeat
    rows = [
        (
            "correct_bc",
            per_call_us(correct_bc, r, 2000),
            "AttitudeFeedback.correct, bc, all active",
        ),
        ("correct_none_baseline", per_call_us(correct_none, r, 2000), "NoFeedback.correct"),
        ("step_bc", per_call_us(step(ctl_bc, "bc"), r, 500), "TrotController.step with bc"),
        (
            "step_none_baseline",
            per_call_us(step(ctl_none, "none"), r, 500),
            "step without feedback",
        ),
    ]
    figures = {name: round(us, 2) for name, us, _ in rows}
    figures["step_overhead_bc_us"] = round(figures["step_bc"] - figures["step_none_baseline"], 2)
    figures["correct_bc_target_us"] = TARGET_US
    figures["correct_bc_within_target"] = figures["correct_bc"] < TARGET_US
    if args.json:
        print(json.dumps(figures))
    else:
        for name, us, what in rows:
            print(f"{name:<24}{us:10.2f} us   {what}")
        print(f"{'step overhead of bc':<24}{figures['step_overhead_bc_us']:10.2f} us")
        print(
            f"target: correct_bc median < {TARGET_US:g} us: "
            f"{'met' if figures['correct_bc_within_target'] else 'NOT met'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
