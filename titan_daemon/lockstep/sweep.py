"""``titan-daemon scenario sweep``: a robustness map of the walk beyond the paper's settings.

Every combination of speed, duty factor, cycle and step height (0: flat ground) is walked
once per feedback setting, in lockstep sim time, in parallel processes (one per core by
default). A point *walks* when the daemon accepted the gait (the plan-time torque check),
the robot did not fall, no swing sole touched the ground, no joint sat at its peak torque
in more than ``MAX_SATURATION`` of the ticks and the daemon raised no fault. The result is
a table (one row per point) and, with ``--png``, a map: one panel per duty factor and step
height, speed across, cycle up, each cell split into one stripe per feedback setting.

Each walk lasts ``max(2 cycles, MIN_WALK_S)`` after the stand-up; on a step the near edge
is under the right feet as in the ``step`` scenario (``sim.step_*``).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import json
import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "DEFAULT_GRID",
    "MAX_SATURATION",
    "SweepPoint",
    "classify",
    "dump",
    "points",
    "run_point",
    "sweep",
    "table",
    "write_map",
]

MAX_SATURATION = 0.05
MIN_WALK_S = 4.0
DEFAULT_GRID = {
    "speed_mps": (0.05, 0.1, 0.2, 0.3, 0.4),
    "duty_factor": (0.5, 0.65, 0.75),
    "cycle_s": (0.6, 1.0, 2.0, 3.0),
    "step_height_m": (0.0, 0.04),
}
FEEDBACKS = ("none", "bc")


@dataclass(frozen=True)
class SweepPoint:
    speed_mps: float
    duty_factor: float
    cycle_s: float
    step_height_m: float
    feedback: str

    def overrides(self) -> list[str]:
        """The point as ``--set`` overrides on top of the sweep's base config."""
        out = [
            f"gait.speed_mps={self.speed_mps}",
            f"gait.duty_factor={self.duty_factor}",
            f"gait.cycle_s={self.cycle_s}",
            f"control.feedback={self.feedback}",
            "gait.lift_height_m=0.08",
        ]
        if self.step_height_m > 0:
            out += ["sim.terrain=step", f"sim.step_height_m={self.step_height_m}"]
        return out


def points(grid: dict[str, Sequence[float]], feedbacks: Sequence[str]) -> list[SweepPoint]:
    keys = ("speed_mps", "duty_factor", "cycle_s", "step_height_m")
    return [
        SweepPoint(*values, feedback=fb)
        for values in itertools.product(*(grid[k] for k in keys))
        for fb in feedbacks
    ]


def classify(result: dict[str, Any]) -> str:
    """``walks``, ``refused`` (the torque check), or what failed first: ``fell``,
    ``swing_contact``, ``saturated``, ``fault``."""
    if result.get("refused"):
        return "refused"
    if result["fell"]:
        return "fell"
    if result["faults"]:
        return "fault"
    if result["swing_contacts"]:
        return "swing_contact"
    if result["saturation_fraction"] > MAX_SATURATION:
        return "saturated"
    return "walks"


def run_point(
    point: SweepPoint, config: str | None = None, base: Sequence[str] = ()
) -> dict[str, Any]:
    """Walk one point (in a worker process): the config file ``config`` with the ``--set``
    overrides ``base``, then the point's; its figures, ``outcome`` and the point."""
    import asyncio

    from titan_daemon.config import load_config
    from titan_daemon.lockstep.walks import GaitRefused, run_walk

    cfg = load_config(config, [*base, *point.overrides()])
    walk_s = max(2.0 * point.cycle_s, MIN_WALK_S)
    try:
        r = asyncio.run(run_walk(cfg, walk_s=walk_s, name="sweep"))
    except GaitRefused as e:
        r = {"refused": str(e)}
    r["point"] = point.__dict__
    r["outcome"] = classify(r)
    return r


