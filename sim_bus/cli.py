"""The ``titan-sim`` command line: the simulator as its own process, and its benchmark.

``titan-sim [options]`` runs the plant and the emulated nodes in real time on CAN
channels (one per ``can.channels`` entry, in that order) until SIGTERM or SIGINT,
printing a status line every few seconds. ``titan-sim bench`` measures lockstep speed.
Exit status: 0 on a normal stop, 2 for a bad config, option or fault spec, 1 when the
CAN interface cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence

from sim_bus import StopRequest
from titan_daemon.config import Config, ConfigError, load_config

EXIT_CONFIG = 2
EXIT_IO = 1

_EPILOG = """\
examples:
  titan-sim --interface socketcan --channels vcan0,vcan1,vcan2,vcan3
  titan-sim --config configs/titan8.toml --set sim.terrain=step --set sim.step_lean_deg=8
  titan-sim --fault fl_knee:silent=true@5+2 --fault can1:bus_off=0.3@10
  titan-sim bench --json

fault specs (--fault, repeatable): TARGET:KEY=VALUE[,KEY=VALUE...][@START_S[+DURATION_S]]
  TARGET  a joint name (fl_hip_yaw ... rr_knee), attitude, gyro_roll, gyro_pitch, or a
          config channel name (can0 ...) for every node on that channel
  KEY     drop_tx, drop_rx, corrupt (probabilities 0..1), corrupt_mode (dlc|bits|id),
          delay_s, silent, frozen, status (sensor status bits), or bus_off=SECONDS
          (channel only: error frames, that long silent, then restarted)
  START_S simulation time to switch it on (default: at start); DURATION_S: switch off after
"""


def _add_config_args(p: argparse.ArgumentParser, *, sub: bool = False) -> None:
    # Same options as titan-daemon's (sim_bus must not import titan_daemon.cli). On a
    # subcommand they default to "not given" so that the top-level values survive.
    p.add_argument(
        "--config",
        metavar="PATH",
        default=argparse.SUPPRESS if sub else None,
        help="TOML config file (default: built-in TITAN-VIII defaults)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=argparse.SUPPRESS if sub else [],
        help="override one config key, e.g. --set sim.terrain=rough (repeatable; "
        "the value is TOML: strings may be bare, lists as [a, b])",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="titan-sim",
        description="TITAN-VIII plant simulator (MuJoCo) behind emulated CAN nodes: twelve "
        "MIT-protocol joint controllers, the attitude sensor and two gyros. Without a "
        "command it runs in real time on the CAN channels until SIGTERM/SIGINT, printing a "
        "one-line status every few seconds.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config_args(parser)
    parser.add_argument(
        "--interface",
        choices=("socketcan", "virtual"),
        default=None,
        help="python-can interface (default: can.interface of the config)",
    )
    parser.add_argument(
        "--channels",
        metavar="LIST",
        default=None,
        help="comma-separated channels, one per config can.channels entry in "
        "that order (default: the config's names, e.g. can0,can1,can2,can3)",
    )
    parser.add_argument(
        "--status-interval",
        metavar="S",
        type=float,
        default=2.0,
        help="seconds between status lines (default 2; 0: none)",
    )
    parser.add_argument(
        "--duration",
        metavar="S",
        type=float,
        default=None,
        help="stop after this much simulated time (default: run until a signal)",
    )
    parser.add_argument(
        "--fault",
        dest="faults",
        metavar="SPEC",
        action="append",
        default=[],
        help="inject a fault (repeatable; see below)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    b = sub.add_parser(
        "bench",
        help="benchmark the lockstep simulator",
        description="Lockstep plant + emulated nodes + in-process CAN (titan-virtual) with a "
        "trivial stand controller. Reports the real-time factor and the cost per control period "
        "(physics, node emulation, bus, controller side) next to the bare mj_step rate of the "
        "same model measured in the same run.",
    )
    _add_config_args(b, sub=True)
    b.add_argument("--json", action="store_true", help="print the figures as JSON")
    b.add_argument(
        "--seconds", type=float, default=4.0, help="simulated seconds to measure (default 4)"
    )
    b.add_argument("--control-hz", type=float, default=500.0, help="control rate (default 500 Hz)")
    b.set_defaults(func=_bench)
    parser.set_defaults(func=_run)
    return parser


def _config(args: argparse.Namespace) -> Config:
    return load_config(args.config, args.overrides)


def _bench(args: argparse.Namespace) -> int:
    from .bench import format_report, run_bench

    cfg = _config(args)
    if args.seconds <= 0 or args.control_hz <= 0:
        print("titan-sim bench: --seconds and --control-hz must be positive", file=sys.stderr)
        return EXIT_CONFIG
    try:
        result = run_bench(cfg, seconds=args.seconds, control_hz=args.control_hz)
    except ValueError as e:
        print(f"titan-sim bench: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_report(result))
    return 0


def _run(args: argparse.Namespace) -> int:
    import can

    from .faults import parse_fault_spec
    from .robot import SimRobot

    cfg = _config(args)
    interface = args.interface or cfg.can.interface
    channels = (
        [c.strip() for c in args.channels.split(",") if c.strip()]
        if args.channels
        else list(cfg.can.channels)
    )
    if len(channels) != len(cfg.can.channels):
        print(
            f"titan-sim: --channels lists {len(channels)} channels {channels}; the config "
            f"has {len(cfg.can.channels)} (can.channels = {list(cfg.can.channels)})",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    try:
        faults = [parse_fault_spec(s) for s in args.faults]
    except ValueError as e:
        print(f"titan-sim: {e}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        sim = SimRobot(cfg, interface=interface, channels=channels)
    except (can.CanError, OSError) as e:
        print(
            f"titan-sim: cannot open {interface} channels {','.join(channels)}: {e}",
            file=sys.stderr,
        )
        return EXIT_IO
    stop = StopRequest()  # set from signal handlers (a second Ctrl-C must not deadlock)
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, stop.set)
    try:
        try:
            for target, fields, start, duration in faults:
                sim.schedule_fault(target, fields, start, duration)
        except ValueError as e:
            print(f"titan-sim: {e}", file=sys.stderr)
            return EXIT_CONFIG
        mapping = ", ".join(f"{k}->{v}" for k, v in sim.bus_channels.items())
        print(
            f"titan-sim: {interface} {mapping}; physics {1 / sim.dt_s:g} Hz, terrain "
            f"{cfg.sim.terrain}; SIGTERM or SIGINT stops",
            flush=True,
        )
        sim.run_realtime(
            stop,
            status_interval_s=args.status_interval if args.status_interval > 0 else float("inf"),
            out=sys.stdout,
            duration_s=args.duration,
        )
        print(sim.status_line(), flush=True)
        print("titan-sim: stopped", flush=True)
    finally:
        sim.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"titan-sim: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
