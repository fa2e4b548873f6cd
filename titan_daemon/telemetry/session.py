"""Zenoh sessions of the daemon and its clients: the key space per robot id and the session
configs with their exposure checks (loopback by default, multicast scouting off, a config
file that would expose the robot without authentication refused)."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from titan_daemon.config import ConfigError, ZenohConfig

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the built-in daemon session listens and where clients connect by default."""

# --------------------------------------------------------------------------- key space


@dataclass(frozen=True)
class KeySpace:
    """The Zenoh keys of one robot (``titan/<robot_id>/...``)."""

    robot_id: str

    def __post_init__(self) -> None:
        rid = self.robot_id
        bad = not rid or rid.startswith("@") or any(c in rid for c in "/*$#?")
        if bad:
            raise ConfigError(
                "robot",
                "robot.id",
                rid,
                "must be one Zenoh key chunk: not empty, no '/', '*', '$', '#', '?', "
                "not starting with '@'",
            )

    @property
    def prefix(self) -> str:
        return f"titan/{self.robot_id}"

    def telemetry(self, stream: str) -> str:
        return f"{self.prefix}/telemetry/{stream}"

    @property
    def telemetry_all(self) -> str:
        return f"{self.prefix}/telemetry/**"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    def cmd(self, verb: str) -> str:
        return f"{self.prefix}/cmd/{verb}"

    @property
    def cmd_all(self) -> str:
        return f"{self.prefix}/cmd/*"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"


# --------------------------------------------------------------------------- session configs


