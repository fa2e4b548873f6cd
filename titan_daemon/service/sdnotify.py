"""systemd service notifications (sd_notify) without libsystemd.

One AF_UNIX datagram of newline-separated ``KEY=VALUE`` lines to ``$NOTIFY_SOCKET``
(a path, or ``@name`` for the abstract namespace). Without ``NOTIFY_SOCKET`` (not
started by systemd, or not ``Type=notify``) every call is a no-op that returns False.

The unit (``systemd/titan-daemon.service``) is ``Type=notify`` with ``WatchdogSec=``:
the service sends READY=1 after the first healthy control tick, WATCHDOG=1 only while
the loop is healthy (so a stalled or faulted loop is killed with SIGABRT and restarted),
STATUS= with state and rate, and STOPPING=1 when it begins to shut down. :meth:`on_tick`
does the READY / WATCHDOG part from the loop.

Sending never blocks and never raises: the socket is non-blocking and a failed send is
counted in :attr:`Notifier.errors` and logged once.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier"]

log = logging.getLogger(__name__)


class Notifier:
    """sd_notify client.

    ``env`` defaults to ``os.environ``; ``pid`` to ``os.getpid()`` (for the WATCHDOG_PID
    check). :attr:`watchdog_timeout_s` is ``WATCHDOG_USEC`` in seconds when the watchdog
    is enabled for this process (None otherwise) and :attr:`watchdog_interval_s` half of
    it, the ping period systemd recommends.
    """

    def __init__(self, env: Mapping[str, str] | None = None, *, pid: int | None = None) -> None:
        env = os.environ if env is None else env
        pid = os.getpid() if pid is None else pid
        self.errors = 0
        self.sent = 0
        self.ready_sent = False
        self._last_ping: float | None = None
        self._sock: socket.socket | None = None
        self.address = self._address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_timeout_s = self._watchdog_timeout(env, pid)
        self.watchdog_interval_s = (
            None if self.watchdog_timeout_s is None else self.watchdog_timeout_s / 2
        )

    @staticmethod
    def _address(raw: str) -> str | None:
        if not raw:
            return None
        if raw.startswith("@"):  # abstract namespace: leading NUL instead of '@'
            return "\0" + raw[1:]
        if raw.startswith("/"):
            return raw
        log.warning("sd_notify: unsupported NOTIFY_SOCKET %r (only paths and @abstract)", raw)
        return None

    @staticmethod
    def _watchdog_timeout(env: Mapping[str, str], pid: int) -> float | None:
        usec = env.get("WATCHDOG_USEC", "")
        if not usec:
            return None
        wd_pid = env.get("WATCHDOG_PID", "")
        try:
            if wd_pid and int(wd_pid) != pid:
                return None  # meant for another process (e.g. our parent)
            value = int(usec)
        except ValueError:
            log.warning("sd_notify: bad WATCHDOG_USEC/WATCHDOG_PID %r/%r", usec, wd_pid)
            return None
        return value / 1e6 if value > 0 else None

    @property
    def enabled(self) -> bool:
        """True when started by systemd with a notification socket."""
        return self.address is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self.enabled and self.watchdog_timeout_s is not None

    def notify(self, *lines: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram. True when sent."""
        if self.address is None or not lines:
            return False
        for line in lines:
            if "=" not in line or "\n" in line:
                raise ValueError(f"sd_notify line must be KEY=VALUE on one line: {line!r}")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto("\n".join(lines).encode("utf-8"), self.address)
        except OSError as e:
            self.errors += 1
            if self.errors == 1:
                log.warning("sd_notify: cannot send to %r: %s", self.address, e)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """READY=1 (optionally with STATUS=): startup is complete."""
        lines = ["READY=1"] + ([f"STATUS={_one_line(status)}"] if status else [])
        ok = self.notify(*lines)
        self.ready_sent = self.ready_sent or ok
        return ok

    def watchdog(self) -> bool:
        """WATCHDOG=1: send only while the control loop is healthy."""
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        """STATUS=<text>, shown by ``systemctl status`` (e.g. state and loop rate)."""
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1 (optionally with STATUS=): shutdown has begun."""
        return self.notify("STOPPING=1", *([f"STATUS={_one_line(status)}"] if status else []))

    def extend_timeout(self, seconds: float) -> bool:
        """EXTEND_TIMEOUT_USEC=: ask for more time for a slow start or stop."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={round(seconds * 1e6)}")

    def on_tick(self, now_s: float, healthy: bool, status: str | None = None) -> None:
        """Call once per control tick: READY=1 on the first healthy tick, then WATCHDOG=1
        at most every :attr:`watchdog_interval_s` while ``healthy``; nothing while not
        healthy (systemd's watchdog then fires). ``now_s`` is a monotonic clock."""
        if not healthy or self.address is None:
            return
        if not self.ready_sent:  # READY and the first ping in one datagram
            lines = ["READY=1"]
            if self.watchdog_interval_s is not None:
                lines.append("WATCHDOG=1")
            if status:
                lines.append(f"STATUS={_one_line(status)}")
            if self.notify(*lines):
                self.ready_sent = True
                self._last_ping = now_s
            return
        if self.watchdog_interval_s is None:
            return
        due = self._last_ping is None or now_s - self._last_ping >= self.watchdog_interval_s
        if due and self.watchdog():
            self._last_ping = now_s

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
