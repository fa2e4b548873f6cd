"""``titan-daemon scenario NAME``: closed-loop runs in lockstep sim time (the registry and
the command).

Every scenario drives the daemon's own per-tick logic (ControlCore: the state machine,
the controller, the safety checks) on the lockstep rig (:mod:`titan_daemon.lockstep.rig`,
:mod:`titan_daemon.lockstep.sequencer`) through the whole CAN path against the MuJoCo
plant. The walks are :mod:`titan_daemon.lockstep.walks`, the paper's experiments
:mod:`titan_daemon.lockstep.paper_scenarios`, the figures (the JSON keys)
:mod:`titan_daemon.lockstep.metrics`, ``--mcap`` :mod:`titan_daemon.lockstep.record`.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from titan_daemon.config import Config, load_config
from titan_daemon.lockstep import paper_scenarios, velocity_walks, walks
from titan_daemon.lockstep.record import ScenarioRecorder, run_paths
from titan_daemon.lockstep.walks import GaitRefused, ObserverFor, run_walk, scenario_runs

__all__ = [
    "SCENARIOS",
    "record_scenario",
    "recording_labels",
    "register",
    "run_scenario",
    "scenario_config",
]

SCENARIOS = (
    "stand",
    "flat-trot",
    "energy",
    "generalized-trot",
    "step",
    "push",
    "payload",
    "mass-error",
    "walk-push",
    *velocity_walks.SCENARIOS,
)
COMMANDS = (*SCENARIOS, "sweep")  # sweep: many scenarios, titan_daemon.lockstep.sweep


def scenario_config(
    name: str, path: str | Path | None = None, overrides: Sequence[str] = ()
) -> Config:
    """The config scenario ``name`` runs with: the file at ``path`` (None: the built-in
    defaults), then the scenario's own settings (``paper_scenarios.SETTINGS``: the
    paper's gait of that experiment; ``walks.SETTINGS``), then ``overrides``
    (``--set``), which always win.
    :func:`run_scenario` runs the config it is given as it is."""
    settings = {**walks.SETTINGS, **paper_scenarios.SETTINGS, **velocity_walks.SETTINGS}.get(
        name, {}
    )
    return load_config(path, [*paper_scenarios.settings_overrides(settings), *overrides])


def recording_labels(name: str) -> list[str] | None:
    """The run labels of scenario ``name`` as :func:`run_scenario` hands them to
    ``observer_for`` ("" for one run); None for a scenario that cannot be recorded."""
    if name == "energy":
        return list(walks.ENERGY_SWAYS)
    if name == "mass-error":
        return list(paper_scenarios.MASS_ERROR)
    return None if name == "push" else [""]


def run_scenario(
    cfg: Config,
    name: str,
    duration_s: float | None = None,
    progress: bool = False,
    observer_for: ObserverFor | None = None,
) -> dict[str, Any]:
    vel = None
    runs = scenario_runs(cfg, name, duration_s)
    if name in velocity_walks.SCENARIOS:
        vel = velocity_walks.VelocityRun(cfg, name, duration_s)
        runs = [("", cfg, vel.walk_s, name)]
    if runs:
        results = []
        for label, c, walk_s, run_name in runs:
            observer = None if observer_for is None else observer_for(label, c, run_name)
            results.append(
                asyncio.run(
                    run_walk(
                        c,
                        walk_s=walk_s,
                        name=run_name,
                        progress=progress,
                        observer=observer if vel is None else vel.track(observer),
                        velocity=None if vel is None else vel.velocity,
                    )
                )
            )
        if vel is not None:
            return vel.figures(results[0])
        if name == "energy":
            return {"scenario": "energy", "feedback": cfg.control.feedback, "runs": results}
        return results[0]
    runner = paper_scenarios.SCENARIO_RUNNERS.get(name)
    if runner is not None:
        if name != "push":
            return runner(cfg, duration_s, progress, observer_for)
        if observer_for is not None:
            raise ValueError("scenario 'push' cannot be recorded (--mcap): it is many runs")
        return runner(cfg, duration_s, progress=progress)
    raise ValueError(f"unknown scenario {name!r}; one of {', '.join(SCENARIOS)}")


def record_scenario(
    cfg: Config,
    name: str,
    path: str | Path,
    duration_s: float | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run scenario ``name`` as :func:`run_scenario` does, recording each run to MCAP
    (``energy``: one file per body trajectory, ``mass-error`` one per plant, see
    :func:`record.run_paths`). The result
    gets ``mcap`` (the file) per run. Raises :class:`RecorderError` for a bad path before
    anything runs and ValueError for a scenario that cannot be recorded."""
    from titan_daemon.recording.writer import Recorder

    labels = recording_labels(name)
    if labels is None:
        raise ValueError(f"scenario {name!r} cannot be recorded (--mcap): it is many runs")
    paths = run_paths(path, labels)
    for p in paths.values():
        Recorder.check_path(p)
    recorders: dict[str, ScenarioRecorder] = {}

    def observer_for(label: str, c: Config, run_name: str) -> ScenarioRecorder:
        recorders[label] = ScenarioRecorder(c, paths[label], scenario=run_name).start()
        return recorders[label]

    out: dict[str, Any] | None = None
    try:
        out = run_scenario(cfg, name, duration_s, progress, observer_for=observer_for)
    finally:
        results = [] if out is None else out.get("runs", [out])
        for i, (label, rec) in enumerate(recorders.items()):
            result = results[i] if i < len(results) else None  # None: the run failed
            if result is not None:
                result["mcap"] = str(paths[label])
                result["mcap_write_s"] = rec.write_s
            rec.close(result)
    return out


