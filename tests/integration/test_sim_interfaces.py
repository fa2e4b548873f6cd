"""The simulator's CAN transports as python-can interfaces, opened by name through the
package's ``can.interface`` entry points: ``titan-virtual`` and ``titan-ipc``."""

from __future__ import annotations

import importlib.metadata
import socket
import threading
import time

import can
import pytest

from sim_bus.canbus import SimEnd, open_ends, unique_virtual_channels
from sim_bus.vbus import VIRTUAL_INTERFACE, VirtualEnd, channels_open
from titan_daemon.service.simproc import IPC_INTERFACE, IpcCanBus

_ONLY_0X10 = [{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}]


def _bus(channel: str, **kw) -> can.BusABC:
    return can.Bus(interface=VIRTUAL_INTERFACE, channel=channel, ignore_config=True, **kw)


def _msg(arb: int, data: bytes = b"", **kw) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=kw.pop("ext", False), **kw)


@pytest.fixture
def channel() -> str:
    return unique_virtual_channels(["t"])["t"]


def test_the_entry_points_name_our_classes():
    eps = {ep.name: ep for ep in importlib.metadata.entry_points(group="can.interface")}
    assert eps[VIRTUAL_INTERFACE].load() is VirtualEnd
    assert eps[IPC_INTERFACE].load() is IpcCanBus


def test_virtual_by_name_delivers_in_order_to_every_other_end(channel):
    a, b, c = _bus(channel), _bus(channel), _bus(channel, receive_own_messages=True)
    try:
        assert isinstance(a, VirtualEnd)
        sent = [_msg(0x100 + i, bytes([i] * (i % 9)), timestamp=7.0) for i in range(50)]
        for m in sent:
            a.send(m)
        c.send(_msg(0x7FF, b"own"))
        assert a.recv(0.0).arbitration_id == 0x7FF  # c's frame; a never hears itself
        assert a.recv(0.0) is None
        for rx in (b, c):
            got = [rx.recv(0.0) for _ in sent]
            assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
                (m.arbitration_id, bytes(m.data)) for m in sent
            ]
            assert all(m.is_rx and m.channel == channel for m in got)
            assert all(g is not s for g, s in zip(got, sent, strict=True))
            assert got[0].timestamp != 7.0  # not preserve_timestamps: the wall clock
        own = c.recv(0.0)
        assert own.arbitration_id == 0x7FF and not own.is_rx
        assert b.recv(0.0).arbitration_id == 0x7FF and b.recv(0.0) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()
    assert channel not in channels_open()


def test_virtual_filters_on_recv_and_on_drain(channel):
    tx = _bus(channel, preserve_timestamps=True)
    rx = _bus(channel, can_filters=_ONLY_0X10)
    try:
        for arb, ext in [(0x11, False), (0x10, True), (0x10, False), (0x12, False), (0x10, False)]:
            tx.send(_msg(arb, bytes([arb]), ext=ext, timestamp=1.5))
        got = rx.drain()  # every match, in order, also behind frames filtered out
        assert [(m.arbitration_id, m.is_extended_id) for m in got] == [(0x10, False)] * 2
        assert got[0].timestamp == 1.5 and not rx.queue.queue
        tx.send(_msg(0x11))
        tx.send(_msg(0x10, b"y"))
        assert rx.recv(0.5).data == b"y"  # 0x11 filtered out
        rx.set_filters(None)
        tx.send(_msg(0x11))
        assert rx.recv(0.0).arbitration_id == 0x11
    finally:
        tx.shutdown()
        rx.shutdown()


def test_virtual_bounded_queue_refuses_and_a_closed_end_raises(channel):
    tx, rx = _bus(channel), _bus(channel, rx_queue_size=2)
    tx.send(_msg(1))
    tx.send(_msg(2))
    with pytest.raises(can.CanOperationError, match="one or more recipients"):
        tx.send(_msg(3))
    assert [m.arbitration_id for m in rx.drain()] == [1, 2]
    batch = [_msg(i) for i in range(5)]
    assert tx.send_batch(batch) == 3
    assert rx.drain() == batch[:2]
    rx.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        rx.recv(0.0)
    tx.send(_msg(4))  # nobody else on the channel: nothing to refuse
    tx.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        tx.send(_msg(5))


@pytest.mark.timeout(10)
def test_virtual_recv_waits_for_a_frame_from_another_thread(channel):
    tx, rx = _bus(channel), _bus(channel)
    try:
        t0 = time.monotonic()
        assert rx.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.04
        timer = threading.Timer(0.05, tx.send_batch, args=([_msg(0x42)],))
        timer.start()
        t0 = time.monotonic()
        got = rx.recv(5.0)
        timer.join()
        assert got is not None and got.arbitration_id == 0x42
        assert time.monotonic() - t0 < 2.0  # woken by the put, not by the timeout
    finally:
        tx.shutdown()
        rx.shutdown()


def test_sim_end_batches_reach_every_host_end_in_order(channel):
    (end,) = open_ends("virtual", {"can0": channel})
    hosts = [_bus(channel), _bus(channel)]
    try:
        assert isinstance(end, SimEnd) and isinstance(end.bus, VirtualEnd)
        assert end.send_many(0x0, [bytes([i]) * 6 for i in range(12)], 0.25) == 12
        assert end.send_frames([(0x50, b"a"), (0x51, b"b")], 0.25) == 2
        assert not hosts[0].queue.queue  # nothing crosses before deliver()
        assert end.deliver() == 0
        lists = [h.drain() for h in hosts]
        for got in lists:
            assert [bytes(m.data) for m in got] == [bytes([i]) * 6 for i in range(12)] + [
                b"a",
                b"b",
            ]
            assert all(m.timestamp == 0.25 and m.is_rx and m.channel == channel for m in got)
        assert all(a is not b for a, b in zip(*lists, strict=True))
        hosts[1].send(_msg(0x7, b"cmd"))
        assert [bytes(m.data) for m in end.drain()] == [b"cmd"]
        assert end.drain() == []
    finally:
        for h in hosts:
            h.shutdown()
        end.shutdown()


@pytest.mark.timeout(10)
def test_ipc_by_name_filters_as_before():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    tx = can.Bus(interface=IPC_INTERFACE, channel=f"fd:{a.detach()}", ignore_config=True)
    rx_channel = f"fd:{b.detach()}"
    rx = can.Bus(
        interface=IPC_INTERFACE,
        channel=rx_channel,
        ignore_config=True,
        can_filters=_ONLY_0X10,
    )
    try:
        assert isinstance(tx, IpcCanBus) and isinstance(rx, IpcCanBus)
        for arb, ext in [(0x11, False), (0x10, True), (0x10, False)]:
            tx.send(_msg(arb, bytes([arb]), ext=ext))
        got = rx.recv(1.0)  # the two frames before it are read and filtered out
        assert (got.arbitration_id, got.is_extended_id, got.channel) == (0x10, False, rx_channel)
        tx.send(_msg(0x12))
        assert rx.recv(0.0) is None  # one frame filtered out, nothing more waiting
        tx.send(_msg(0x10, b"z"))
        assert rx.recv(0.0).data == b"z"
    finally:
        tx.shutdown()
        rx.shutdown()
    with pytest.raises(can.CanInitializationError, match="fd:N"):
        can.Bus(interface=IPC_INTERFACE, channel="can0", ignore_config=True)
