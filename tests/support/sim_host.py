"""The controller's side of the bus for the simulator tests: raw python-can + drivers' codecs."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import can

from drivers.codec import REPLY_DLC, JointCodec, MitReply, Ranges, SpecialCommand, special_frame
from sim_bus.robot import SimRobot


class Host:
    """Stock python-can virtual buses on the simulator's channels, one per config channel."""

    def __init__(self, sim: SimRobot) -> None:
        self.sim = sim
        self.cfg = cfg = sim.cfg
        self.bus = {ch: sim.open_host_bus(ch) for ch in cfg.can.channels}
        self.joints = cfg.joints
        self.codecs = [
            JointCodec(j.id, Ranges.from_config(cfg.joint_ranges(j))) for j in cfg.joints
        ]
        self.by_id = {j.id: i for i, j in enumerate(cfg.joints)}

    def send_raw(self, channel: str, can_id: int, data: bytes, **kw) -> None:
        self.bus[channel].send(
            can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)
        )

    def special(self, cmd: SpecialCommand, joints: Iterable[int] | None = None) -> None:
        for i in range(len(self.joints)) if joints is None else joints:
            j = self.joints[i]
            self.send_raw(j.channel, j.id, special_frame(cmd))

    def command(self, i: int, p: float, v: float, kp: float, kd: float, t: float) -> bytes:
        """Send a command in MOTOR quantities to joint index i; returns the frame's data."""
        j = self.joints[i]
        data, _ = self.codecs[i].encode_command(p, v, kp, kd, t)
        self.send_raw(j.channel, j.id, data)
        return data

    def hold(self, q_model: Sequence[float], kp: float, kd: float) -> None:
        """PD commands holding model angles q_model on every joint."""
        for i, (j, q) in enumerate(zip(self.joints, q_model, strict=True)):
            self.command(i, j.direction * q + j.offset_rad, 0.0, kp, kd, 0.0)

    def recv(self) -> list[tuple[str, can.Message]]:
        out = []
        for ch, bus in self.bus.items():
            while (m := bus.recv(0.0)) is not None:
                out.append((ch, m))
        return out

    def replies(self, msgs: list[tuple[str, can.Message]]) -> dict[int, list[MitReply]]:
        """Decoded replies per joint index (frames of the wrong length are skipped)."""
        out: dict[int, list[MitReply]] = {}
        for _, m in msgs:
            if m.arbitration_id == self.cfg.can.master_id and not m.is_error_frame:
                if len(m.data) != REPLY_DLC or m.data[0] not in self.by_id:
                    continue
                i = self.by_id[m.data[0]]
                out.setdefault(i, []).append(self.codecs[i].decode_reply(m.data))
        return out

    def frames(self, msgs: list[tuple[str, can.Message]], can_id: int) -> list[can.Message]:
        return [m for _, m in msgs if m.arbitration_id == can_id and not m.is_error_frame]

    def close(self) -> None:
        for b in self.bus.values():
            b.shutdown()