def _summary(r: dict[str, Any]) -> str:
    if "runs" in r:
        return "\n".join(_summary(x) for x in r["runs"])
    keys = (
        "sim_time_s",
        "wall_time_s",
        "distance_m",
        "mean_speed_mps",
        "phi1_rms_deg",
        "phi1_max_deg",
        "zmp_to_diagonal_rms_m",
        "swing_contacts",
        "fell",
        "energy_j",
        "specific_resistance",
        "realtime_factor",
        "speed_error_rms_mps",
        "yaw_rate_error_rms_radps",
        "heading_error_end_deg",
        "turned_deg",
        "position_error_end_m",
    )
    lines = [f"{r['scenario']} (sway {r.get('sway')}, feedback {r['feedback']})"]
    for k in keys:
        if k not in r:
            continue
        v = r.get(k)
        lines.append(f"  {k:24s} {v:.4g}" if isinstance(v, float) else f"  {k:24s} {v}")
    return "\n".join(lines)


def _cmd(args: argparse.Namespace) -> int:
    if args.name == "sweep":
        return _sweep(args)
    cfg = scenario_config(args.name, args.config, args.overrides)
    if args.feedback is not None:
        cfg = dataclasses.replace(
            cfg, control=dataclasses.replace(cfg.control, feedback=args.feedback)
        )
    if args.duration is not None and args.duration <= 0:
        print("titan-daemon scenario: --duration must be > 0", file=sys.stderr)
        return 2
    progress = not args.json and sys.stderr.isatty()
    if args.mcap is not None:
        from titan_daemon.recording.writer import RecorderError

        try:  # a bad path or an unrecordable scenario fails before the run
            result = record_scenario(cfg, args.name, args.mcap, args.duration, progress)
        except GaitRefused as e:
            print(f"titan-daemon scenario: {e}", file=sys.stderr)
            return 2
        except (RecorderError, ValueError) as e:
            print(f"titan-daemon scenario: --mcap: {e}", file=sys.stderr)
            return 2
    else:
        try:
            result = run_scenario(cfg, args.name, args.duration, progress=progress)
        except GaitRefused as e:
            print(f"titan-daemon scenario: {e}", file=sys.stderr)
            return 2
    if args.png is not None:
        if args.name not in velocity_walks.SCENARIOS:
            print(
                "titan-daemon scenario: --png draws the map of sweep or the path of "
                f"{', '.join(velocity_walks.SCENARIOS)}",
                file=sys.stderr,
            )
            return 2
        print(f"path: {velocity_walks.write_path_png(result, args.png)}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        print(_summary(result))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from titan_daemon.lockstep import sweep

    grid = dict(sweep.DEFAULT_GRID)
    for key, values in (
        ("speed_mps", args.speeds),
        ("duty_factor", args.duties),
        ("cycle_s", args.cycles),
        ("step_height_m", args.heights),
    ):
        if values:
            grid[key] = tuple(values)
    feedbacks = tuple(args.feedbacks or sweep.FEEDBACKS)
    load_config(args.config, args.overrides)  # a bad config exits 2 before any worker
    n = len(sweep.points(grid, feedbacks))
    if not args.json:
        print(f"sweep: {n} walks on {args.workers or os.cpu_count()} processes", file=sys.stderr)
    results = sweep.sweep(
        grid, feedbacks, workers=args.workers, config=args.config, base=args.overrides
    )
    if args.json:
        for r in results:
            print(json.dumps(r))
    else:
        print(sweep.table(results))
    if args.png is not None:
        print(f"map: {sweep.write_map(results, args.png)}", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    from titan_daemon.config.args import add_config_args

    p = sub.add_parser(
        "scenario",
        help="closed-loop run against the simulator in lockstep sim time",
        description="Run a scenario through the whole CAN path against the MuJoCo plant in "
        "lockstep sim time and print its figures. Scenarios: stand (enable, stand up, hold "
        "5 s), flat-trot (walk on flat ground, default 20 s, then stop), energy (flat-trot "
        "with each body trajectory: the analogue of the paper's Table II), generalized-trot "
        "(duty factor 0.65, cycle 3 s: Fig. 20, 21), step (an unknown leaning step under "
        "the right feet, cycle 10 s, 0.01 m/s, 3D sway: Fig. 23, 24), push (two-leg support "
        "released from a tilt about the diagonal, every feedback method: Fig. 15-19; "
        "--duration is the observation time there), payload (flat-trot with 2 kg the "
        "controller does not know), mass-error (flat-trot twice, the plant's masses 15 % "
        "over, then under the controller's), walk-push (flat-trot pushed sideways with "
        "100 N for 0.1 s while walking), speed-change (velocity commands 0.1 -> 0.3 -> 0.1 "
        "m/s), turn (a 1 m circle left, then right), square (four quarter turns in place, "
        "each followed by a 0.9 m side), sweep (a map over speed, duty, cycle and step height).",
    )
    p.add_argument("name", choices=COMMANDS)
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="walking time in sim seconds (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--feedback",
        choices=("none", "a", "b", "c", "d", "bc"),
        default=None,
        help="attitude feedback (default: control.feedback)",
    )
    p.add_argument(
        "--mcap",
        default=None,
        metavar="FILE",
        help="record the run for Foxglove (the daemon's topics, log time = sim time); "
        "energy and mass-error write one file per run, FILE's stem + '-<sway>.mcap' "
        "('-heavy.mcap', '-light.mcap')",
    )
    g = p.add_argument_group(
        "sweep",
        "scenario sweep: the grid and the map (default grid: "
        "speed 0.05-0.4 m/s, duty 0.5-0.75, cycle 0.6-3 s, step 0 and 4 cm)",
    )
    for flag, help_ in (
        ("--speeds", "speeds [m/s]"),
        ("--duties", "duty factors"),
        ("--cycles", "cycles [s]"),
        ("--heights", "step heights [m] (0: flat ground)"),
    ):
        g.add_argument(flag, type=float, nargs="+", metavar="X", help=help_)
    g.add_argument(
        "--feedbacks",
        nargs="+",
        choices=("none", "a", "b", "c", "d", "bc"),
        help="feedback settings walked at every point (default: none bc)",
    )
    g.add_argument("--workers", type=int, default=None, help="processes (default: the cores)")
    p.add_argument(
        "--png",
        default=None,
        metavar="FILE",
        help="write a PNG: sweep's map, or the walked and commanded path of speed-change, "
        "turn and square",
    )
    add_config_args(p)
    p.set_defaults(func=_cmd)
