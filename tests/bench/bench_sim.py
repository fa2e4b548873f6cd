"""Benchmark of the lockstep simulator (same as ``titan-sim bench``).

    python -m tests.bench.bench_sim [--json] [--seconds S] [--control-hz HZ]

Lockstep plant + emulated nodes + python-can virtual bus with a trivial stand
controller; prints the real-time factor and the cost per control period (physics,
nodes, bus, controller side) next to the bare mj_step rate of the same model measured
in the same run. Target: real-time factor >= 20 at 500 Hz control, 1 kHz physics.
"""

from __future__ import annotations

import sys

from sim_bus.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
