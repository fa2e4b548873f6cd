"""Zenoh telemetry and command server of the daemon (the key space of docs/telemetry.md).

Per robot id ``<id>`` (``robot.id``):

``titan/<id>/telemetry/<stream>``
    publishers, one per stream of :mod:`titan_daemon.runtime.streams`; JSON payloads with ``t``,
    ``seq`` and ``schema`` (encoding ``application/json;titan.telemetry/1``), decimated
    from the control loop to ``zenoh.telemetry_rate_hz``.
``titan/<id>/status``
    queryable: the last snapshot given to :meth:`TelemetryServer.set_status` (state, reason
    of the last transition, uptime, loop timing, faults) plus the server's own counters.
``titan/<id>/cmd/<verb>``
    queryables ``mode``, ``estop``, ``gait``, ``velocity``: request/response. Every command
    gets exactly one reply: ``{"ok": true, ...}`` (a normal reply) or ``{"ok": false,
    "error": "<why>"}`` (a Zenoh *error* reply, ``Reply.err``). Unknown verbs, bad JSON,
    wrong types, values out of the limits and an exceeded rate limit are refused here, in
    :func:`parse_command` and the token bucket, before the service sees the command; the
    service's :class:`CommandHandler` refuses what its state does not allow. Nothing is
    half-applied: a refused command changes nothing. ``estop`` is never rate-limited.
``titan/<id>/alive``
    liveliness token, alive while the server is open.

Threads: Zenoh has no asyncio API; its callbacks run on Zenoh's own threads. Commands are
handed to the asyncio loop with ``call_soon_threadsafe`` and waited for with a bounded
timeout (``zenoh.command_timeout_s``); a command the loop did not start within it is
cancelled and refused ("not applied"). Telemetry is handed to a worker thread through a
bounded queue: :meth:`TelemetryServer.publish` never blocks the control loop, a full queue
drops the tick's payloads and counts them. :meth:`TelemetryServer.open` and
:meth:`TelemetryServer.close` block (session open/close): call them through
``asyncio.to_thread`` from the loop.

Network policy (see :func:`session_config`): the built-in session listens on loopback only
with multicast scouting off. Multicast scouting follows ``zenoh.multicast_scouting`` (off)
even when a ``zenoh.config_file`` says otherwise. Without a config file, non-loopback
endpoints are refused (the built-in session has no authentication); a config file that
would listen on every interface without authentication is refused too, and one that
listens on a non-loopback address without authentication or access control is accepted
with a warning.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import inspect
import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from titan_daemon.config import Config, ZenohConfig
from titan_daemon.runtime.streams import SCHEMA_VERSION, STREAMS, encode_json
from titan_daemon.telemetry.commands import (
    Command,
    CommandHandler,
    CommandLimits,
    CommandRefused,
    RateLimiter,
    parse_command,
)
from titan_daemon.telemetry.session import KeySpace, session_config

log = logging.getLogger(__name__)

STATUS_SCHEMA = "titan.status/1"

_JSON = zenoh.Encoding.APPLICATION_JSON
_TELEMETRY_ENCODING = _JSON.with_schema(SCHEMA_VERSION)
_STATUS_ENCODING = _JSON.with_schema(STATUS_SCHEMA)

# --------------------------------------------------------------------------- server


_STOP = object()
_STREAM_SET = frozenset(STREAMS)


class TelemetryServer:
    """The daemon's Zenoh session: telemetry publishers, status and command queryables,
    liveliness token. See the module docstring for the key space and threading.

    ``handler`` handles validated commands; with ``loop`` it is called on that asyncio
    loop (the service), without it directly on Zenoh's thread (tests, tools; the handler
    must then be thread-safe). Without a handler every command is refused.
    ``clock`` (seconds) drives telemetry decimation and the rate limit: the monotonic
    clock in service mode; a lockstep simulation may pass its own.
    """

    def __init__(
        self,
        zenoh_config: ZenohConfig,
        robot_id: str,
        *,
        handler: CommandHandler | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        limits: CommandLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
        queue_size: int = 64,
        zenoh_overrides: Mapping[str, Any] | None = None,
    ) -> None:
        self.config = zenoh_config
        self.keys = KeySpace(robot_id)
        self.handler = handler
        self.loop = loop
        self.limits = limits or CommandLimits.from_gait_config()
        self._clock = clock
        self._period_s = 1.0 / zenoh_config.telemetry_rate_hz
        self._due: float | None = None
        self._limiter = RateLimiter(zenoh_config.command_rate_hz, zenoh_config.command_burst, clock)
        self._overrides = dict(zenoh_overrides or {})
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._status: Mapping[str, Any] = {"state": "unknown"}
        self._pending: set[concurrent.futures.Future[Any]] = set()
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(
            (
                "ticks",
                "decimated",
                "queued",
                "dropped",
                "published",
                "publish_errors",
                "commands",
                "commands_ok",
                "commands_refused",
                "rate_limited",
            ),
            0,
        )
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._closing = threading.Event()

    @classmethod
    def from_config(cls, cfg: Config, **kwargs: Any) -> TelemetryServer:
        # the velocity limits are values of this config (the constructor's default: the
        # config defaults)
        kwargs.setdefault("limits", CommandLimits.from_config(cfg))
        return cls(cfg.zenoh, cfg.robot.id, **kwargs)

    # ------------------------------------------------------------------ lifecycle

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._closing.is_set()

    def open(self) -> None:
        """Open the session and declare everything (blocks: use asyncio.to_thread).
        Raises ConfigError for a refused config and zenoh.ZError when Zenoh fails."""
        if self._session is not None:
            raise RuntimeError("TelemetryServer is already open")
        zc = session_config(self.config, overrides=self._overrides)
        session = _call_with_normal_scheduling(zenoh.open, zc)
        try:
            for stream in STREAMS:
                self._publishers[stream] = session.declare_publisher(
                    self.keys.telemetry(stream),
                    encoding=_TELEMETRY_ENCODING,
                    congestion_control=zenoh.CongestionControl.DROP,
                )
            self._declared.append(session.declare_queryable(self.keys.status, self._on_status))
            self._declared.append(session.declare_queryable(self.keys.cmd_all, self._on_command))
            self._declared.append(session.liveliness().declare_token(self.keys.alive))
        except BaseException:
            session.close()
            raise
        self._session = session
        self._worker = threading.Thread(
            target=self._run_worker, name="titan-telemetry", daemon=True
        )
        self._worker.start()
        log.info("zenoh: serving %s/** (telemetry at %g Hz)", self.keys.prefix, 1 / self._period_s)

    def close(self) -> None:
        """Refuse new commands, cancel the ones not yet started, stop the worker, undeclare
        everything and close the session (blocks; idempotent)."""
        if self._session is None or self._closing.is_set():
            return
        self._closing.set()
        with self._lock:
            pending = list(self._pending)
        for fut in pending:
            fut.cancel()
        for d in reversed(self._declared):  # token, cmd, status: stop answering first
            _undeclare(d)
        self._declared.clear()
        with contextlib.suppress(queue.Full):  # else the worker sees _closing within 0.2 s
            self._queue.put_nowait(_STOP)
        if self._worker is not None:
            self._worker.join(timeout=2.0)
        for p in self._publishers.values():
            _undeclare(p)
        self._publishers.clear()
        try:
            self._session.close()
        except zenoh.ZError as e:  # pragma: no cover - close of a broken session
            log.warning("zenoh: close failed: %s", e)
        self._session = None
        self._closing.clear()

    def __enter__(self) -> TelemetryServer:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ telemetry

    def publish(self, payloads: Mapping[str, Mapping[str, Any]]) -> bool:
        """Offer one tick's payloads ({stream: payload}); call every control tick. Never
        blocks: returns True when the tick was queued for publication, False when it was
        decimated away (not due at telemetry_rate_hz), the server is not open, or the
        queue was full (counted as ``dropped``). The payload dicts are serialised later on
        the worker thread: hand over fresh dicts and do not mutate them afterwards.
        Raises ValueError for a stream name outside :data:`STREAMS` (a programming error)."""
        unknown = payloads.keys() - _STREAM_SET
        if unknown:
            raise ValueError(f"unknown telemetry streams {sorted(unknown)}; streams: {STREAMS}")
        c = self._counts
        c["ticks"] += 1
        now = self._clock()
        if self._due is not None and now < self._due:
            c["decimated"] += 1
            return False
        # next due time on a fixed grid; after a stall restart the grid instead of bursting
        self._due = now + self._period_s if self._due is None else self._due + self._period_s
        if self._due <= now:
            self._due = now + self._period_s
        if not self.is_open:
            c["dropped"] += 1
            return False
        try:
            self._queue.put_nowait(payloads)
        except queue.Full:
            c["dropped"] += 1
            return False
        c["queued"] += 1
        return True

    def _run_worker(self) -> None:
        _normal_scheduling()
        first_error = True
        while not self._closing.is_set():
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if item is _STOP:
                break
            for stream, payload in item.items():
                try:
                    self._publishers[stream].put(encode_json(payload))
                    self._counts["published"] += 1
                except Exception as e:  # one bad payload must not stop telemetry
                    self._counts["publish_errors"] += 1
                    if first_error:
                        log.error("zenoh: cannot publish %s: %s", stream, e)
                        first_error = False

    def stats(self) -> dict[str, int]:
        """Counters: ticks offered, decimated, queued, dropped (queue full or closed),
        published samples, publish_errors, commands received / ok / refused /
        rate_limited."""
        return dict(self._counts)

    @property
    def publisher_alive(self) -> bool:
        """False if the publisher thread was started and has died (the service's check)."""
        w = self._worker
        return w is None or w.is_alive()

    # ------------------------------------------------------------------ status

    def set_status(self, snapshot: Mapping[str, Any]) -> None:
        """Replace the status snapshot answered on ``titan/<id>/status``: state, reason of
        the last transition, uptime, loop timing, faults (the service's dict; the server
        adds robot, schema and its own counters under ``zenoh``). Cheap: stores a reference,
        so hand over a fresh dict."""
        self._status = snapshot

    def status_payload(self) -> dict[str, Any]:
        out: dict[str, Any] = {"schema": STATUS_SCHEMA, "robot": self.keys.robot_id}
        out.update(self._status)
        out["zenoh"] = self.stats()
        return out

    def _on_status(self, query: zenoh.Query) -> None:  # zenoh thread
        try:
            query.reply(
                self.keys.status, encode_json(self.status_payload()), encoding=_STATUS_ENCODING
            )
        except Exception as e:
            log.error("zenoh: status reply failed: %s", e)
            query.reply_err(encode_json({"ok": False, "error": f"status unavailable: {e}"}))

    # ------------------------------------------------------------------ commands

    def _on_command(self, query: zenoh.Query) -> None:  # zenoh thread
        key = str(query.key_expr)
        prefix = self.keys.prefix + "/cmd/"
        verb = key[len(prefix) :] if key.startswith(prefix) else key
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply = self.handle_query(verb, payload)
        try:
            if reply.get("ok") is True:
                query.reply(key, encode_json(reply), encoding=_JSON)
            else:
                query.reply_err(encode_json(reply), encoding=_JSON)
        except Exception as e:  # pragma: no cover - the querier went away
            log.warning("zenoh: command reply failed: %s", e)

    def handle_query(self, verb: str, payload: bytes) -> dict[str, Any]:
        """Everything a command goes through, without Zenoh: rate limit (estop exempt),
        :func:`parse_command`, the handler on the loop with a timeout. Returns the reply."""
        reply = self._decide(verb, payload)
        reply.setdefault("verb", verb)
        with self._lock:  # zenoh may run several callbacks at once
            c = self._counts
            c["commands"] += 1
            c["commands_ok" if reply["ok"] else "commands_refused"] += 1
        if not reply["ok"]:
            log.info("zenoh: command %s refused: %s", verb, reply.get("error"))
        return reply

    def _decide(self, verb: str, payload: bytes) -> dict[str, Any]:
        if verb != "estop" and self._closing.is_set():  # an e-stop still gets its chance
            return CommandRefused("the daemon is shutting down; not applied").reply()
        if verb != "estop" and not self._limiter.allow():
            with self._lock:
                self._counts["rate_limited"] += 1
            return CommandRefused(
                f"rate limit: at most {self.config.command_rate_hz:g} commands/s "
                f"(burst {self.config.command_burst}); not applied"
            ).reply()
        parsed = parse_command(verb, payload, self.limits)
        if isinstance(parsed, CommandRefused):
            return parsed.reply()
        if self.handler is None:
            return CommandRefused("no command handler (the control service is not running)").reply()
        try:
            result = self._dispatch(parsed)
        except Exception as e:
            log.exception("command handler failed on %s", parsed)
            return CommandRefused(f"internal error: {type(e).__name__}: {e}").reply()
        if isinstance(result, CommandRefused):
            return result.reply()
        if not isinstance(result, Mapping) or not isinstance(result.get("ok"), bool):
            log.error(
                "command handler returned %r for %s (needs a dict with bool 'ok')", result, parsed
            )
            return CommandRefused("internal error: malformed handler reply").reply()
        reply = dict(result)
        if not reply["ok"]:
            reply.setdefault("error", "refused by the service")
        return reply

    def _dispatch(self, cmd: Command) -> Any:
        handler = self.handler
        assert handler is not None
        args = dict(cmd.args)
        if self.loop is None:
            result = handler.handle_command(cmd.verb, args)
            if inspect.isawaitable(result):
                raise TypeError("an async command handler needs the server's loop")
            return result
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def run() -> None:  # on the loop thread
            if not fut.set_running_or_notify_cancel():
                return  # cancelled before the loop got to it: not applied
            try:
                result = handler.handle_command(cmd.verb, args)
            except BaseException as e:
                fut.set_exception(e)
                return
            if not inspect.isawaitable(result):
                fut.set_result(result)
                return
            task = asyncio.ensure_future(result)

            def done(t: asyncio.Future[Any]) -> None:
                if t.cancelled():
                    fut.set_result(CommandRefused("command handling was cancelled"))
                elif t.exception() is not None:
                    fut.set_exception(t.exception())  # type: ignore[arg-type]
                else:
                    fut.set_result(t.result())

            task.add_done_callback(done)

        with self._lock:
            self._pending.add(fut)
        try:
            self.loop.call_soon_threadsafe(run)
        except RuntimeError:  # loop closed
            with self._lock:
                self._pending.discard(fut)
            return CommandRefused("the control service loop is not running; not applied")
        timeout = self.config.command_timeout_s
        try:
            return fut.result(timeout=timeout)
        except concurrent.futures.CancelledError:
            return CommandRefused("the daemon is shutting down; not applied")
        except TimeoutError:
            if fut.cancel():
                return CommandRefused(
                    f"the control service did not take the command within {timeout:g} s; "
                    "not applied"
                )
            return CommandRefused(
                f"the control service did not answer within {timeout:g} s; the command may "
                "still take effect: query status"
            )
        finally:
            with self._lock:
                self._pending.discard(fut)


def _normal_scheduling() -> None:
    """Put the calling thread under SCHED_OTHER if it runs real-time. Under systemd the
    daemon is SCHED_FIFO (CPUSchedulingPolicy=fifo); telemetry and Zenoh's threads must
    not compete with the control loop. Lowering needs no privilege; best effort."""
    try:
        policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError) as e:  # not Linux, or a seccomp filter
        log.debug("cannot lower the scheduling policy: %s", e)


def _call_with_normal_scheduling(fn: Callable[..., Any], *args: Any) -> Any:
    """Run ``fn`` on a helper thread under SCHED_OTHER, so that the threads it starts
    (Zenoh's runtime) inherit the normal policy rather than the loop's SCHED_FIFO."""
    result: list[Any] = []
    error: list[BaseException] = []

    def run() -> None:
        _normal_scheduling()
        try:
            result.append(fn(*args))
        except BaseException as e:
            error.append(e)

    t = threading.Thread(target=run, name="titan-zenoh-open", daemon=True)
    t.start()
    t.join()
    if error:
        raise error[0]
    return result[0]


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception as e:  # pragma: no cover - already gone with the session
        log.debug("zenoh: undeclare failed: %s", e)
