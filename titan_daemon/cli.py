"""The ``titan-daemon`` command line.

Each command family lives in its own module that exposes ``register(subparsers)``;
a registered command sets ``func(args) -> int`` (the exit status). Every command
that loads a config takes ``--config PATH`` and repeatable ``--set key=value``
(see :func:`add_config_args`) and exits with status 2 on a bad config.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from titan_daemon import __version__
from titan_daemon.config import Config, ConfigError, load_config, reference_markdown, to_toml

# Modules that add commands; a module that is not there yet is skipped.
COMMAND_MODULES = (
    "titan_daemon.paper.section2",
    "titan_daemon.lockstep.scenario",
    "titan_daemon.service.app",
    "titan_daemon.telemetry.monitor",
    "titan_daemon.recording.writer",
)

EXIT_CONFIG = 2


def add_config_args(p: argparse.ArgumentParser, *, default: str | None = None) -> None:
    p.add_argument(
        "--config",
        metavar="PATH",
        default=default,
        help="TOML config file (default: built-in TITAN-VIII defaults)"
        if default is None
        else f"TOML config file (default: {default})",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one config key, e.g. --set gait.speed_mps=0.1 (repeatable; "
        "the value is TOML: strings may be bare, lists as [a, b])",
    )


def config_from_args(args: argparse.Namespace) -> Config:
    """Load the config named by --config/--set; raises ConfigError (exit 2 in main)."""
    return load_config(getattr(args, "config", None), getattr(args, "overrides", ()))


def _check_config(args: argparse.Namespace) -> int:
    if args.keys:
        sys.stdout.write(reference_markdown())
        return 0
    if args.path is None:
        print("titan-daemon check-config: give PATH (or --keys)", file=sys.stderr)
        return EXIT_CONFIG
    cfg = load_config(args.path, args.overrides)
    sys.stdout.write(to_toml(cfg))
    print(f"# {args.path}: valid", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="titan-daemon",
        description="Gateway daemon of the quadruped TITAN-VIII (feedforward/feedback trot "
        "control over CAN, Zenoh telemetry, MCAP recording).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "check-config",
        help="validate a config file and print it resolved",
        description="Validate a TOML config and print the resolved "
        "configuration (defaults filled in) as TOML. Exit 0 when valid, 2 "
        "with a message naming the key, value and what is allowed when not.",
    )
    p.add_argument("path", metavar="PATH", nargs="?")
    p.add_argument(
        "--keys",
        action="store_true",
        help="print the reference of every config key (Markdown) and exit",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one config key (repeatable)",
    )
    p.set_defaults(func=_check_config)

    for module in optional_modules(COMMAND_MODULES):
        module.register(sub)
    return parser


def optional_modules(names: Sequence[str]):
    """Import the modules that exist among ``names`` (an import error inside one of them
    is raised, not hidden)."""
    for name in names:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"titan-daemon: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
