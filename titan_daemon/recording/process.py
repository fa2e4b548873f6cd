"""The MCAP recorder in a child process (``recorder.process = true``, the daemon's default).

Why: :class:`titan_daemon.recording.writer.Recorder` writes from a thread of the daemon, and its
per-message Python work (5 streams at the loop rate, the chunk and index records)
competes with the control loop for the GIL: in ``tests/bench/bench_service.py`` (median of
3 interleaved rounds) the p99 period error at 500 Hz was 12.6 % with recording alone
against 0.8 % with telemetry alone and 2.1 % with neither. With the writer in this child
process, recording alone: 0.5 % (0.4-1.2 % over the rounds).

:class:`RecorderProcess` has the producer side of a Recorder (``record``,
``record_can``, ``log``, ``flush``, ``stats``, ``files``, ``dropped``,
``writer_alive``, ``close``), and a child process runs a synchronous Recorder. The
tick's cost in the daemon is one JSON encoding (orjson) and one ``send`` on an
``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair (a datagram per item: atomic, no framing);
a full socket drops the item, counted like a full queue. The child sends its status
(the Recorder's ``stats()`` and files) after every flush and on request.

Child protocol (``python -m titan_daemon.recording.process --fd N``): the resolved config as
TOML on stdin; datagrams ``kind byte + JSON``: ``S`` [t_ns, payloads], ``C`` [t_ns,
channel, frame id, data hex, is_rx, extended], ``L`` [t_ns, level, message, name,
file, line], ``F`` [token] (flush, answered by a status with that token), ``X`` (close:
finalize and exit); answers ``R`` (ready, or an error) and ``T`` (status). End of file on
the socket (the daemon died, e.g. SIGKILL) finalizes the file too. The child ignores
SIGINT/SIGTERM (a terminal's Ctrl-C or systemd's stop reach the whole group: the daemon
closes it after the control loop stopped) and runs at normal scheduling priority.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from titan_daemon.config import Config
from titan_daemon.recording.foxglove import foxglove_log_level
from titan_daemon.recording.writer import RecorderError, encode_json

__all__ = ["RecorderProcess", "main"]

_READY_TIMEOUT_S = 30.0
_SNDBUF = 8 << 20  # bytes of items in flight to the child (~2 s at 500 Hz)
_RECV_MAX = 1 << 20  # largest datagram read (a status with many files stays far below)


def _loads(data: bytes) -> Any:
    try:
        import orjson

        return orjson.loads(data)
    except ImportError:  # pragma: no cover - orjson is a dependency
        import json

        return json.loads(data)


class RecorderProcess:
    """The producer side of :class:`titan_daemon.recording.writer.Recorder`, writing in a child
    process (module doc). Never blocks and never raises on the producer side."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.cfg = config.recorder
        self.enabled = self.cfg.enabled
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._running = False
        self._raw_can = self.cfg.raw_can
        self._dropped = {"samples": 0, "can": 0, "logs": 0}
        self._status: dict[str, Any] = {}
        self._files: list[Path] = []
        self._lock = threading.Lock()  # the answer side: flush/stats from several threads
        self._token = 0

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> RecorderProcess:
        """Start the child and wait until its first file is open. Raises
        :class:`RecorderError` when the child cannot record (its message)."""
        if not self.enabled or self._running:
            return self
        from titan_daemon.config import to_toml

        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # room for a stalled child: the kernel caps SO_SNDBUF at wmem_max, root may force
        for opt in (getattr(socket, "SO_SNDBUFFORCE", None), socket.SO_SNDBUF):
            if opt is not None:
                with contextlib.suppress(OSError):
                    ours.setsockopt(socket.SOL_SOCKET, opt, _SNDBUF)
                    break
        try:
            self._proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "titan_daemon.recording.process",
                    "--fd",
                    str(theirs.fileno()),
                ],
                stdin=subprocess.PIPE,
                pass_fds=(theirs.fileno(),),
                start_new_session=True,  # a terminal's Ctrl-C is the daemon's to handle
            )
        finally:
            theirs.close()
        assert self._proc.stdin is not None
        self._proc.stdin.write(to_toml(self.config).encode())
        self._proc.stdin.close()
        ours.settimeout(_READY_TIMEOUT_S)
        try:
            kind, body = self._recv(ours)
        except (TimeoutError, OSError) as e:
            self._kill()
            raise RecorderError(f"the recorder process did not start: {e}") from None
        if kind != b"R" or body.get("error"):
            self._kill()
            raise RecorderError(body.get("error", "the recorder process did not start"))
        ours.setblocking(False)
        self._sock = ours
        self._status = body.get("status", {})
        self._files = [Path(p) for p in body.get("files", [])]
        self._running = True
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Finalize the file (summary, index, fsync) and stop the child. Idempotent."""
        if not self._running:
            return
        self._running = False
        sock, proc = self._sock, self._proc
        assert sock is not None and proc is not None
        sock.setblocking(True)
        sock.settimeout(timeout)
        with contextlib.suppress(OSError):
            sock.send(b"X")
        deadline = time.monotonic() + timeout
        with self._lock:
            while time.monotonic() < deadline:  # statuses until the final one
                try:
                    kind, body = self._recv(sock)
                except (TimeoutError, OSError, EOFError):
                    break
                if kind == b"T":
                    self._take_status(body)
                    if body.get("final"):
                        break
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self._kill()
        sock.close()
        self._sock = None

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(5.0)

    # ----------------------------------------------------------------- producer side

    def _send(self, kind: bytes, obj: Any, counter: str) -> bool:
        if not self._running:
            return False
        try:
            self._sock.send(kind + encode_json(obj))  # type: ignore[union-attr]
        except (BlockingIOError, OSError, TypeError, ValueError):
            self._dropped[counter] += 1  # full, the child died, or not encodable
            return False
        return True

    def record(self, t_ns: int, payloads: Any) -> bool:
        """Hand one tick ``{stream: payload}`` over (log time ``t_ns`` [ns])."""
        return self._send(b"S", (t_ns, payloads), "samples")

    def record_can(
        self,
        t_ns: int,
        channel: str,
        frame_id: int,
        data: bytes,
        is_rx: bool,
        *,
        extended: bool = False,
    ) -> bool:
        if not self._raw_can:
            return False
        return self._send(
            b"C", (t_ns, channel, frame_id, bytes(data).hex(), is_rx, extended), "can"
        )

    def log(
        self,
        level: int | str,
        message: str,
        name: str = "titan_daemon",
        *,
        t_ns: int | None = None,
        file: str = "",
        line: int = 0,
    ) -> bool:
        t = time.time_ns() if t_ns is None else t_ns
        return self._send(
            b"L", (t, foxglove_log_level(level), str(message), name, file, line), "logs"
        )

    def flush(self, timeout: float = 5.0) -> bool:
        """Write, flush and fsync everything sent so far; wait for the child's answer."""
        if not self._running:
            return False
        import select

        deadline = time.monotonic() + timeout
        with self._lock:
            self._token += 1
            token = self._token
            sock = self._sock
            assert sock is not None
            while True:  # unlike the producer calls, a flush waits for room
                try:
                    sock.send(b"F" + encode_json([token]))
                    break
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return False
                    select.select([], [sock], [], left)
                except OSError:
                    return False
            return self._await_status(token, max(0.0, deadline - time.monotonic()))

    # ----------------------------------------------------------------- answers

    @staticmethod
    def _recv(sock: socket.socket) -> tuple[bytes, dict[str, Any]]:
        data = sock.recv(_RECV_MAX)
        if not data:
            raise EOFError("the recorder process closed its socket")
        return data[:1], _loads(data[1:]) if len(data) > 1 else {}

    def _take_status(self, body: dict[str, Any]) -> None:
        self._status = body.get("status", self._status)
        self._files = [Path(p) for p in body.get("files", [])] or self._files

    def _poll(self) -> None:
        """Take every status the child sent (non-blocking)."""
        sock = self._sock
        if sock is None:
            return
        while True:
            try:
                kind, body = self._recv(sock)
            except (BlockingIOError, OSError, EOFError):
                return
            if kind == b"T":
                self._take_status(body)

    def _await_status(self, token: int, timeout: float) -> bool:
        sock = self._sock
        assert sock is not None
        deadline = time.monotonic() + timeout
        while True:
            try:
                kind, body = self._recv(sock)
            except BlockingIOError:
                if time.monotonic() >= deadline or self._proc.poll() is not None:  # type: ignore[union-attr]
                    return False
                time.sleep(0.002)
                continue
            except (OSError, EOFError):
                return False
            if kind == b"T":
                self._take_status(body)
                if body.get("token") == token:
                    return True

    # ----------------------------------------------------------------- observers

    @property
    def writer_alive(self) -> bool:
        """False if the child was started and has exited while running."""
        return not self._running or (self._proc is not None and self._proc.poll() is None)

    @property
    def dropped(self) -> int:
        """Items dropped here (socket full) and in the child (its Recorder's drops)."""
        if self._lock.acquire(blocking=False):
            try:
                self._poll()
            finally:
                self._lock.release()
        return sum(self._dropped.values()) + int(self._status.get("dropped", 0))

    @property
    def files(self) -> list[Path]:
        return list(self._files)

    def stats(self) -> dict[str, Any]:
        """The child's Recorder.stats() as last reported, with this side's drops."""
        with self._lock:
            self._poll()
        st = dict(self._status)
        st["enabled"] = self.enabled
        st["running"] = self._running
        st["process"] = True
        st["dropped_socket"] = dict(self._dropped)
        st["dropped"] = int(st.get("dropped", 0)) + sum(self._dropped.values())
        return st


