"""The paper scenarios' feedback comparisons, with their spread over noise seeds.

    python -m tests.bench.bench_paper_scenarios [--seeds 0 1 2] [--only generalized-trot]
        [--set attitude.translation_input=tilt --set attitude.touchdown=plan]

Runs generalized-trot, step, payload and mass-error (none vs bc) and the 8 deg push (none vs
bc; settling time inf when not recovered), each with the sensor-noise seeds given
(``sim.seed``); ``--set`` applies to every run. The spread over seeds tells a robust figure from a
chaotic one: a run that collapses onto its swing legs gives figures that move by degrees
from one seed (or one MuJoCo release) to the next. Such comparisons are reported here, not
asserted in tests; the test suite asserts only properties of runs whose spread is small.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import statistics
import sys
from typing import Any


def _with(cfg: Any, **sections: dict[str, Any]) -> Any:
    return dataclasses.replace(
        cfg,
        **{k: dataclasses.replace(getattr(cfg, k), **v) for k, v in sections.items()},
    )


EXTRA: list[str] = []  # --set overrides for the walks (e.g. the step's options)


def walk(name: str, feedback: str, seed: int) -> dict[str, Any]:
    from titan_daemon.lockstep.scenario import run_scenario, scenario_config

    sets = [f"control.feedback={feedback}", f"sim.seed={seed}", *EXTRA]
    cfg = scenario_config(name, None, sets)
    return run_scenario(cfg, name, None)


def push(feedback: str, seed: int) -> dict[str, Any]:
    from titan_daemon.lockstep.paper_scenarios import PUSH_OBSERVE_S, run_push_one
    from titan_daemon.lockstep.scenario import scenario_config

    sets = [f"control.feedback={feedback}", f"sim.seed={seed}", *EXTRA]
    cfg = scenario_config("push", None, sets)
    out = asyncio.run(run_push_one(cfg, tilt_deg=8.0, observe_s=PUSH_OBSERVE_S))
    out["settling_time_s"] = out["settling_time_s"] if out["recovered"] else float("inf")
    return out


def mass_error(label: str):
    def run(feedback: str, seed: int) -> dict[str, Any]:
        runs = walk("mass-error", feedback, seed)["runs"]
        return next(r for r in runs if r["label"] == label)

    return run


CASES = {
    "generalized-trot": (
        lambda fb, s: walk("generalized-trot", fb, s),
        ("phi1_rms_deg", "phi1_max_deg", "swing_contacts"),
    ),
    "step": (
        lambda fb, s: walk("step", fb, s),
        ("phi1_rms_deg", "phi1_max_deg", "swing_contacts", "swing_strikes"),
    ),
    "payload": (
        lambda fb, s: walk("payload", fb, s),
        ("phi1_max_deg", "swing_contacts", "lateral_drift_m"),
    ),
    "mass-heavy": (mass_error("heavy"), ("phi1_max_deg", "swing_contacts", "swing_strikes")),
    "mass-light": (mass_error("light"), ("phi1_max_deg", "swing_contacts", "swing_strikes")),
    "push-8deg": (
        push,
        ("phi1_peak_deg", "phi1_final_deg", "settling_time_s", "phi1_iae_deg_s"),
    ),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--only", choices=sorted(CASES), action="append")
    ap.add_argument("--json", action="store_true", help="one JSON line per run as well")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for the walks, e.g. attitude.translation_input=com",
    )
    args = ap.parse_args(argv)
    EXTRA[:] = args.set
    import mujoco

    print(f"MuJoCo {mujoco.__version__}; seeds {args.seeds}")
    for name in args.only or CASES:
        run, keys = CASES[name]
        for fb in ("none", "bc"):
            rows = [run(fb, s) for s in args.seeds]
            if args.json:
                for r in rows:
                    print(json.dumps(r))
            figs = []
            for k in keys:
                vals = [float(r[k]) for r in rows]
                spread = max(vals) - min(vals)
                figs.append(f"{k} {statistics.median(vals):7.2f} (spread {spread:5.2f})")
            print(f"{name:17s} {fb:4s}  " + "  ".join(figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
