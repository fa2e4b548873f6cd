"""The command-line face of the config: ``--config PATH`` and repeatable ``--set KEY=VALUE``,
shared by every command that loads a config."""

from __future__ import annotations

import argparse

from titan_daemon.config.loading import load_config
from titan_daemon.config.schema import Config


def add_config_args(
    p: argparse.ArgumentParser, *, default: str | None = None, config_help: str | None = None
) -> None:
    """``--config PATH`` (default ``default``; ``config_help`` replaces its help text) and
    :func:`add_set_arg`."""
    if config_help is None:
        config_help = (
            "TOML config file (default: built-in TITAN-VIII defaults)"
            if default is None
            else f"TOML config file (default: {default})"
        )
    p.add_argument("--config", metavar="PATH", default=default, help=config_help)
    add_set_arg(p)


def add_set_arg(p: argparse.ArgumentParser) -> None:
    """Repeatable ``--set KEY=VALUE`` into ``args.overrides``."""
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
