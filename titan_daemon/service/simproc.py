"""The simulator of ``run --sim``: its own process, on a socket CAN transport.

Why a process. The plant (:class:`sim_bus.robot.SimRobot`) is Python around MuJoCo; run
in a thread of the daemon it shares the daemon's GIL. Measured on this 2-core machine
(``tests/bench/bench_service.py --sim-thread`` reproduces it): the simulator thread alone
takes ~25 % of a core idle, replies then come 0.4-1.5 ms after the commands, joints miss
5 consecutive replies now and then (a fault), and the control period's p99 error is
0.6-1 ms (30-50 % of 2 ms) even with telemetry and recording off. In its own process the
plant has its own interpreter and core, and waits for frames on sockets instead of
polling, so the daemon's only simulator cost is the frames.

Transport. One ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair per CAN channel (reliable,
ordered, one datagram per frame, the frame laid out like SocketCAN's ``struct can_frame``
plus a timestamp: ``can_id`` with the EFF/RTR/ERR flags, dlc, 8 data bytes, a float64
time). :class:`IpcCanBus` is a python-can bus on one end: it has a file descriptor, so
the drivers' Notifier reads it on the asyncio loop exactly as it reads SocketCAN on the
robot, and a full socket buffer raises "Transmit buffer full" like ENOBUFS. The other
ends are inherited by the child, ``python -m titan_daemon.service.simproc``, which runs
``SimRobot(cfg, interface="titan-ipc", channels=["fd:N", ...]).run_realtime`` (the
interface name is registered with python-can by the package's ``can.interface`` entry
point).

Child protocol: the resolved config as TOML on stdin; fault specs as arguments
(``--fault``, ``sim_bus.faults.parse_fault_spec``; times are simulator seconds since the
child started); on stdout one JSON line ``{"ready": ...}`` when running and one
``{"end": ...}`` (the plant's final truth and counters) after SIGTERM. It dies with the
daemon (``PR_SET_PDEATHSIG``) and when its sockets close.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ctypes
import ctypes.util
import errno
import gc
import json
import os
import select
import signal
import socket
import struct
import sys
import time
from collections.abc import Sequence
from typing import Any

import can

__all__ = ["IPC_INTERFACE", "IpcCanBus", "SimProcess", "main"]

IPC_INTERFACE = "titan-ipc"
_FRAME = struct.Struct("<IB3x8sd")  # can_id | flags, dlc, pad, data, timestamp
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
_EFF_MASK = 0x1FFFFFFF
_SFF_MASK = 0x7FF
_PR_SET_PDEATHSIG = 1


def encode_frame(msg: can.Message) -> bytes:
    can_id = msg.arbitration_id & (_EFF_MASK if msg.is_extended_id else _SFF_MASK)
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:  # the error class bits are 29 bits wide
        can_id = (msg.arbitration_id & _EFF_MASK) | CAN_ERR_FLAG
        if msg.is_extended_id:
            can_id |= CAN_EFF_FLAG
    data = bytes(msg.data)
    return _FRAME.pack(can_id, len(data), data, msg.timestamp or time.time())


def decode_frame(buf: bytes, channel: Any = None) -> can.Message | None:
    """A frame from the socket, or None for a datagram of the wrong size."""
    if len(buf) != _FRAME.size:
        return None
    can_id, dlc, data, stamp = _FRAME.unpack(buf)
    err = bool(can_id & CAN_ERR_FLAG)
    ext = bool(can_id & CAN_EFF_FLAG)
    n = min(dlc, 8)
    return can.Message(
        timestamp=stamp,
        arbitration_id=can_id & (_EFF_MASK if ext or err else _SFF_MASK),
        is_extended_id=ext,
        is_remote_frame=bool(can_id & CAN_RTR_FLAG),
        is_error_frame=err,
        dlc=n,
        data=data[:n],
        channel=channel,
        is_rx=True,
    )


class IpcCanBus(can.BusABC):
    """python-can bus on one end of a ``SOCK_SEQPACKET`` socket pair (module doc).

    ``channel``: ``"fd:N"``, an open socket descriptor this bus takes over (and closes on
    :meth:`shutdown`). Never blocks on send: a full buffer raises
    :class:`can.CanOperationError` "Transmit buffer full" (errno ENOBUFS). Filters are
    python-can's, applied by :meth:`can.BusABC.recv`. Opened by name as
    ``can.Bus(interface="titan-ipc", channel="fd:N")`` (the package's entry point).
    """

    def __init__(self, channel: Any, can_filters: Any = None, **kwargs: Any) -> None:
        text = str(channel)
        if not text.startswith("fd:") or not text[3:].isdigit():
            raise can.CanInitializationError(f"titan-ipc channel must be 'fd:N', not {text!r}")
        self._sock = socket.socket(fileno=int(text[3:]))
        self._sock.setblocking(False)
        self.channel_info = f"titan-ipc {text}"
        self._channel = text
        super().__init__(channel=text, can_filters=can_filters, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self._sock
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                buf = sock.recv(64)
            except BlockingIOError:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None, False
                select.select([sock], [], [], left)
                continue
            except OSError as e:
                raise can.CanOperationError(f"titan-ipc receive: {e}", e.errno) from e
            if not buf:
                raise can.CanOperationError("titan-ipc: the other end closed", errno.ENETDOWN)
            msg = decode_frame(buf, self._channel)
            if msg is not None:
                return msg, False  # BusABC.recv applies the filters
            if deadline is not None and deadline <= time.monotonic():
                return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._sock.send(encode_frame(msg))
        except BlockingIOError:
            raise can.CanOperationError("Transmit buffer full", errno.ENOBUFS) from None
        except OSError as e:
            raise can.CanOperationError(f"titan-ipc send: {e}", e.errno) from e

    def shutdown(self) -> None:
        super().shutdown()
        with contextlib.suppress(OSError):
            self._sock.close()


# --------------------------------------------------------------------------- parent side


class SimProcess:
    """The simulator child of the daemon (module doc). ``cfg``: the daemon's config (the
    child gets it as TOML); ``faults``: fault specs."""

    def __init__(self, cfg: Any, faults: Sequence[str] = ()) -> None:
        self.cfg = cfg
        self.faults = list(faults)
        self.proc: asyncio.subprocess.Process | None = None
        self._socks: dict[str, socket.socket] = {}
        self.ready_info: dict[str, Any] = {}
        self.end_info: dict[str, Any] = {}
        self.returncode: int | None = None

    async def start(self) -> None:
        """Spawn the child (returns at once; :meth:`wait_ready` waits for it)."""
        from titan_daemon.config import to_toml

        child_fds = []
        for name in self.cfg.can.channels:
            ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            # Room for bursts: the frames of ~100 control periods.
            for s in (ours, theirs):
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._socks[name] = ours
            child_fds.append(theirs)
        fds = [s.fileno() for s in child_fds]
        args = [
            sys.executable,
            "-m",
            "titan_daemon.service.simproc",
            "--fds",
            ",".join(map(str, fds)),
        ]
        for f in self.faults:
            args += ["--fault", f]
        try:
            self.proc = await asyncio.create_subprocess_exec(
                *args,
                stdin=asyncio.subprocess.PIPE,
                stdout=asyncio.subprocess.PIPE,
                pass_fds=fds,
                # Its own session: a terminal's Ctrl-C (SIGINT to the foreground process
                # group) must reach only the daemon, which then stops the robot with
                # the plant still running, and stops the plant last.
                start_new_session=True,
            )
        finally:
            for s in child_fds:
                s.close()
        assert self.proc.stdin is not None
        self.proc.stdin.write(to_toml(self.cfg).encode())
        await self.proc.stdin.drain()
        self.proc.stdin.close()

    async def wait_ready(self, timeout: float = 30.0) -> dict[str, Any]:
        """The child's ready line; raises RuntimeError with its error when it failed."""
        assert self.proc is not None and self.proc.stdout is not None
        try:
            line = await asyncio.wait_for(self.proc.stdout.readline(), timeout)
        except TimeoutError:
            raise RuntimeError(f"the simulator did not start within {timeout:g} s") from None
        if not line:
            rc = await self.proc.wait()
            raise RuntimeError(f"the simulator exited at start with status {rc}")
        info = json.loads(line)
        if "error" in info:
            raise ValueError(info["error"])
        self.ready_info = info
        return info

    def bus_factory(self, _interface: str, channel: str, _filters: Any) -> IpcCanBus:
        """BusManager factory: a bus on a duplicate of our end of ``channel`` (so that a
        reopen after a fault gets a fresh object on the same link)."""
        return IpcCanBus(f"fd:{os.dup(self._socks[channel].fileno())}")

    async def wait(self) -> int:
        assert self.proc is not None
        self.returncode = await self.proc.wait()
        return self.returncode

    async def stop(self, timeout: float = 5.0) -> dict[str, Any]:
        """SIGTERM the child, read its end line, reap it (kill after ``timeout``)."""
        proc = self.proc
        if proc is None:
            return {}
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        try:
            out = await asyncio.wait_for(proc.stdout.read(), timeout) if proc.stdout else b""
            await asyncio.wait_for(proc.wait(), timeout)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()
            out = b""
        self.returncode = proc.returncode
        for line in out.decode(errors="replace").splitlines():
            with contextlib.suppress(ValueError):
                d = json.loads(line)
                if isinstance(d, dict) and d.get("end"):
                    self.end_info = d
        for s in self._socks.values():
            s.close()
        self._socks.clear()
        return self.end_info


