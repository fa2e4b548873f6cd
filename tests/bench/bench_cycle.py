"""Benchmark: JointBus.cycle() of 12 joints vs a bare python-can send/recv loop.

Both run on python-can's ``virtual`` interface (4 channels, 3 joints each) against
the same scripted responder (tests/support/responder.py, one thread per channel) and move the
same frames: 12 MIT commands out, 12 replies back. The bare loop only sends
pre-encoded frames and blocks in ``bus.recv`` until it has the 12 replies (no decode,
no counters, no asyncio); ours encodes, sends, awaits the replies on the asyncio loop
through python-can's Notifier, decodes them into model-space states and keeps the
counters. Target: ours costs at most 1.5 times the bare loop. A third figure shows the
floor: python-can's Notifier on the loop with a listener that only counts the replies.

    python -m tests.bench.bench_cycle [--cycles 2000] [--repeats 5] [--json]

Figures are medians over ``--repeats`` interleaved runs (the machine is shared).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
import uuid

import can

from drivers.bus import BusManager
from drivers.codec import JointCodec, Ranges
from drivers.joint_bus import JointBus, JointTarget
from tests.support.responder import ScriptedResponder, open_buses, remap_channels
from titan_daemon.config import Config

TARGET_RATIO = 1.5


def _config() -> Config:
    tag = uuid.uuid4().hex[:8]
    cfg = remap_channels(Config(), [f"bench{tag}-{c}" for c in Config().can.channels])
    import dataclasses

    return dataclasses.replace(
        cfg, can=dataclasses.replace(cfg.can, interface="virtual", reply_timeout_s=0.5)
    )


def _targets(cfg: Config) -> list[JointTarget]:
    return [JointTarget(0.05 * i - 0.3, 0.1, 20.0, 0.5, 0.2) for i in range(len(cfg.joints))]


def bare_loop(cfg: Config, cycles: int, codec: bool = False) -> float:
    """Seconds per cycle of the bare python-can loop (``codec``: also encode the commands
    and decode the replies with our codec, i.e. everything but the driver machinery)."""
    buses = open_buses("virtual", cfg.can.channels)
    targets = _targets(cfg)
    codecs = {j.id: JointCodec(j.id, Ranges.from_config(cfg.joint_ranges(j))) for j in cfg.joints}
    motor = [
        (j.direction * t.position_rad + j.offset_rad, t.velocity_radps, t.kp, t.kd, t.torque_nm)
        for j, t in zip(cfg.joints, targets, strict=True)
    ]
    frames = [
        (j.channel, j.id, codecs[j.id].encode_command(*m)[0], m)
        for j, m in zip(cfg.joints, motor, strict=True)
    ]
    per_chan = {ch: sum(1 for j in cfg.joints if j.channel == ch) for ch in cfg.can.channels}
    Message = can.Message
    try:
        t0 = time.perf_counter()
        for _ in range(cycles):
            for ch, can_id, data, m in frames:
                if codec:
                    data = codecs[can_id].encode_command(*m)[0]
                buses[ch].send(Message(arbitration_id=can_id, data=data, is_extended_id=False))
            for ch, n in per_chan.items():
                bus = buses[ch]
                got = 0
                while got < n:
                    msg = bus.recv(0.5)
                    if msg is None:
                        raise RuntimeError(f"bare loop: no reply on {ch}")
                    if codec:
                        codecs[msg.data[0]].decode_reply(msg.data)
                    got += 1
        return (time.perf_counter() - t0) / cycles
    finally:
        for b in buses.values():
            b.shutdown()


async def notifier_floor(cfg: Config, cycles: int) -> float:
    """Seconds per cycle of python-can's Notifier on the asyncio loop with a listener that
    only counts replies: the cost of the loop handover itself, without our driver."""
    loop = asyncio.get_running_loop()
    buses = open_buses("virtual", cfg.can.channels)
    frames = [
        (
            j.channel,
            j.id,
            JointCodec(j.id, Ranges.from_config(cfg.joint_ranges(j))).encode_command(
                t.position_rad, t.velocity_radps, t.kp, t.kd, t.torque_nm
            )[0],
        )
        for j, t in zip(cfg.joints, _targets(cfg), strict=True)
    ]
    state: dict[str, object] = {"left": 0, "fut": None}

    def on_reply(msg: can.Message) -> None:
        state["left"] -= 1  # type: ignore[operator]
        if state["left"] == 0:
            state["fut"].set_result(None)  # type: ignore[union-attr]

    notifiers = [can.Notifier(b, [on_reply], timeout=0.05, loop=loop) for b in buses.values()]
    Message = can.Message
    try:
        t0 = time.perf_counter()
        for _ in range(cycles):
            state["left"] = len(frames)
            state["fut"] = fut = loop.create_future()
            for ch, can_id, data in frames:
                buses[ch].send(Message(arbitration_id=can_id, data=data, is_extended_id=False))
            await asyncio.wait_for(fut, 0.5)
        return (time.perf_counter() - t0) / cycles
    finally:
        for n in notifiers:
            n.stop(timeout=0.2)
        for b in buses.values():
            b.shutdown()


async def our_cycle(cfg: Config, cycles: int) -> float:
    """Seconds per JointBus.cycle()."""
    async with BusManager(cfg.can) as buses:
        jb = JointBus(cfg, buses)
        targets = _targets(cfg)
        for _ in range(20):  # warm-up (threads started, queues primed)
            await jb.cycle(targets)
        t0 = time.perf_counter()
        for _ in range(cycles):
            r = await jb.cycle(targets)
            if r.missing:
                raise RuntimeError(f"our cycle: missing {r.missing_names}")
        return (time.perf_counter() - t0) / cycles


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cycles", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    cfg = _config()
    resp = ScriptedResponder(cfg, open_buses("virtual", cfg.can.channels)).start()
    ours, bare, bare_codec, floor = [], [], [], []
    try:
        bare_loop(cfg, 50)
        for _ in range(args.repeats):  # interleaved: the machine is shared
            bare.append(bare_loop(cfg, args.cycles))
            ours.append(asyncio.run(our_cycle(cfg, args.cycles)))
            bare_codec.append(bare_loop(cfg, args.cycles, codec=True))
            floor.append(asyncio.run(notifier_floor(cfg, args.cycles)))
    finally:
        resp.stop()
        resp.shutdown_buses()
    o, b = statistics.median(ours), statistics.median(bare)
    bc = statistics.median(bare_codec)
    fl = statistics.median(floor)
    ratios = [x / y for x, y in zip(ours, bare, strict=True)]
    result = {
        "benchmark": "cycle_12_joints_virtual",
        "ours_us_per_cycle": o * 1e6,
        "bare_python_can_us_per_cycle": b * 1e6,
        "bare_with_codec_us_per_cycle": bc * 1e6,
        "ratio": o / b,
        "ratio_per_repeat": ratios,
        "ratio_vs_bare_with_codec": o / bc,
        "notifier_floor_us_per_cycle": fl * 1e6,
        "notifier_floor_ratio": fl / b,
        "target_ratio_max": TARGET_RATIO,
        "meets_target": o / b <= TARGET_RATIO,
        "cycles": args.cycles,
        "repeats": args.repeats,
        "ours_all_us": [x * 1e6 for x in ours],
        "bare_all_us": [x * 1e6 for x in bare],
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"JointBus.cycle (12 joints, virtual): {o * 1e6:8.1f} us/cycle")
        print(f"bare python-can send/recv loop:      {b * 1e6:8.1f} us/cycle")
        print(f"bare loop + our encode/decode:       {bc * 1e6:8.1f} us/cycle")
        print(
            f"ratio ours/bare: {o / b:.2f} (target <= {TARGET_RATIO}) "
            f"{'OK' if o / b <= TARGET_RATIO else 'MISSED'}; per repeat "
            + " ".join(f"{r:.2f}" for r in ratios)
        )
        print(f"ratio ours/(bare + codec): {o / bc:.2f}")
        print(
            f"python-can Notifier handover alone (counting listener): {fl * 1e6:.1f} us/cycle "
            f"= {fl / b:.2f} x bare"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
