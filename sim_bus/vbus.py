"""The simulator's in-process CAN channels: a python-can interface of this project.

``can.Bus(interface="titan-virtual", channel=NAME)`` (registered through the package's
``can.interface`` entry point) opens one end of the channel NAME in this process: a
frame one end sends is put, in order, into the receive queue of every other end of
that channel, synchronously inside ``send()``, as python-can's ``virtual`` interface
does. So in lockstep every frame sent before :meth:`sim_bus.robot.SimRobot.advance`
is waiting for the simulator when it runs, and its replies are waiting for the
controller when it returns: no thread, no timing, deterministic.

Why not python-can's ``virtual``: handing frames over in batches (one lock per batch and
receiver, a waiting reader woken only if there is one) needs the receive queues to be
ours. A :class:`RxQueue` is a deque behind a lock of its own; :meth:`VirtualEnd.send_batch`
and :meth:`VirtualEnd.drain` are the batch hand-over the simulator uses every period.
Ends of this interface see only each other, not python-can ``virtual`` buses.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import can

__all__ = ["VIRTUAL_INTERFACE", "RxQueue", "VirtualEnd", "channels_open"]

VIRTUAL_INTERFACE = "titan-virtual"

_Message = can.Message
_new_message = object.__new__

# channel name -> the receive queues of its open ends (a tuple, replaced on open/close,
# so that a sender iterates a snapshot while another thread opens or closes an end)
_channels: dict[Any, tuple[RxQueue, ...]] = {}
_channels_lock = threading.Lock()


class RxQueue:
    """The receive queue of one end: FIFO, filled by senders, read by one reader.

    ``maxsize`` 0 is unbounded; otherwise frames beyond it are refused (counted by
    :meth:`put`, never waited for). ``queue`` is the deque itself (read it only from the
    end's single reader).
    """

    __slots__ = ("_lock", "_ready", "_waiting", "maxsize", "queue")

    def __init__(self, maxsize: int = 0) -> None:
        self.queue: deque[can.Message] = deque()
        self.maxsize = max(0, int(maxsize))
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._waiting = 0  # readers blocked in get(): notify only then (a notify costs ~1 us)

    def put(self, msgs: Sequence[can.Message]) -> int:
        """Append msgs in order under one lock; returns how many did not fit."""
        lost = 0
        with self._lock:
            dq = self.queue
            if self.maxsize:
                room = max(0, self.maxsize - len(dq))
                if room < len(msgs):
                    lost = len(msgs) - room
                    msgs = msgs[:room]
            dq.extend(msgs)
            if self._waiting:
                self._ready.notify_all()
        return lost

    def get(self, timeout: float | None) -> can.Message | None:
        """The oldest frame, waiting up to ``timeout`` s for one (None: forever)."""
        dq = self.queue
        if dq:
            return dq.popleft()
        if timeout is not None and timeout <= 0:
            return None
        with self._lock:
            self._waiting += 1  # before looking at dq: a put after this notifies
            try:
                deadline = None if timeout is None else time.monotonic() + timeout
                while not dq:
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        return None
                    self._ready.wait(left)
                return dq.popleft()
            finally:
                self._waiting -= 1

    def drain(self) -> list[can.Message]:
        """Every frame waiting, oldest first, and the queue empty (never blocks)."""
        if not self.queue:
            return []
        with self._lock:
            msgs = list(self.queue)
            self.queue.clear()
        return msgs


class VirtualEnd(can.BusABC):
    """One end of an in-process channel (module doc); python-can interface
    ``titan-virtual``.

    ``channel``: any hashable name; ends with the same name hear each other.
    ``receive_own_messages``, ``preserve_timestamps`` (else a sent frame gets the wall
    clock, ``time.time()`` [s]) and ``rx_queue_size`` (0: unbounded) mean what they
    mean for python-can's ``virtual``; a full receiver makes :meth:`send` raise
    :class:`can.CanOperationError` at once (never waits). Filters are python-can's,
    applied by :meth:`can.BusABC.recv`.
    """

    def __init__(
        self,
        channel: Any = "channel-0",
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        rx_queue_size: int = 0,
        **kwargs: Any,
    ) -> None:
        self.channel_id = channel
        self.channel_info = f"titan-virtual channel {channel}"
        self.receive_own_messages = bool(receive_own_messages)
        self.preserve_timestamps = bool(preserve_timestamps)
        self.queue = RxQueue(rx_queue_size)
        self._open = True
        with _channels_lock:
            _channels[channel] = (*_channels.get(channel, ()), self.queue)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    @property
    def channel(self) -> tuple[RxQueue, ...]:
        """The receive queues of every open end of this channel, this one's included."""
        return _channels.get(self.channel_id, ())

    def _ensure_open(self) -> None:
        """Raise :class:`can.CanOperationError` once shut down."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._ensure_open()
        return self.queue.get(timeout), False  # BusABC.recv applies the filters

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a copy of msg into every other end's queue (and ours with
        ``receive_own_messages``). ``timeout`` is accepted and unused: never waits."""
        self._ensure_open()
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        own = self.queue
        lost = 0
        for q in self.channel:
            if q is own and not self.receive_own_messages:
                continue
            lost += q.put((_copy(msg, stamp, self.channel_id, q is not own),))
        if lost:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def send_batch(self, msgs: list[can.Message]) -> int:
        """Hand msgs, built as received frames (``is_rx``, ``channel``, ``timestamp``
        set by the caller), to every other end in order, one lock per receiver; the
        first receiver gets the objects themselves. Returns the frames some receiver
        refused (bounded queue full)."""
        self._ensure_open()
        own = self.queue
        lost = 0
        first = True
        for q in self.channel:
            if q is own:
                continue
            lost += q.put(msgs if first else [_copy(m, m.timestamp, m.channel, True) for m in msgs])
            first = False
        return lost

    def drain(self) -> list[can.Message]:
        """Every received frame waiting that passes the filters, oldest first (never
        blocks)."""
        self._ensure_open()
        if self.filters is None:
            return self.queue.drain()
        out = []
        pending = self.queue.queue
        while pending:  # recv(0) takes one frame and applies BusABC's filters to it
            msg = self.recv(0.0)
            if msg is not None:
                out.append(msg)
        return out

    def shutdown(self) -> None:
        super().shutdown()
        if self._open:
            self._open = False
            with _channels_lock:
                rest = tuple(q for q in _channels.get(self.channel_id, ()) if q is not self.queue)
                if rest:
                    _channels[self.channel_id] = rest
                else:
                    _channels.pop(self.channel_id, None)


def channels_open() -> list[Any]:
    """Names of the channels with at least one open end (for tests and diagnostics)."""
    with _channels_lock:
        return list(_channels)


def _copy(m: can.Message, timestamp: float, channel: Any, is_rx: bool) -> can.Message:
    """An independent copy of m (its own data bytearray) with timestamp, channel and
    direction replaced; the fields ``can.Message`` has, without its argument checks."""
    c = _new_message(_Message)
    c.timestamp = timestamp
    c.arbitration_id = m.arbitration_id
    c.is_extended_id = m.is_extended_id
    c.is_remote_frame = m.is_remote_frame
    c.is_error_frame = m.is_error_frame
    c.channel = channel
    c.data = bytearray(m.data)
    c.dlc = m.dlc
    c.is_fd = m.is_fd
    c.is_rx = is_rx
    c.bitrate_switch = m.bitrate_switch
    c.error_state_indicator = m.error_state_indicator
    return c