# --------------------------------------------------------------------------- the child


def _lower_priority() -> None:
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def main(argv: list[str] | None = None) -> int:
    import signal
    import tomllib

    from titan_daemon.config import ConfigError, parse_config
    from titan_daemon.recording.writer import Recorder

    p = argparse.ArgumentParser(prog="python -m titan_daemon.recording.process")
    p.add_argument("--fd", type=int, required=True)
    args = p.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)  # the daemon closes us (module doc)
    _lower_priority()
    sock = socket.socket(fileno=args.fd)

    def say(kind: bytes, obj: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            sock.send(kind + encode_json(obj))

    try:
        cfg = parse_config(tomllib.loads(sys.stdin.read()), "daemon config")
        rec = Recorder(cfg, synchronous=True)
        rec.start()
    except (ConfigError, RecorderError, OSError, ValueError, tomllib.TOMLDecodeError) as e:
        say(b"R", {"error": str(e)})
        return 2

    def status(**extra: Any) -> None:
        say(b"T", {"status": rec.stats(), "files": [str(f) for f in rec.files], **extra})

    say(b"R", {"status": rec.stats(), "files": [str(f) for f in rec.files]})
    flush_s = cfg.recorder.flush_s
    sock.settimeout(flush_s)
    next_flush = time.monotonic() + flush_s
    try:
        while True:
            try:
                data = sock.recv(_RECV_MAX)
            except TimeoutError:
                data = None
            if data == b"":  # the daemon is gone: finalize what we have
                break
            if data:
                kind, body = data[:1], data[1:]
                if kind == b"X":
                    break
                try:
                    obj = _loads(body)
                    if kind == b"S":
                        rec.record(obj[0], obj[1])
                    elif kind == b"L":
                        rec.log(obj[1], obj[2], obj[3], t_ns=obj[0], file=obj[4], line=obj[5])
                    elif kind == b"C":
                        t, ch, fid, hexdata, is_rx, ext = obj
                        rec.record_can(t, ch, fid, bytes.fromhex(hexdata), is_rx, extended=ext)
                    elif kind == b"F":
                        rec.flush()
                        next_flush = time.monotonic() + flush_s
                        status(token=obj[0])
                except (ValueError, TypeError, IndexError) as e:
                    rec.log("error", f"recorder process: bad item {kind!r}: {e}")
            if time.monotonic() >= next_flush:  # also when nothing arrives
                rec.flush()
                next_flush = time.monotonic() + flush_s
                status()
    finally:
        rec.close()
        status(final=True)
        sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