def sweep(
    grid: dict[str, Sequence[float]] = DEFAULT_GRID,
    feedbacks: Sequence[str] = FEEDBACKS,
    *,
    workers: int | None = None,
    config: str | None = None,
    base: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """Run every point (``workers`` processes, default one per core) on the config
    ``config`` + ``base`` overrides; results in grid order."""
    todo = points(grid, feedbacks)
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return [run_point(p, config, base) for p in todo]
    # fresh interpreters: no MuJoCo or asyncio state inherited from this process
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        return list(
            pool.map(run_point, todo, itertools.repeat(config), itertools.repeat(tuple(base)))
        )


def table(results: Sequence[dict[str, Any]]) -> str:
    head = (
        f"{'speed':>6} {'duty':>5} {'cycle':>5} {'step':>5} {'feedback':>8}  {'outcome':13} "
        f"{'phi1 max':>8} {'contacts':>8} {'strikes':>7} {'satur.':>6}"
    )
    lines = [head]
    for r in results:
        p = r["point"]
        figs = ""
        if r["outcome"] != "refused":
            sat = r["saturation_fraction"]
            figs = (
                f"{r['phi1_max_deg']:8.2f} {r['swing_contacts']:8d} "
                f"{r.get('swing_strikes', 0):7d} {sat:6.3f}"
            )
        lines.append(
            f"{p['speed_mps']:6.2f} {p['duty_factor']:5.2f} {p['cycle_s']:5.1f} "
            f"{p['step_height_m']:5.2f} {p['feedback']:>8}  {r['outcome']:13} {figs}"
        )
    counts: dict[str, int] = {}
    for r in results:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    lines.append("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return "\n".join(lines)


_COLOURS = {
    "walks": "#3a9d4f",
    "refused": "#b0b0b0",
    "saturated": "#e0a030",
    "swing_contact": "#e06030",
    "fault": "#a040a0",
    "fell": "#c02020",
}


def write_map(results: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """The PNG map (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    pts = [r["point"] for r in results]
    speeds = sorted({p["speed_mps"] for p in pts})
    duties = sorted({p["duty_factor"] for p in pts})
    cycles = sorted({p["cycle_s"] for p in pts})
    heights = sorted({p["step_height_m"] for p in pts})
    fbs = list(dict.fromkeys(p["feedback"] for p in pts))
    fig, axes = plt.subplots(
        len(heights),
        len(duties),
        figsize=(max(3.2 * len(duties), 9.0), 2.8 * len(heights) + 0.8),
        squeeze=False,
    )
    for r in results:
        p = r["point"]
        ax = axes[heights.index(p["step_height_m"])][duties.index(p["duty_factor"])]
        i, j, k = speeds.index(p["speed_mps"]), cycles.index(p["cycle_s"]), fbs.index(p["feedback"])
        w = 1.0 / len(fbs)
        ax.add_patch(Rectangle((i + k * w, j), w, 1.0, color=_COLOURS[r["outcome"]], lw=0))
        if k:
            ax.plot([i + k * w] * 2, [j, j + 1], color="white", lw=0.6)
    for (hi, h), (di, d) in itertools.product(enumerate(heights), enumerate(duties)):
        ax = axes[hi][di]
        ax.set_xlim(0, len(speeds))
        ax.set_ylim(0, len(cycles))
        ax.set_xticks([x + 0.5 for x in range(len(speeds))], [f"{s:g}" for s in speeds])
        ax.set_yticks([y + 0.5 for y in range(len(cycles))], [f"{c:g}" for c in cycles])
        ax.set_title(f"duty {d:g}, step {100 * h:g} cm", fontsize=9)
        ax.set_xlabel("speed [m/s]", fontsize=8)
        ax.set_ylabel("cycle [s]", fontsize=8)
        for x in range(1, len(speeds)):
            ax.axvline(x, color="white", lw=1.5)
        for y in range(1, len(cycles)):
            ax.axhline(y, color="white", lw=1.5)
    handles = [Patch(color=c, label=o) for o, c in _COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8)
    fig.suptitle(
        "TITAN-VIII walk map: each cell split " + " | ".join(fbs) + " (feedback)", fontsize=10
    )
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def dump(results: Sequence[dict[str, Any]], path: str | Path) -> None:
    """One JSON line per point."""
    Path(path).write_text("\n".join(json.dumps(r) for r in results) + "\n")
