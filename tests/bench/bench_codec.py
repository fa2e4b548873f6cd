"""Benchmark: encode 12 MIT commands + decode 12 replies, our codec vs cantools + the DBC.

Same frames both ways: the 12 joints of configs/titan8.toml, command values inside the
ranges, replies as the joints would send them. Ours, batched (the figure the target is
about): :class:`drivers.codec.CommandBatch` (what JointBus.cycle uses) encodes the 12
commands from a (12, 5) float array (the controller's form) and
:meth:`drivers.codec.JointBatch.decode_replies` decodes the 12 replies into a (12, 4)
array. Also reported: the batch fed a list of 12 tuples, and the per-joint path
(``JointCodec.encode_command`` / ``decode_reply`` once per joint). Two cantools baselines
from the same run: the database API with its defaults (``db.encode_message`` /
``db.decode_message``, range-checked), and its fastest form (message objects looked up
once, ``strict=False``, no choice decoding). Target: ours at least 20 times faster
than cantools. Timings are interleaved repeats (the machine is shared): medians, with
the spread (min..max over the repeats) in the JSON.

    python -m tests.bench.bench_codec [--number 4000] [--repeats 9] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import timeit
from pathlib import Path

import cantools
import numpy as np

from drivers.codec import CommandBatch, JointBatch, JointCodec, Ranges
from titan_daemon.config import load_config

ROOT = Path(__file__).resolve().parents[2]
TARGET_SPEEDUP = 20.0
NAMES = ("position", "velocity", "kp", "kd", "torque_ff")


def setup() -> dict[str, object]:
    """The benchmarked callables (name -> fn), after checking they agree."""
    cfg = load_config(ROOT / "configs" / "titan8.toml")
    db = cantools.database.load_file(str(ROOT / "configs" / "titan8.dbc"))
    codecs = [JointCodec(j.id, Ranges.from_config(cfg.joint_ranges(j))) for j in cfg.joints]
    batch = CommandBatch(codecs)
    replies_batch = JointBatch(codecs)
    commands = [(0.1 * i - 0.5, 0.2 * i - 1.0, 20.0 + i, 0.3, 0.1 * i - 0.6) for i in range(12)]
    array = np.array(commands)
    replies = [c.encode_reply(*cmd[:2], cmd[4]) for c, cmd in zip(codecs, commands, strict=True)]
    ids = [j.id for j in cfg.joints]
    master = cfg.can.master_id
    cmd_msgs = [db.get_message_by_frame_id(i) for i in ids]
    reply_msg = db.get_message_by_frame_id(master)
    cmd_dicts = [dict(zip(NAMES, cmd, strict=True)) for cmd in commands]

    def ours_batched() -> None:
        batch.encode(array)
        replies_batch.decode_replies(replies)

    def ours_batched_list() -> None:
        batch.encode(commands)
        replies_batch.decode_replies(replies)

    per_joint = list(zip(codecs, commands, replies, strict=True))

    def ours_per_joint() -> None:
        for codec, (p, v, kp, kd, t), reply in per_joint:
            codec.encode_command(p, v, kp, kd, t)
            codec.decode_reply(reply)

    api = list(zip(ids, cmd_dicts, replies, strict=True))

    def cantools_api() -> None:
        for frame_id, d, reply in api:
            db.encode_message(frame_id, d)
            db.decode_message(master, reply)

    fast = list(zip(cmd_msgs, cmd_dicts, replies, strict=True))

    def cantools_fast() -> None:
        for msg, d, reply in fast:
            msg.encode(d, strict=False)
            reply_msg.decode(reply, decode_choices=False)

    # All produce the same frames and values (like is compared with like).
    frames = batch.encode(array)
    assert frames == batch.encode(commands)
    decoded = replies_batch.decode_replies(replies)
    for i, ((frame_id, d, reply), codec) in enumerate(zip(api, codecs, strict=True)):
        assert frames[i] == db.encode_message(frame_id, d) == codec.encode_command(*d.values())[0]
        assert decoded[i].tolist() == list(codec.decode_reply(reply))
        ct = db.decode_message(master, reply)
        pos = next(v for k, v in ct.items() if k.endswith("_position"))
        assert abs(pos - decoded[i, 1]) < 1e-12
    return {
        "batched": ours_batched,
        "batched_list": ours_batched_list,
        "per_joint": ours_per_joint,
        "cantools_api": cantools_api,
        "cantools_fast": cantools_fast,
    }


def _per_call(fn, number: int) -> float:
    return timeit.timeit(fn, number=number) / number


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--number", type=int, default=4000, help="calls per timing (ours)")
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    fns = setup()
    times: dict[str, list[float]] = {k: [] for k in fns}
    slow_n = max(1, args.number // 20)
    for _ in range(args.repeats):  # interleaved: the machine is shared
        for name, fn in fns.items():
            times[name].append(
                _per_call(fn, slow_n if name.startswith("cantools") else args.number)
            )
    med = {k: statistics.median(v) for k, v in times.items()}
    o, a, f = med["batched"], med["cantools_api"], med["cantools_fast"]
    ratios = [x / y for x, y in zip(times["cantools_api"], times["batched"], strict=True)]
    result = {
        "benchmark": "encode_12_commands_decode_12_replies",
        "ours_us": o * 1e6,
        "ours_batched_list_input_us": med["batched_list"] * 1e6,
        "ours_per_joint_us": med["per_joint"] * 1e6,
        "cantools_db_api_us": a * 1e6,
        "cantools_fastest_us": f * 1e6,
        "speedup_vs_db_api": a / o,
        "speedup_vs_fastest": f / o,
        "speedup_vs_db_api_per_repeat": ratios,
        "speedup_list_input_vs_db_api": a / med["batched_list"],
        "speedup_per_joint_vs_db_api": a / med["per_joint"],
        "target_speedup_min": TARGET_SPEEDUP,
        "meets_target_vs_db_api": a / o >= TARGET_SPEEDUP,
        "meets_target_vs_fastest": f / o >= TARGET_SPEEDUP,
        "spread_us": {k: [min(v) * 1e6, max(v) * 1e6] for k, v in times.items()},
        "repeats": args.repeats,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        lines = [
            ("ours, batched, (12, 5) array input", "batched"),
            ("ours, batched, list of tuples input", "batched_list"),
            ("ours, per joint (JointCodec x 12)", "per_joint"),
            ("cantools db.encode/decode_message", "cantools_api"),
            ("cantools Message.encode/decode (fastest)", "cantools_fast"),
        ]
        for label, key in lines:
            lo, hi = (x * 1e6 for x in (min(times[key]), max(times[key])))
            speed = "" if key.startswith("cantools") else f"  {a / med[key]:5.1f}x vs db API"
            print(f"{label:42s} {med[key] * 1e6:8.2f} us [{lo:.2f}..{hi:.2f}]{speed}")
        print(
            f"batched vs cantools: {a / o:.1f}x (db API), {f / o:.1f}x (fastest); "
            f"target >= {TARGET_SPEEDUP:.0f}x: "
            f"{'OK' if a / o >= TARGET_SPEEDUP else 'MISSED'} vs db API, "
            f"{'OK' if f / o >= TARGET_SPEEDUP else 'MISSED'} vs fastest; "
            f"per-repeat speedup vs db API {min(ratios):.1f}..{max(ratios):.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
