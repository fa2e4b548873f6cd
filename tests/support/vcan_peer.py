"""Plain python-can helper process for the SocketCAN suite (no project code imported).

    python tests/support/vcan_peer.py echo --channel vcan0 --count 200 [--offset 0x100]
    python tests/support/vcan_peer.py sensors --channel vcan0 --dbc configs/titan8.dbc \\
        --roll -0.1 --pitch 0.05 --yaw 1.0 --roll-rate 0.5 --pitch-rate -0.25 [--hz 20]

``echo``: for every classic data frame with a standard id below ``--offset`` it sends one
frame back with id + offset and the data bytes reversed, until ``--count`` frames were
echoed or nothing arrived for ``--idle-s`` seconds. It prints ``READY`` once its socket is
bound (frames sent before that are not seen) and ``ECHOED <n> IGNORED <m>`` on exit; the
exit status is 0 when ``--count`` was reached, 1 otherwise.

``sensors``: a stand-in attitude sensor and gyro pair whose frames are encoded by
cantools from the DBC file (an encoder independent of ``drivers.sensors``). After
``READY`` and ``--start-delay-s`` it sends, at ``--hz``, one attitude, one roll-rate and one
pitch-rate frame per sample in three phases: ``--normal`` samples with the sequence
counter advancing, ``--frozen`` samples repeating the last counter (a frozen sensor), then
``--faulted`` samples advancing again with the fault status bit set; it prints
``SENT <samples>`` and exits 0.
"""

from __future__ import annotations

import argparse
import sys
import time

import can


def echo(args: argparse.Namespace) -> int:
    bus = can.Bus(interface="socketcan", channel=args.channel, ignore_config=True)
    echoed = ignored = 0
    try:
        print("READY", flush=True)
        while echoed < args.count:
            msg = bus.recv(timeout=args.idle_s)
            if msg is None:
                break
            if (
                msg.is_error_frame
                or msg.is_remote_frame
                or msg.is_extended_id
                or msg.arbitration_id >= args.offset
            ):
                ignored += 1
                continue
            reply = can.Message(
                arbitration_id=msg.arbitration_id + args.offset,
                data=bytes(reversed(msg.data)),
                is_extended_id=False,
            )
            bus.send(reply, timeout=1.0)
            echoed += 1
    finally:
        bus.shutdown()
        print(f"ECHOED {echoed} IGNORED {ignored}", flush=True)
    return 0 if echoed == args.count else 1


def sensors(args: argparse.Namespace) -> int:
    import cantools  # only this mode needs it (slow to import under emulation)

    db = cantools.database.load_file(args.dbc)
    attitude = db.get_message_by_name("Attitude")
    roll_gyro = db.get_message_by_name("GyroRoll")
    pitch_gyro = db.get_message_by_name("GyroPitch")
    ok = {"status_fault": 0, "status_not_ready": 0, "status_saturated": 0, "status_reserved": 0}
    bus = can.Bus(interface="socketcan", channel=args.channel, ignore_config=True)
    period = 1.0 / args.hz
    sent = 0
    try:
        print("READY", flush=True)
        time.sleep(args.start_delay_s)
        seq = 0
        t_next = time.monotonic()
        phases = ["normal"] * args.normal + ["frozen"] * args.frozen + ["faulted"] * args.faulted
        for k, phase in enumerate(phases):
            if k and phase != "frozen":
                seq = (seq + 1) & 0xFF
            status = {**ok, "status_fault": int(phase == "faulted")}
            for message, signals in (
                (attitude, {"roll": args.roll, "pitch": args.pitch, "yaw": args.yaw}),
                (roll_gyro, {"rate": args.roll_rate}),
                (pitch_gyro, {"rate": args.pitch_rate}),
            ):
                data = message.encode({**signals, "seq": seq, **status})
                bus.send(
                    can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False),
                    timeout=1.0,
                )
            sent += 1
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
    finally:
        bus.shutdown()
        print(f"SENT {sent}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    p_echo = sub.add_parser("echo", help="echo frames back with id + offset, data reversed")
    p_echo.add_argument("--channel", required=True)
    p_echo.add_argument("--count", type=int, required=True)
    p_echo.add_argument("--offset", type=lambda s: int(s, 0), default=0x100)
    p_echo.add_argument("--idle-s", type=float, default=30.0)
    p_sens = sub.add_parser("sensors", help="attitude + gyro frames encoded by cantools")
    p_sens.add_argument("--channel", required=True)
    p_sens.add_argument("--dbc", required=True)
    p_sens.add_argument("--hz", type=float, default=20.0)
    p_sens.add_argument("--start-delay-s", type=float, default=0.5)
    for name in ("roll", "pitch", "yaw", "roll-rate", "pitch-rate"):
        p_sens.add_argument(f"--{name}", type=float, required=True)
    p_sens.add_argument("--normal", type=int, default=20)
    p_sens.add_argument("--frozen", type=int, default=15)
    p_sens.add_argument("--faulted", type=int, default=10)
    args = parser.parse_args(argv)
    return echo(args) if args.mode == "echo" else sensors(args)


if __name__ == "__main__":
    sys.exit(main())
