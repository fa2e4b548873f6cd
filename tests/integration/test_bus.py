"""The bus layer: frame classification, error frames, send errors, reopen on faults and
silence, bus load. On python-can's virtual interface (or vcan, see drivers_fixtures)."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import itertools
import random

import can
import pytest

from drivers.bus import (
    BUS_OFF,
    ERROR_ACTIVE,
    ERROR_PASSIVE,
    ERROR_WARNING,
    BusManager,
    EventLog,
    decode_error_frame,
    frame_bits,
)
from drivers.joint_bus import JointTarget
from tests.support.drivers_fixtures import (
    FaultInjector,
    Rig,
    cycle_until_complete,
    make_config,
    wait_for,
)

# ----------------------------------------------------------------- frame bits


def _crc15(bits: list[int]) -> list[int]:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [(crc >> (14 - i)) & 1 for i in range(15)]


def _stuffed_length(can_id: int, data: bytes) -> int:
    """Bit-exact length of a standard data frame on the wire, with its real stuffing."""
    bits = [0] + [(can_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]
    bits += [(len(data) >> (3 - i)) & 1 for i in range(4)]
    for byte in data:
        bits += [(byte >> (7 - i)) & 1 for i in range(8)]
    bits += _crc15(bits)
    out, run, last = 0, 0, None
    for b in bits:
        out += 1
        run = run + 1 if b == last else 1
        last = b
        if run == 5:  # a stuff bit of the opposite level starts a new run
            out += 1
            last, run = 1 - b, 1
    return out + 13


def test_frame_bits_literature_values_and_bound_real_stuffing():
    # Davis, Burns, Bril, Lukkien (2007): 135 bits for 8 data bytes (standard id),
    # 160 bits extended; 55 bits for an empty standard frame.
    assert frame_bits(8) == 135 and frame_bits(8, extended=True) == 160 and frame_bits(0) == 55
    rnd = random.Random(1)
    worst = {}
    for _ in range(3000):
        n = rnd.randrange(9)
        pattern = rnd.choice([0x00, 0xFF, None])
        data = bytes(pattern if pattern is not None else rnd.randrange(256) for _ in range(n))
        length = _stuffed_length(rnd.choice([0, 1, 0x7FF, rnd.randrange(0x800)]), data)
        assert length <= frame_bits(n), (n, data.hex(), length)
        worst[n] = max(worst.get(n, 0), length)
    assert all(worst[n] >= 47 + 8 * n for n in worst)  # never below the unstuffed length


# ----------------------------------------------------------------- unit pieces


def test_error_frame_decoding_follows_linux_can_error_h():
    def ef(cls: int, d1: int = 0, tx: int = 0, rx: int = 0) -> can.Message:
        return can.Message(
            is_error_frame=True,
            arbitration_id=cls,
            is_extended_id=False,
            data=bytes([0, d1, 0, 0, 0, 0, tx, rx]),
        )

    assert decode_error_frame(ef(0x40)).state == BUS_OFF
    assert decode_error_frame(ef(0x100)).state == ERROR_ACTIVE
    info = decode_error_frame(ef(0x04, 0x20, 130, 7))
    assert info.state == ERROR_PASSIVE and "tx_passive" in info.controller
    assert (info.tx_errors, info.rx_errors) == (130, 7)
    assert decode_error_frame(ef(0x04, 0x04)).state == ERROR_WARNING
    assert decode_error_frame(ef(0x04, 0x40)).state == ERROR_ACTIVE
    assert decode_error_frame(ef(0x20)).classes == ("ack_error",)
    assert decode_error_frame(ef(0x80 | 0x08)).classes == ("protocol_violation", "bus_error")


def test_event_log_rate_limits_and_bounds():
    t = [0.0]
    got = []
    log = EventLog(lambda: t[0], maxlen=3, min_interval_s=1.0, callback=got.append)
    for _ in range(5):
        log.emit("silent", "can0", "x")
    t[0] = 1.5
    log.emit("silent", "can0", "y")
    log.emit("silent", "can1", "z")
    ev = log.drain()
    assert [e.detail for e in ev] == ["x", "y", "z"]
    assert ev[1].suppressed == 4 and log.total == 7 and log.counts["silent"] == 7
    assert got == ev and log.drain() == []
    for k in range(5):
        log.emit(f"k{k}", "can0")
    assert len(log.peek()) == 3 and log.dropped == 2


# ----------------------------------------------------------------- on the bus


def _manager(**kw) -> tuple[BusManager, FaultInjector]:
    cfg = make_config(reopen_backoff_s=(0.02, 0.05), silent_after_s=0.05)
    faults = FaultInjector()
    return BusManager(cfg.can, bus_factory=faults.factory, supervise_interval_s=0.005, **kw), faults


def _open_peer(bm: BusManager, ch: str) -> can.BusABC:
    return can.Bus(channel=ch, interface=bm.config.interface, ignore_config=True)


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_frames_are_classified_counted_and_dropped():
    bm, _ = _manager()
    ch = bm.config.channels[1]
    got = []
    bm.register(ch, 0x000, 6, lambda m, t: got.append((bytes(m.data), t)))
    bm.register(ch, 0x101, 8, lambda m, t: 1 / 0)  # a buggy handler
    async with bm:
        peer = _open_peer(bm, ch)
        try:
            frames = [
                can.Message(arbitration_id=0x000, data=bytes(range(6)), is_extended_id=False),
                can.Message(arbitration_id=0x555, data=bytes(6), is_extended_id=False),
                can.Message(arbitration_id=0x000, data=bytes(6), is_extended_id=True),
                can.Message(arbitration_id=0x000, data=bytes(5), is_extended_id=False),
                can.Message(
                    arbitration_id=0x000, is_remote_frame=True, dlc=6, is_extended_id=False
                ),
                can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False),
                can.Message(arbitration_id=0x000, data=bytes([9] * 6), is_extended_id=False),
            ]
            for f in frames:
                peer.send(f)
            c = bm.channel(ch)
            filtered = c.kernel_filters  # socketcan: unknown and extended ids never arrive
            assert await wait_for(
                lambda: (
                    c.c.wrong_length == 1
                    and len(got) == 2
                    and c.c.handler_error == 1
                    and c.c.remote_frame == 1
                )
            )
            d = c.diagnostics()
            assert d["unknown_id"] == (0 if filtered else 1)
            assert d["extended_id"] == (0 if filtered else 1)
            assert [g[0] for g in got] == [bytes(range(6)), bytes([9] * 6)]
            assert got[0][1] <= got[1][1]  # receive times from the manager's clock
            assert d["state"] == "up" and bm.events.counts["handler_error"] == 1
        finally:
            peer.shutdown()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_error_frames_update_counters_and_error_state():
    bm, _ = _manager()
    ch = bm.config.channels[0]
    async with bm:
        peer = _open_peer(bm, ch)
        c = bm.channel(ch)

        def ef(cls: int, d1: int = 0) -> can.Message:
            return can.Message(
                is_error_frame=True,
                arbitration_id=cls,
                is_extended_id=False,
                data=bytes([0, d1, 0, 0, 0, 0, 97, 3]),
            )

        try:
            peer.send(ef(0x04, 0x08))  # tx warning
            assert await wait_for(lambda: c.error_state == ERROR_WARNING)
            peer.send(ef(0x04, 0x20))  # tx passive
            assert await wait_for(lambda: c.error_state == ERROR_PASSIVE)
            assert (c.tx_error_counter, c.rx_error_counter) == (97, 3)
            peer.send(ef(0x20))  # no ACK
            peer.send(ef(0x40))  # bus-off
            assert await wait_for(lambda: c.error_state == BUS_OFF)
            peer.send(ef(0x100))  # restarted
            assert await wait_for(lambda: c.error_state == ERROR_ACTIVE)
            d = c.diagnostics()
            assert (
                d["error_frames"],
                d["error_warning"],
                d["error_passive"],
                d["ack_error"],
                d["bus_off"],
                d["restarted"],
            ) == (5, 1, 1, 1, 1, 1)
            ev = bm.events.counts
            assert (
                ev["error_warning"],
                ev["error_passive"],
                ev["bus_off"],
                ev["error_active"],
            ) == (1, 1, 1, 1)
            assert any(e.kind == "bus_off" and e.source == ch for e in bm.events.peek())
            assert c.state == "up"  # error frames alone do not reopen the channel
        finally:
            peer.shutdown()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("code", "counter"), [(errno.ENOBUFS, "tx_queue_full"), (errno.ENETDOWN, "tx_link_down")]
)
async def test_transient_send_errors_are_counted_not_raised(code, counter):
    async with Rig() as rig:
        ch = rig.channels[2]
        rig.faults.send_errno[ch] = code
        r = await rig.joints.cycle([JointTarget()] * 12)
        idx = [i for i, j in enumerate(rig.config.joints) if j.channel == ch]
        assert set(r.send_failed) == set(idx) and set(idx) <= set(r.missing)
        assert len(r.missing) == len(idx)  # the other channels were not disturbed
        d = rig.counters(ch)
        assert d[counter] == len(idx) and d["state"] == "up"
        assert rig.joints.counters(idx[0])["send_failed"] == 1
        rig.faults.send_errno[ch] = None
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete
        assert rig.buses.events.counts[counter] == len(idx)


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_fatal_send_error_reopens_the_channel():
    async with Rig(reopen_backoff_s=(0.02,)) as rig:
        ch = rig.channels[0]
        rig.faults.send_errno[ch] = errno.ENODEV
        rig.faults.send_fail_count[ch] = 1
        r = await rig.joints.cycle([JointTarget()] * 12)
        assert len(r.send_failed) == 3  # the first failed, the channel closed, 2 while down
        d = rig.counters(ch)
        assert d["tx_failures_fatal"] == 1 and d["tx_while_down"] == 2
        assert await wait_for(lambda: rig.counters(ch)["reopens"] == 1)
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete
        assert rig.buses.events.counts["tx_failed"] == 1


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_receive_failure_and_vanished_interface_reopen():
    async with Rig(reopen_backoff_s=(0.02,)) as rig:
        ch = rig.channels[3]
        rig.faults.recv_error[ch] = can.CanOperationError("Failed to receive: down", errno.ENETDOWN)
        assert await wait_for(lambda: rig.counters(ch)["rx_failures"] == 1)
        assert await wait_for(lambda: rig.counters(ch)["reopens"] == 1)
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete
        # The interface disappears under the bus: recv raises, the channel is reopened.
        rig.faults.current(ch).bus.shutdown()
        assert await wait_for(lambda: rig.counters(ch)["reopens"] == 2)
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete
        assert rig.counters(ch)["opens"] == 3
        assert rig.buses.events.counts["rx_failed"] == 2


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_silent_channel_is_reopened_with_backoff_and_comes_back():
    backoff = (0.03, 0.12)
    async with Rig(silent_after_s=0.04, reopen_backoff_s=backoff) as rig:
        ch = rig.channels[1]
        c = rig.buses.channel(ch)
        rig.script.paused_channels.add(ch)
        opened = []

        async def drive(seconds: float) -> None:
            loop = asyncio.get_running_loop()
            end = loop.time() + seconds
            seen = c.c.opens
            while loop.time() < end:
                await rig.joints.cycle([JointTarget()] * 12, timeout=0.004)
                await asyncio.sleep(0.002)
                if c.c.opens != seen:
                    seen = c.c.opens
                    opened.append(loop.time())

        await drive(0.6)
        d = c.diagnostics()
        assert d["silences"] >= 2 and d["reopens"] >= 2
        # Attempts are spaced by the backoff: 1st reopen after >= 0.03 s of being down,
        # later ones after >= 0.12 s (plus the silence time itself).
        gaps = [b - a for a, b in itertools.pairwise(opened)]
        assert gaps and all(g >= backoff[1] + 0.04 - 0.01 for g in gaps[1:]), gaps
        assert rig.joints.counters(3)["consecutive_misses"] > 5
        rig.script.paused_channels.discard(ch)
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete
        assert c.diagnostics()["reopen_attempt"] == 0
        assert rig.joints.counters(3)["consecutive_misses"] == 0
        assert rig.buses.events.counts["silent"] >= 2


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_channel_that_cannot_open_is_retried():
    rig = Rig(reopen_backoff_s=(0.02, 0.04))
    ch = rig.channels[2]
    rig.faults.open_fail[ch] = 2
    async with rig:
        assert rig.buses.channel(ch).state == "down" and not rig.buses.all_up
        assert await wait_for(lambda: rig.buses.all_up)
        d = rig.counters(ch)
        assert d["open_failures"] == 2 and d["opens"] == 1
        assert (await cycle_until_complete(rig, [JointTarget()] * 12)).complete


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_kernel_filters_list_exactly_the_expected_ids():
    bm, faults = _manager(kernel_filters=True)
    ch = bm.config.channels[0]
    bm.register(ch, 0x000, 6, lambda m, t: None)
    async with bm:
        assert faults.filters[ch] == [{"can_id": 0, "can_mask": 0x7FF, "extended": False}]
        bm.register(ch, 0x101, 8, lambda m, t: None)  # after open: filters updated
        assert faults.current(ch).can_filters == [
            {"can_id": 0x000, "can_mask": 0x7FF, "extended": False},
            {"can_id": 0x101, "can_mask": 0x7FF, "extended": False},
        ]
        assert bm.diagnostics()["channels"][ch]["expected_ids"] == [0x000, 0x101]
    with pytest.raises(ValueError, match="already registered"):
        bm.register(ch, 0x101, 8, lambda m, t: None)
    with pytest.raises(KeyError, match="unknown CAN channel"):
        bm.register("nope", 0x1, 8, lambda m, t: None)


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_bus_load_from_frames_sent_and_received():
    t = [0.0]
    cfg = make_config()
    bm = BusManager(cfg.can, clock=lambda: t[0], supervise_interval_s=1000.0)
    ch = cfg.can.channels[0]
    bm.register(ch, 0x000, 6, lambda m, tt: None)
    taps = []
    bm.add_tap(lambda name, msg, is_tx, tt: taps.append((name, is_tx)))
    async with bm:
        c = bm.channel(ch)
        peer = _open_peer(bm, ch)
        try:
            for _ in range(40):
                assert c.send(can.Message(arbitration_id=5, data=bytes(8), is_extended_id=False))
            for _ in range(25):
                peer.send(can.Message(arbitration_id=0, data=bytes(6), is_extended_id=False))
            assert await wait_for(lambda: c.c.rx_frames == 25)
        finally:
            peer.shutdown()
        t[0] = 1.0  # one load window
        c.supervise(t[0], asyncio.get_running_loop())
        # Independent figure: 135 bits per 8-byte frame, 47 + 8n + (33 + 8n) // 4 for n = 6.
        bits = 40 * 135 + 25 * (47 + 48 + (33 + 48) // 4)
        assert c.load_bps == pytest.approx(bits / 1.0)
        assert c.diagnostics()["load_pct"] == pytest.approx(100 * bits / 1.0 / cfg.can.bitrate)
        assert taps.count((ch, True)) == 40 and taps.count((ch, False)) == 25


class _PipeBus(can.BusABC):
    """A bus with a file descriptor (readable while frames wait), like socketcan."""

    def __init__(self, channel: str, **kw) -> None:
        import collections
        import os

        self.waiting: collections.deque[can.Message] = collections.deque()
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        self.channel_info = f"pipe {channel}"
        super().__init__(channel=channel, **kw)

    def put(self, msgs: list[can.Message]) -> None:
        import os

        self.waiting.extend(msgs)
        os.write(self._w, b"x")

    def fileno(self) -> int:
        return self._r

    def _recv_internal(self, timeout):
        import os

        if self.waiting:
            return self.waiting.popleft(), False
        with contextlib.suppress(BlockingIOError):
            os.read(self._r, 64)
        return None, False

    def send(self, msg, timeout=None) -> None:
        pass

    def shutdown(self) -> None:
        import os

        super().shutdown()
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)


def _pipe_bus_rig() -> tuple[BusManager, dict[str, _PipeBus], str, list[int]]:
    """A BusManager on _PipeBus channels, handler of id 0 on the first channel appending
    the first data byte of each frame to the returned list."""
    buses: dict[str, _PipeBus] = {}

    def factory(_interface, channel, _filters):
        buses[channel] = _PipeBus(channel)
        return buses[channel]

    cfg = make_config()
    bm = BusManager(cfg.can, bus_factory=factory)
    ch = cfg.can.channels[0]
    got: list[int] = []
    bm.register(ch, 0x000, 6, lambda m, t: got.append(m.data[0]))
    return bm, buses, ch, got


def _numbered_frames(n: int) -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x000, data=bytes([i % 256] * 6), is_extended_id=False)
        for i in range(n)
    ]


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_poll_handles_every_waiting_frame_at_once_and_nothing_when_down():
    bm, buses, ch, got = _pipe_bus_rig()
    n = 3 * 64 + 5  # more than one reader batch: poll is not bounded by RX_BATCH
    async with bm:
        buses[ch].put(_numbered_frames(n))
        assert bm.channel(ch).poll() == n  # synchronously, before the loop ran a reader
        assert got == [i % 256 for i in range(n)]
        assert bm.channel(ch).poll() == 0
        assert bm.channel(ch).c.rx_frames == n
        bm.channel(ch).close()
        assert bm.channel(ch).poll() == 0  # a closed channel reads nothing
    assert len(got) == n


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_fd_bus_is_drained_in_batches_on_the_loop():
    from drivers.bus import RX_BATCH

    bm, buses, ch, got = _pipe_bus_rig()
    n = 2 * RX_BATCH + 22
    async with bm:
        buses[ch].put(_numbered_frames(n))
        seen = []
        for _ in range(20):
            await asyncio.sleep(0)
            seen.append(len(got))
        steps = [b - a for a, b in itertools.pairwise([0, *seen])]
        assert got == [i % 256 for i in range(n)]  # all of them, in order, on the loop thread
        assert max(steps) == RX_BATCH  # batches, but a flood never holds the loop longer
        assert sum(s > 0 for s in steps) == 3
        assert bm.channel(ch).c.rx_frames == n