def _endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a Zenoh locator ``proto/host:port[?params][#config]``."""
    proto, _, rest = endpoint.partition("/")
    addr = rest.split("?", 1)[0].split("#", 1)[0]
    if addr.startswith("["):
        return proto, addr[1 : addr.find("]")] if "]" in addr else addr
    host, _, _port = addr.rpartition(":")
    return proto, host or addr


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for endpoints that only this machine can reach: 127.0.0.0/8, ::1, localhost
    and unix sockets."""
    proto, host = _endpoint_host(endpoint)
    if proto.startswith("unixsock"):
        return True
    return host == "localhost" or host == "::1" or host.startswith("127.")


def _is_wildcard_endpoint(endpoint: str) -> bool:
    _, host = _endpoint_host(endpoint)
    return host in ("0.0.0.0", "::", "")


def _get(cfg: zenoh.Config, key: str) -> Any:
    return json.loads(cfg.get_json(key))


def _insert(cfg: zenoh.Config, key: str, value: Any) -> None:
    cfg.insert_json5(key, json.dumps(value))


def _effective_endpoints(cfg: zenoh.Config, which: str, mode: str) -> list[str]:
    value = _get(cfg, f"{which}/endpoints")
    if isinstance(value, dict):  # per-mode defaults (zenoh's own: all interfaces)
        value = value.get(mode, [])
    return list(value or [])


def session_config(
    zcfg: ZenohConfig, *, overrides: Mapping[str, Any] | None = None
) -> zenoh.Config:
    """The daemon's Zenoh session config.

    Without ``zcfg.config_file``: the built-in config (``configs/zenoh/default.json5``):
    ``zcfg.mode``, ``zcfg.listen``, ``zcfg.connect``, multicast scouting from
    ``zcfg.multicast_scouting``, gossip on, admin space off. Endpoints must be loopback.

    With ``zcfg.config_file``: that file, with ``mode``/``listen``/``connect`` replaced by
    the keys that differ from their defaults (so ``--set zenoh.listen=[...]`` overrides the
    file), multicast scouting forced to ``zcfg.multicast_scouting``.

    ``overrides`` (Zenoh key path -> JSON value, e.g.
    ``{"transport/auth/usrpwd/dictionary_file": "/path"}``) are inserted last.
    Raises :class:`ConfigError` for a config that would expose the robot.
    """
    defaults = ZenohConfig()
    if zcfg.config_file:
        try:
            cfg = zenoh.Config.from_file(zcfg.config_file)
        except zenoh.ZError as e:
            raise ConfigError(
                "zenoh", "zenoh.config_file", zcfg.config_file, f"cannot load: {e}"
            ) from None
        file_mc = _get(cfg, "scouting/multicast/enabled")
        if file_mc is not False and not zcfg.multicast_scouting:
            log.warning(
                "zenoh: %s %s multicast scouting; forcing it off "
                "(set zenoh.multicast_scouting = true to allow it)",
                zcfg.config_file,
                "enables" if file_mc else "does not disable (zenoh's default: on)",
            )
        if zcfg.mode != defaults.mode:
            _insert(cfg, "mode", zcfg.mode)
        if zcfg.listen != defaults.listen:
            _insert(cfg, "listen/endpoints", list(zcfg.listen))
        if zcfg.connect != defaults.connect:
            _insert(cfg, "connect/endpoints", list(zcfg.connect))
    else:
        for name in ("listen", "connect"):
            bad = [e for e in getattr(zcfg, name) if not is_loopback_endpoint(e)]
            if bad:
                raise ConfigError(
                    "zenoh",
                    f"zenoh.{name}",
                    list(getattr(zcfg, name)),
                    "the built-in session has no authentication, so it accepts loopback "
                    "endpoints only (tcp/127.0.0.1:PORT); for remote access set "
                    "zenoh.config_file (see configs/zenoh/robot-remote.json5)",
                )
        cfg = zenoh.Config()
        _insert(cfg, "mode", zcfg.mode)
        _insert(cfg, "listen/endpoints", list(zcfg.listen))
        _insert(cfg, "connect/endpoints", list(zcfg.connect))
        _insert(cfg, "scouting/gossip/enabled", True)
        _insert(cfg, "adminspace/enabled", False)
    _insert(cfg, "scouting/multicast/enabled", bool(zcfg.multicast_scouting))
    for k, v in (overrides or {}).items():
        _insert(cfg, k, v)
    if zcfg.multicast_scouting:
        log.warning(
            "zenoh: multicast scouting is ON: the session joins 224.0.0.224:7446 and "
            "announces itself on the local network"
        )
    _audit(cfg, zcfg.config_file or "built-in")
    return cfg


def _audit(cfg: zenoh.Config, source: str) -> None:
    """Refuse a listener on every interface without authentication; warn about
    unauthenticated or uncontrolled remote endpoints."""
    mode = _get(cfg, "mode") or "peer"
    listen = _effective_endpoints(cfg, "listen", mode)
    usrpwd = _get(cfg, "transport/auth/usrpwd/dictionary_file") is not None
    mtls = bool(_get(cfg, "transport/link/tls/enable_mtls"))
    acl = bool(_get(cfg, "access_control/enabled"))
    authenticated = usrpwd or (mtls and all(e.split("/")[0] in ("tls", "quic") for e in listen))
    wildcard = [e for e in listen if _is_wildcard_endpoint(e)]
    if wildcard and not authenticated:
        raise ConfigError(
            source,
            "zenoh listen/endpoints",
            listen,
            "listens on every interface without authentication (zenoh's default when the "
            "file sets no listen endpoints); give explicit endpoints and usrpwd or mTLS",
        )
    remote = [e for e in listen if not is_loopback_endpoint(e)]
    if remote and not authenticated:
        log.warning(
            "zenoh: %s listens on %s WITHOUT authentication: anyone who reaches it can "
            "command the robot",
            source,
            remote,
        )
    elif remote and not acl:
        log.warning(
            "zenoh: %s listens on %s with authentication but no access_control: every "
            "authenticated user may command the robot",
            source,
            remote,
        )


def client_config(
    connect: str | Sequence[str] | None = None, *, config_file: str | None = None
) -> zenoh.Config:
    """A client session config (monitor, cmd, tests): client mode, connects to
    ``connect`` (default :data:`DEFAULT_ENDPOINT`, or the file's endpoints when a
    ``config_file`` such as ``configs/zenoh/operator-client.json5`` is given and
    ``connect`` is None), listens nowhere, multicast scouting off."""
    if config_file:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except zenoh.ZError as e:
            raise ConfigError("zenoh", "--zenoh-config", config_file, f"cannot load: {e}") from None
    else:
        cfg = zenoh.Config()
        _insert(cfg, "mode", "client")
        if connect is None:
            connect = DEFAULT_ENDPOINT
    if connect is not None:
        _insert(cfg, "connect/endpoints", [connect] if isinstance(connect, str) else list(connect))
    _insert(cfg, "scouting/multicast/enabled", False)
    if (_get(cfg, "mode") or "peer") != "client":
        _insert(cfg, "listen/endpoints", [])
    return cfg