# --------------------------------------------------------------------------- child side


def _die_with_parent() -> None:
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def main(argv: Sequence[str] | None = None) -> int:
    """The child: ``python -m titan_daemon.service.simproc --fds A,B,C,D [--fault SPEC]``
    with the config as TOML on stdin."""
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the daemon died before the line above
        return 1
    p = argparse.ArgumentParser(prog="titan_daemon.service.simproc")
    p.add_argument("--fds", required=True)
    p.add_argument("--fault", action="append", default=[])
    args = p.parse_args(argv)

    import tomllib

    from sim_bus import StopRequest
    from sim_bus.faults import parse_fault_spec
    from sim_bus.robot import SimRobot
    from titan_daemon.config import ConfigError, parse_config
    from titan_daemon.service.timing import setup_realtime

    def say(obj: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    try:
        cfg = parse_config(tomllib.loads(sys.stdin.read()), "daemon config")
        fds = [int(x) for x in args.fds.split(",")]
        faults = [parse_fault_spec(s) for s in args.fault]
    except (ConfigError, ValueError, tomllib.TOMLDecodeError) as e:
        say({"error": str(e)})
        return 2
    # The plant stands for the actuators' own controllers: as real-time as the daemon.
    rt = setup_realtime(cfg.service.sched_fifo_priority, False, 0.005)
    sim = SimRobot(cfg, interface=IPC_INTERFACE, channels=[f"fd:{fd}" for fd in fds])
    try:
        try:
            for target, fields, start, duration in faults:
                sim.schedule_fault(target, fields, start, duration)
        except ValueError as e:
            say({"error": f"--sim-fault: {e}"})
            return 2
        gc.collect()
        gc.freeze()  # no full collection over MuJoCo's and the model's objects mid-run
        stop = StopRequest()  # not an Event: PDEATHSIG comes once per dying daemon thread
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, stop.set)
        tr = sim.truth()
        say(
            {
                "ready": True,
                "pid": os.getpid(),
                "body_pos_m": tr.body_pos_m.tolist(),
                "realtime": rt.as_dict(),
            }
        )
        sim.run_realtime(stop, out=None)
        tr = sim.truth()
        say(
            {
                "end": True,
                "t_s": sim.t_s,
                "body_pos_m": tr.body_pos_m.tolist(),
                "body_rpy_rad": tr.body_rpy_rad.tolist(),
                "counters": dict(sim.counters),
            }
        )
    finally:
        sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
