"""Per-tick cost of TrotController.step (12 joints, no feedback) next to baselines.

    python -m tests.bench.bench_trot [--json] [--cycles N] [--rounds R]

The controller walks the default gait (trot, T = 1 s, 0.2 m/s, 3D sway, CoM planning,
dynamic feed-forward); every call of ``step(None, t)`` at the 500 Hz tick times of N
cycles of the walk is timed on its own (perf_counter_ns), and so is every call of the
baselines at the same instants, interleaved in R rounds so that a load change on the
machine hits all figures alike:

* ``ik``: ``LegKinematics.ik`` alone on that tick's body-frame feet: the one piece of
  work a tick cannot avoid (the controller's other work is what it costs on top);
* ``numpy_noop``: building the five (4, 3) output arrays of a tick from Python floats,
  the floor of any numpy-returning tick;
* ``plan``: the feedforward plan alone (gait state, CoM, table, feet; no IK, no torque).

Reported per figure: median and 99th percentile in microseconds, and step / ik. The
issue's target: step median under 100 us.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from titan_daemon.config import Config
from titan_daemon.control.trot import TrotController

TICK_S = 0.002


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--cycles", type=int, default=4, help="walking cycles timed per round")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    args = ap.parse_args(argv)

    cfg = Config()
    ctl = TrotController(cfg)
    start = ctl.start_walk(0.0)
    T = cfg.gait.cycle_s
    ticks = [start + 0.5 * T + k * TICK_S for k in range(round(args.cycles * T / TICK_S))]
    # the baselines' inputs at the same instants
    feet_b = []
    for t in ticks:
        p = ctl.plan(t)
        feet_b.append(p.feet_m - p.body_m)
    kin = ctl.kin
    vals = [float(x) for x in range(12)]

    def noop(_t: float):
        rows = [vals[0:3], vals[3:6], vals[6:9], vals[9:12]]
        return tuple(np.array(rows) for _ in range(5))

    cases = {
        "step": lambda k: ctl.step(None, ticks[k]),
        "ik": lambda k: kin.ik(feet_b[k]),
        "numpy_noop": lambda k: noop(ticks[k]),
        "plan": lambda k: ctl.plan(ticks[k]),
    }
    samples: dict[str, list[int]] = {name: [] for name in cases}
    for fn in cases.values():  # warm up
        for k in range(50):
            fn(k)
    clock = time.perf_counter_ns
    for _ in range(args.rounds):
        for name, fn in cases.items():
            out = samples[name]
            for k in range(len(ticks)):
                t0 = clock()
                fn(k)
                out.append(clock() - t0)
    figures = {}
    for name, ns in samples.items():
        a = np.asarray(ns) / 1e3
        figures[f"{name}_median_us"] = round(float(np.median(a)), 2)
        figures[f"{name}_p99_us"] = round(float(np.percentile(a, 99)), 2)
    figures["step_over_ik"] = round(figures["step_median_us"] / figures["ik_median_us"], 2)
    figures["calls_per_figure"] = len(ticks) * args.rounds
    figures["target_step_median_us"] = 100.0
    if args.json:
        json.dump({"unit": "us_per_call", "figures": figures}, sys.stdout, indent=2)
        print()
    else:
        what = {
            "step": "TrotController.step, 12 joints, no feedback",
            "ik": "baseline: LegKinematics.ik alone",
            "numpy_noop": "baseline: five (4, 3) arrays from floats",
            "plan": "TrotController.plan alone",
        }
        for name in cases:
            med, p99 = figures[f"{name}_median_us"], figures[f"{name}_p99_us"]
            print(f"{name:12s} median {med:8.2f} us   p99 {p99:8.2f} us   {what[name]}")
        print(
            f"{'step / ik':12s} {figures['step_over_ik']:8.2f} x   (target: step median < 100 us)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
