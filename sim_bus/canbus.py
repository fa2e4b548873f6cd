"""The simulator's end of each CAN channel (python-can), with a batch path in process.

In process (config interface ``virtual``) the ends are this project's python-can
interface ``titan-virtual`` (:mod:`sim_bus.vbus`): a frame sent is in every other end's
receive queue when ``send()`` returns, so lockstep needs no thread and no timing. The
simulator hands its frames over in one batch per channel and period
(:meth:`SimEnd.deliver`, one lock per receiver) and takes its received frames in one
(:meth:`SimEnd.drain`); each frame is built directly as the received message (the fields
``can.Message`` sets, without its argument handling), since this runs for every frame.
Every frame still crosses the channel, in order. Other interfaces (socketcan, titan-ipc)
use plain ``send``/``recv``.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence

import can

from .vbus import VIRTUAL_INTERFACE, VirtualEnd

__all__ = ["IN_PROCESS", "SimEnd", "open_ends", "unique_virtual_channels"]

IN_PROCESS = frozenset({"virtual", VIRTUAL_INTERFACE})
"""Interface names that mean the in-process channels of :mod:`sim_bus.vbus`."""

_instances = itertools.count()
_Message = can.Message
_new_message = object.__new__


def unique_virtual_channels(names: Sequence[str]) -> dict[str, str]:
    """Virtual channel names, unique per call (process id + counter), so that simulators
    running in parallel in one process never see each other's frames."""
    n = next(_instances)
    return {name: f"titan-sim-{os.getpid()}-{n}-{name}" for name in names}


class SimEnd:
    """One channel as the emulated nodes see it.

    ``name`` is the config channel name (can0...), ``channel`` the python-can one.
    :meth:`drain` returns every frame waiting (never blocks); :meth:`send` transmits
    one standard-id frame and returns False if it could not be delivered (counted by
    the caller, never raised).
    """

    def __init__(self, name: str, bus: can.BusABC, channel: str) -> None:
        self.name = name
        self.bus = bus
        self.channel = channel
        self._virtual = isinstance(bus, VirtualEnd)
        self.send_errors = 0
        self.recv_errors = 0
        self._out: list[can.Message] = []

    def drain(self) -> list[can.Message]:
        bus = self.bus
        if self._virtual:
            return bus.drain()
        out = []
        while True:
            try:
                msg = bus.recv(0.0)
            except can.CanError:
                self.recv_errors += 1  # a failing interface reads as silence
                break
            if msg is None:
                break
            out.append(msg)
        return out

    def send(
        self, arbitration_id: int, data: bytes, timestamp: float, *, error_frame: bool = False
    ) -> bool:
        """Transmit one frame. In process the frame is queued for :meth:`deliver`
        (one lock per receiver and batch); elsewhere it is sent at once."""
        if self._virtual:
            self._out.append(
                _rx_message(timestamp, arbitration_id, data, self.channel, error_frame)
            )
            return True
        msg = can.Message(
            arbitration_id=arbitration_id,
            is_extended_id=False,
            is_error_frame=error_frame,
            data=data,
        )
        try:
            self.bus.send(msg, timeout=0.0)
        except can.CanError:
            self.send_errors += 1
            return False
        return True

    def send_many(self, arbitration_id: int, datas: list[bytes], timestamp: float) -> int:
        """Transmit several standard-id data frames with the same id and timestamp, in
        order; returns how many went out (the others are counted in send_errors)."""
        if self._virtual:
            channel = self.channel
            append = self._out.append
            for d in datas:  # _rx_message inlined: this runs for every reply
                m = _new_message(_Message)
                m.timestamp = timestamp
                m.arbitration_id = arbitration_id
                m.is_extended_id = False
                m.is_remote_frame = False
                m.is_error_frame = False
                m.channel = channel
                m.data = d = bytearray(d)
                m.dlc = len(d)
                m.is_fd = False
                m.is_rx = True
                m.bitrate_switch = False
                m.error_state_indicator = False
                append(m)
            return len(datas)
        sent = 0
        for d in datas:
            sent += self.send(arbitration_id, d, timestamp)
        return sent

    def send_frames(self, frames: list[tuple[int, bytes]], timestamp: float) -> int:
        """Transmit standard-id data frames ``(arbitration_id, data)`` in order with one
        timestamp; returns how many went out (the others are counted in send_errors)."""
        if self._virtual:
            channel = self.channel
            self._out.extend([_rx_message(timestamp, a, d, channel) for a, d in frames])
            return len(frames)
        sent = 0
        for a, d in frames:
            sent += self.send(a, d, timestamp)
        return sent

    def deliver(self) -> int:
        """Hand the frames queued by :meth:`send` to every other end of the channel (one
        batch each). Returns the number of frames some receiver refused (its bounded
        queue was full), also counted in send_errors."""
        out = self._out
        if not out:
            return 0
        self._out = []
        lost = self.bus.send_batch(out)
        self.send_errors += lost
        return lost

    def fileno(self) -> int:
        try:
            return self.bus.fileno()
        except (NotImplementedError, AttributeError):
            return -1

    def shutdown(self) -> None:
        self.bus.shutdown()


def _rx_message(
    timestamp: float, arbitration_id: int, data: bytes, channel: str, error_frame: bool = False
) -> can.Message:
    """The message an in-process receiver gets: what ``can.Message(timestamp=...,
    arbitration_id=..., is_extended_id=False, is_error_frame=..., channel=..., data=...)``
    builds (is_rx True, dlc = len(data), data a bytearray), without its argument
    handling: a third of the cost, and this runs for every frame the simulator sends."""
    m = _new_message(_Message)
    m.timestamp = timestamp
    m.arbitration_id = arbitration_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = error_frame
    m.channel = channel
    m.data = data = bytearray(data)
    m.dlc = len(data)
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


def open_ends(
    interface: str, mapping: dict[str, str], filters: dict[str, list[dict]] | None = None
) -> list[SimEnd]:
    """Open one python-can bus per config channel (``mapping``: config name -> channel);
    ``virtual`` opens ``titan-virtual`` ends. ``filters`` (per config name) are python-can
    filters for the received frames."""
    ends = []
    try:
        for name, channel in mapping.items():
            kw: dict = {"interface": interface, "channel": channel, "ignore_config": True}
            if filters and filters.get(name):
                kw["can_filters"] = filters[name]
            if interface in IN_PROCESS:
                kw["interface"] = VIRTUAL_INTERFACE
                kw["preserve_timestamps"] = True
            ends.append(SimEnd(name, can.Bus(**kw), channel))
    except Exception:
        for e in ends:
            e.shutdown()
        raise
    return ends
