"""Speed of ``titan-daemon scenario flat-trot`` (target: 10x real time) next to
the simulator's own speed, measured in the same run.

    python -m tests.bench.bench_scenario [--walk 5] [--rounds 3] [--json]

Per round, interleaved so that a load change on this shared machine hits all figures:

* ``scenario``: :func:`titan_daemon.lockstep.walks.run_walk` of flat-trot at the defaults
  (stand-up, ``--walk`` seconds of walking, the stop): the whole path, controller ->
  drivers -> virtual CAN -> emulated joints -> MuJoCo -> sensors -> drivers, with the
  metrics from the plant's truth; real-time factor = sim time / wall time of the loop;
* baselines from ``titan-sim bench`` (:func:`sim_bus.bench.run_bench`, standing):
  ``simulator`` (the plant and its emulated nodes alone, the floor of any closed loop)
  and ``trivial closed loop`` (a constant command over bare python-can, no drivers, no
  controller).

One more run of the scenario with timers around its parts gives the split of a 2 ms tick
(the timers add a few microseconds each).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
from collections import defaultdict
from typing import Any


def scenario_rtf(cfg: Any, walk_s: float) -> dict[str, float]:
    from titan_daemon.lockstep import walks

    t0 = time.perf_counter()
    r = asyncio.run(walks.run_walk(cfg, walk_s=walk_s, name="flat-trot"))
    wall = time.perf_counter() - t0
    return {"rtf": r["sim_time_s"] / wall, "sim_time_s": r["sim_time_s"], "wall_s": wall}


def tick_split(cfg: Any, walk_s: float) -> dict[str, float]:
    """Microseconds per tick in each part of the scenario loop (one instrumented run)."""
    from sim_bus.robot import SimRobot
    from titan_daemon.control.trot import TrotController
    from titan_daemon.lockstep import metrics, rig, sequencer, walks

    acc: dict[str, float] = defaultdict(float)
    parts = [
        (TrotController, "step", "controller step"),
        (SimRobot, "respond", "simulator: joints answer"),
        (SimRobot, "advance", "simulator: physics + sensors"),
        (rig.LockstepRig, "tick", "lockstep tick (all CAN work)"),
        (SimRobot, "truth", "plant truth (metrics)"),
        (metrics.Metrics, "update", "metrics"),
        (sequencer.LockstepDaemon, "tick", "daemon tick (ControlCore + CAN)"),
    ]
    saved = []
    for cls, name, label in parts:
        f = getattr(cls, name)
        saved.append((cls, name, f))
        if asyncio.iscoroutinefunction(f):

            async def timed(*a: Any, _f: Any = f, _k: str = label, **k: Any) -> Any:
                t = time.perf_counter()
                out = await _f(*a, **k)
                acc[_k] += time.perf_counter() - t
                return out
        else:

            def timed(*a: Any, _f: Any = f, _k: str = label, **k: Any) -> Any:  # type: ignore[misc]
                t = time.perf_counter()
                out = _f(*a, **k)
                acc[_k] += time.perf_counter() - t
                return out

        setattr(cls, name, timed)
    try:
        t0 = time.perf_counter()
        r = asyncio.run(walks.run_walk(cfg, walk_s=walk_s, name="flat-trot"))
        wall = time.perf_counter() - t0
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)
    ticks = r["sim_time_s"] * cfg.control.rate_hz
    us = {k: v / ticks * 1e6 for k, v in acc.items()}
    tick, answer, physics = (
        us["lockstep tick (all CAN work)"],
        us["simulator: joints answer"],
        us["simulator: physics + sensors"],
    )
    # the daemon tick contains the lockstep tick and the controller step (nested timers)
    daemon, step = us["daemon tick (ControlCore + CAN)"], us["controller step"]
    out = {"daemon tick": daemon}
    out["  lockstep tick (all CAN work)"] = tick
    out["    simulator: joints answer"] = answer
    out["    simulator: physics + sensors"] = physics
    out["    drivers + virtual CAN"] = tick - answer - physics
    out["  controller step"] = step
    out["  ControlCore (checks, estimate, targets)"] = daemon - tick - step
    out["plant truth (metrics)"] = us["plant truth (metrics)"]
    out["metrics"] = us["metrics"]
    total = wall / ticks * 1e6
    out["rest (loop, sequencing)"] = total - daemon - out["plant truth (metrics)"] - out["metrics"]
    out["total per tick"] = total
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--walk", type=float, default=5.0, help="walking time per run [sim s]")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    from sim_bus.bench import run_bench
    from titan_daemon.config import Config

    cfg = Config()
    runs: dict[str, list[float]] = defaultdict(list)
    for k in range(args.rounds):
        s = scenario_rtf(cfg, args.walk)
        b = run_bench(cfg, seconds=2.0)
        runs["scenario flat-trot"].append(s["rtf"])
        runs["simulator alone"].append(b["rtf_simulator"])
        runs["trivial closed loop"].append(b["rtf_closed_loop"])
        if not args.json:
            print(
                f"round {k + 1}/{args.rounds}: scenario {s['rtf']:.2f} "
                f"({s['sim_time_s']:.1f} s in {s['wall_s']:.2f} s), simulator alone "
                f"{b['rtf_simulator']:.1f}, trivial closed loop {b['rtf_closed_loop']:.1f}",
                flush=True,
            )
    split = tick_split(cfg, args.walk)
    out = {
        "realtime_factor_median": {k: statistics.median(v) for k, v in runs.items()},
        "realtime_factor_rounds": dict(runs),
        "target": 10.0,
        "per_tick_us": split,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"real-time factor, median of {args.rounds} rounds (target: scenario >= 10):")
    for k, v in out["realtime_factor_median"].items():
        print(f"  {k:22s} {v:6.2f}")
    print("per 2 ms tick of the scenario [us] (one instrumented run):")
    for k, v in split.items():
        print(f"  {k:34s} {v:6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
