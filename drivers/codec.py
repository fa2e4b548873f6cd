"""MIT mini-cheetah actuator protocol: command, reply and special frames (both directions).

Frame layout (classic CAN, standard 11-bit ids, big-endian bit packing as in the
mini-cheetah firmware ``bgkatz/motorcontrol``; docs/can.md):

* command, id = motor id, 8 bytes: ``p[16] v[12] kp[12] kd[12] t_ff[12]``
  i.e. ``[p15:8][p7:0][v11:4][v3:0|kp11:8][kp7:0][kd11:4][kd3:0|t11:8][t7:0]``
* reply, id = CAN master id (0 by default), 6 bytes: ``id[8] p[16] v[12] t[12]``
  (the last field is torque over the t range; firmware that reports current needs a
  current range configured as t range)
* special frames on the motor id: ``FF FF FF FF FF FF FF FC`` enter motor mode,
  ``... FD`` exit motor mode, ``... FE`` zero the position sensor. A joint replies to
  every frame it receives, special or not.

Quantisation is linear over a per-joint range ``[lo, hi]``:
``raw = round((clamp(x) - lo) * (2**bits - 1) / (hi - lo))`` and
``x = raw * (hi - lo) / (2**bits - 1) + lo`` (the DBC factor and offset; cantools
decodes with exactly these floats). We round to nearest where the firmware truncates:
the decoder is the same, the host-side error is half a step instead of one.

All values here are *motor* quantities (the joint controller's own angle, velocity and
torque); the model-to-motor mapping (direction, offset) lives in :mod:`drivers.joint_bus`.

Why one module: the scalar codec (:class:`JointCodec`) and the vectorised batches
(:class:`JointBatch`, :class:`CommandBatch`) are two implementations of one bit layout
that the tests check against each other and against the DBC; they change together.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from titan_daemon.config import ActuatorConfig

__all__ = [
    "CLAMP_KD",
    "CLAMP_KP",
    "CLAMP_P",
    "CLAMP_T",
    "CLAMP_V",
    "COMMAND_DLC",
    "KD_BITS",
    "KP_BITS",
    "P_BITS",
    "REPLY_DLC",
    "T_BITS",
    "V_BITS",
    "CommandBatch",
    "FrameError",
    "JointBatch",
    "JointCodec",
    "MitCommand",
    "MitReply",
    "NonFiniteTargetError",
    "Ranges",
    "SpecialCommand",
    "decode_special",
    "reply_motor_id",
    "special_frame",
]

P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS = 16, 12, 12, 12, 12
COMMAND_DLC = 8
REPLY_DLC = 6

# Bits of the clamp mask returned by JointCodec.encode_command: which fields were clamped.
CLAMP_P, CLAMP_V, CLAMP_KP, CLAMP_KD, CLAMP_T = 1, 2, 4, 8, 16

_P_MAX_RAW = (1 << P_BITS) - 1
_V_MAX_RAW = (1 << V_BITS) - 1
_KP_MAX_RAW = (1 << KP_BITS) - 1
_KD_MAX_RAW = (1 << KD_BITS) - 1
_T_MAX_RAW = (1 << T_BITS) - 1


class FrameError(ValueError):
    """A frame that cannot be decoded (wrong length)."""


class NonFiniteTargetError(ValueError):
    """A command value is NaN or infinite; it must never reach the wire."""


class SpecialCommand(IntEnum):
    """Last byte of the MIT special frames (the first seven bytes are 0xFF)."""

    ENTER_MOTOR_MODE = 0xFC
    EXIT_MOTOR_MODE = 0xFD
    ZERO_POSITION = 0xFE


_SPECIAL_PREFIX = b"\xff" * 7
_SPECIAL_FRAMES = {cmd: _SPECIAL_PREFIX + bytes((cmd,)) for cmd in SpecialCommand}


def special_frame(command: SpecialCommand) -> bytes:
    """The 8 data bytes of a special frame (send them on the motor's command id)."""
    return _SPECIAL_FRAMES[SpecialCommand(command)]


def decode_special(data: bytes | bytearray) -> SpecialCommand | None:
    """The special command a command-id frame carries, or None for an ordinary command.

    A frame is special exactly when it is 8 bytes, the first seven are 0xFF and the
    last is FC, FD or FE (the firmware's test). Check this before :meth:`decode_command`.
    """
    if len(data) != COMMAND_DLC or data[:7] != _SPECIAL_PREFIX:
        return None
    last = data[7]
    if last in (0xFC, 0xFD, 0xFE):
        return SpecialCommand(last)
    return None


def reply_motor_id(data: bytes | bytearray) -> int:
    """Motor id carried in byte 0 of a reply (replies all share the master CAN id)."""
    return data[0]


class MitCommand(NamedTuple):
    """A decoded command frame, motor quantities."""

    position_rad: float
    velocity_radps: float
    kp: float  # N m / rad
    kd: float  # N m s / rad
    torque_nm: float  # feed-forward


class MitReply(NamedTuple):
    """A decoded reply frame, motor quantities."""

    motor_id: int
    position_rad: float
    velocity_radps: float
    torque_nm: float


@dataclass(frozen=True, slots=True)
class Ranges:
    """Quantisation ranges of one joint controller (they differ per vendor and firmware)."""

    p_min_rad: float = -12.5
    p_max_rad: float = 12.5
    v_min_radps: float = -65.0
    v_max_radps: float = 65.0
    kp_min: float = 0.0
    kp_max: float = 500.0
    kd_min: float = 0.0
    kd_max: float = 5.0
    t_min_nm: float = -18.0
    t_max_nm: float = 18.0

    def __post_init__(self) -> None:
        for lo, hi in (
            ("p_min_rad", "p_max_rad"),
            ("v_min_radps", "v_max_radps"),
            ("kp_min", "kp_max"),
            ("kd_min", "kd_max"),
            ("t_min_nm", "t_max_nm"),
        ):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"range {lo}={a} .. {hi}={b}: need finite {lo} < {hi}")

    @classmethod
    def from_config(cls, actuator: ActuatorConfig) -> Ranges:
        """From ``Config.joint_ranges(joint)`` (same field names)."""
        return cls(
            p_min_rad=actuator.p_min_rad,
            p_max_rad=actuator.p_max_rad,
            v_min_radps=actuator.v_min_radps,
            v_max_radps=actuator.v_max_radps,
            kp_min=actuator.kp_min,
            kp_max=actuator.kp_max,
            kd_min=actuator.kd_min,
            kd_max=actuator.kd_max,
            t_min_nm=actuator.t_min_nm,
            t_max_nm=actuator.t_max_nm,
        )

    def step(self, field: str) -> float:
        """Resolution (one raw count) of ``field`` in p, v, kp, kd, t."""
        lo, hi, bits = self._field(field)
        return (hi - lo) / ((1 << bits) - 1)

    def _field(self, field: str) -> tuple[float, float, int]:
        return {
            "p": (self.p_min_rad, self.p_max_rad, P_BITS),
            "v": (self.v_min_radps, self.v_max_radps, V_BITS),
            "kp": (self.kp_min, self.kp_max, KP_BITS),
            "kd": (self.kd_min, self.kd_max, KD_BITS),
            "t": (self.t_min_nm, self.t_max_nm, T_BITS),
        }[field]


_new_tuple = tuple.__new__  # NamedTuple(...) goes through a slow Python-level __new__


def _check_finite(*values: float) -> None:
    names = ("position", "velocity", "kp", "kd", "torque")
    for name, x in zip(names, values, strict=False):
        if not math.isfinite(x):
            raise NonFiniteTargetError(f"{name} = {x!r} is not finite")


class JointCodec:
    """Encoder and decoder of one joint controller's frames, with precomputed scales.

    Host side: :meth:`encode_command`, :meth:`decode_reply`. Joint side (the
    simulator's emulated controllers): :meth:`decode_command`, :meth:`encode_reply`.
    """

    __slots__ = (
        "_kd_hi",
        "_kd_lo",
        "_kd_q",
        "_kd_s",
        "_kp_hi",
        "_kp_lo",
        "_kp_q",
        "_kp_s",
        "_p_hi",
        "_p_lo",
        "_p_q",
        "_p_s",
        "_t_hi",
        "_t_lo",
        "_t_q",
        "_t_s",
        "_v_hi",
        "_v_lo",
        "_v_q",
        "_v_s",
        "motor_id",
        "ranges",
    )

    def __init__(self, motor_id: int, ranges: Ranges | None = None) -> None:
        if not 0 <= motor_id <= 0xFF:
            # The reply carries the id in one byte; larger ids cannot be matched.
            raise ValueError(f"MIT motor id {motor_id} must be in 0..255 (reply byte 0)")
        r = ranges if ranges is not None else Ranges()
        self.motor_id = motor_id
        self.ranges = r
        # _q: physical -> raw factor, _s: raw -> physical step (the DBC factor).
        self._p_lo, self._p_hi = r.p_min_rad, r.p_max_rad
        self._p_q = _P_MAX_RAW / (r.p_max_rad - r.p_min_rad)
        self._p_s = (r.p_max_rad - r.p_min_rad) / _P_MAX_RAW
        self._v_lo, self._v_hi = r.v_min_radps, r.v_max_radps
        self._v_q = _V_MAX_RAW / (r.v_max_radps - r.v_min_radps)
        self._v_s = (r.v_max_radps - r.v_min_radps) / _V_MAX_RAW
        self._kp_lo, self._kp_hi = r.kp_min, r.kp_max
        self._kp_q = _KP_MAX_RAW / (r.kp_max - r.kp_min)
        self._kp_s = (r.kp_max - r.kp_min) / _KP_MAX_RAW
        self._kd_lo, self._kd_hi = r.kd_min, r.kd_max
        self._kd_q = _KD_MAX_RAW / (r.kd_max - r.kd_min)
        self._kd_s = (r.kd_max - r.kd_min) / _KD_MAX_RAW
        self._t_lo, self._t_hi = r.t_min_nm, r.t_max_nm
        self._t_q = _T_MAX_RAW / (r.t_max_nm - r.t_min_nm)
        self._t_s = (r.t_max_nm - r.t_min_nm) / _T_MAX_RAW

    def __repr__(self) -> str:
        return f"JointCodec(motor_id={self.motor_id}, ranges={self.ranges!r})"

    # ------------------------------------------------------------------ host side

    def encode_command(
        self, position_rad: float, velocity_radps: float, kp: float, kd: float, torque_nm: float
    ) -> tuple[bytes, int]:
        """8 data bytes of a command frame and a mask of the clamped fields (CLAMP_*).

        Out-of-range values are clamped to the joint's range. Raises
        :class:`NonFiniteTargetError` if any value is NaN or infinite.
        """
        p, v, t = position_rad, velocity_radps, torque_nm
        mask = 0
        # Fast path: everything in range (NaN fails every comparison and goes below).
        if not (
            self._p_lo <= p <= self._p_hi
            and self._v_lo <= v <= self._v_hi
            and self._kp_lo <= kp <= self._kp_hi
            and self._kd_lo <= kd <= self._kd_hi
            and self._t_lo <= t <= self._t_hi
        ):
            _check_finite(p, v, kp, kd, t)
            if p < self._p_lo:
                p, mask = self._p_lo, mask | CLAMP_P
            elif p > self._p_hi:
                p, mask = self._p_hi, mask | CLAMP_P
            if v < self._v_lo:
                v, mask = self._v_lo, mask | CLAMP_V
            elif v > self._v_hi:
                v, mask = self._v_hi, mask | CLAMP_V
            if kp < self._kp_lo:
                kp, mask = self._kp_lo, mask | CLAMP_KP
            elif kp > self._kp_hi:
                kp, mask = self._kp_hi, mask | CLAMP_KP
            if kd < self._kd_lo:
                kd, mask = self._kd_lo, mask | CLAMP_KD
            elif kd > self._kd_hi:
                kd, mask = self._kd_hi, mask | CLAMP_KD
            if t < self._t_lo:
                t, mask = self._t_lo, mask | CLAMP_T
            elif t > self._t_hi:
                t, mask = self._t_hi, mask | CLAMP_T
        word = (
            int((p - self._p_lo) * self._p_q + 0.5) << 48
            | int((v - self._v_lo) * self._v_q + 0.5) << 36
            | int((kp - self._kp_lo) * self._kp_q + 0.5) << 24
            | int((kd - self._kd_lo) * self._kd_q + 0.5) << 12
            | int((t - self._t_lo) * self._t_q + 0.5)
        )
        return word.to_bytes(8, "big"), mask

    def damping_command(self, kd: float) -> bytes:
        """Command bytes for pure damping: kp = 0, zero velocity and torque (kd clamped)."""
        p = min(max(0.0, self._p_lo), self._p_hi)
        v = min(max(0.0, self._v_lo), self._v_hi)
        t = min(max(0.0, self._t_lo), self._t_hi)
        return self.encode_command(p, v, self._kp_lo, min(max(kd, self._kd_lo), self._kd_hi), t)[0]

    def decode_reply(self, data: bytes | bytearray) -> MitReply:
        """Decode a 6-byte reply (raises :class:`FrameError` on another length)."""
        if len(data) != REPLY_DLC:
            raise FrameError(f"reply must be {REPLY_DLC} bytes, got {len(data)}")
        w = int.from_bytes(data, "big")
        return _new_tuple(
            MitReply,
            (
                w >> 40,
                ((w >> 24) & 0xFFFF) * self._p_s + self._p_lo,
                ((w >> 12) & 0xFFF) * self._v_s + self._v_lo,
                (w & 0xFFF) * self._t_s + self._t_lo,
            ),
        )

    def decode_reply_values(self, data: bytes | bytearray) -> tuple[float, float, float]:
        """(position, velocity, torque) of a reply whose length was already checked."""
        w = int.from_bytes(data, "big")
        return (
            ((w >> 24) & 0xFFFF) * self._p_s + self._p_lo,
            ((w >> 12) & 0xFFF) * self._v_s + self._v_lo,
            (w & 0xFFF) * self._t_s + self._t_lo,
        )

    # ------------------------------------------------------------------ joint side

    def decode_command(self, data: bytes | bytearray) -> MitCommand:
        """Decode an 8-byte command (the joint controller's view).

        Special frames are valid bit patterns too: test :func:`decode_special` first.
        """
        if len(data) != COMMAND_DLC:
            raise FrameError(f"command must be {COMMAND_DLC} bytes, got {len(data)}")
        w = int.from_bytes(data, "big")
        return _new_tuple(
            MitCommand,
            (
                (w >> 48) * self._p_s + self._p_lo,
                ((w >> 36) & 0xFFF) * self._v_s + self._v_lo,
                ((w >> 24) & 0xFFF) * self._kp_s + self._kp_lo,
                ((w >> 12) & 0xFFF) * self._kd_s + self._kd_lo,
                (w & 0xFFF) * self._t_s + self._t_lo,
            ),
        )

    def encode_reply(self, position_rad: float, velocity_radps: float, torque_nm: float) -> bytes:
        """6 data bytes of this joint's reply (values clamped to the ranges, as firmware does).

        Raises :class:`NonFiniteTargetError` for NaN or infinite values.
        """
        p, v, t = position_rad, velocity_radps, torque_nm
        s = p + v + t
        if s - s != 0.0:
            _check_finite(p, v, 0.0, 0.0, t)
        p = self._p_lo if p < self._p_lo else self._p_hi if p > self._p_hi else p
        v = self._v_lo if v < self._v_lo else self._v_hi if v > self._v_hi else v
        t = self._t_lo if t < self._t_lo else self._t_hi if t > self._t_hi else t
        word = (
            self.motor_id << 40
            | int((p - self._p_lo) * self._p_q + 0.5) << 24
            | int((v - self._v_lo) * self._v_q + 0.5) << 12
            | int((t - self._t_lo) * self._t_q + 0.5)
        )
        return word.to_bytes(6, "big")

    # ------------------------------------------------------------------ raw helpers

    def quantise(self, field: str, value: float) -> int:
        """Raw count of ``value`` for field p, v, kp, kd or t (clamped, rounded)."""
        lo, hi, bits = self.ranges._field(field)
        value = lo if value < lo else hi if value > hi else value
        return int((value - lo) * (((1 << bits) - 1) / (hi - lo)) + 0.5)

    def dequantise(self, field: str, raw: int) -> float:
        """Physical value of raw count ``raw`` for field p, v, kp, kd or t."""
        lo, hi, bits = self.ranges._field(field)
        return raw * ((hi - lo) / ((1 << bits) - 1)) + lo


# ---------------------------------------------------------------------- batches
#
# Twelve joints per tick: in plain Python the interpreter's per-call and per-operation
# overhead, not the arithmetic, is the cost (about 0.7 us per command). The batches
# quantise all joints in a few numpy operations (the same IEEE double operations in the
# same order as JointCodec, so the results are bit for bit those of the per-joint
# methods) and move the bit fields between the frames' 12-bit fields and 16-bit array
# lanes with a handful of operations on one Python integer that holds every frame of
# the batch, one lane per frame (SIMD within a register):
# frames <-> int.from_bytes / int.to_bytes <-> uint16 array.

_U16 = np.dtype(np.uint16)
_F64 = np.dtype(np.float64)
_from_bytes = int.from_bytes
_chain = itertools.chain.from_iterable
_mul, _add, _sub, _le = np.multiply, np.add, np.subtract, np.less_equal
_minimum, _maximum, _isfinite = np.minimum, np.maximum, np.isfinite
_REPLY_PAD = bytes(2)  # pads a 6-byte reply to a 64-bit lane
_COMMAND_PAD = bytes(8)  # pads an 8-byte command to a 128-bit lane


def _lanes(n: int, lane_bits: int, bits: int, shift: int) -> int:
    """A mask of ``bits`` bits at ``shift``, repeated in each of n lanes of lane_bits."""
    return sum(((1 << bits) - 1) << (shift + lane_bits * k) for k in range(n))


def _length_error(frames: Sequence[bytes | bytearray], n: int, dlc: int, kind: str) -> Exception:
    if len(frames) != n:
        return ValueError(f"expected {n} {kind} frames, got {len(frames)}")
    i, size = next((i, len(f)) for i, f in enumerate(frames) if len(f) != dlc)
    return FrameError(f"{kind} frame {i} must be {dlc} bytes, got {size}")


def _table(codecs: Sequence[JointCodec], *attrs: str) -> np.ndarray:
    return np.array([[getattr(c, a) for a in attrs] for c in codecs], dtype=float)


class JointBatch:
    """The :class:`JointCodec` of a fixed list of joints applied to all of them at once
    (numpy), in motor quantities; row i of every array belongs to ``codecs[i]``.

    Host side: :meth:`decode_replies` (commands: :class:`CommandBatch`). Joint side
    (the simulator's controllers): :meth:`decode_commands`, :meth:`encode_replies`.
    The results are bit for bit those of :meth:`JointCodec.decode_reply`,
    :meth:`~JointCodec.decode_command` and :meth:`~JointCodec.encode_reply` (same
    rounding, same clamping). Returned arrays are new on every call; a batch is not
    meant to be shared between threads (it reuses work buffers).
    """

    __slots__ = (
        "_cmd_buf",
        "_cmd_bytes",
        "_cmd_lo",
        "_cmd_masks",
        "_cmd_raw",
        "_cmd_scale",
        "_eights",
        "_rep_buf",
        "_rep_bytes",
        "_rep_decoding",
        "_rep_lanes",
        "_rep_lo",
        "_rep_masks",
        "_rep_pack_masks",
        "_rep_raw",
        "_rep_scale",
        "_rep_tables",
        "_rep_unpack",
        "codecs",
        "motor_ids",
        "n",
    )

    def __init__(self, codecs: Sequence[JointCodec]) -> None:
        codecs = tuple(codecs)
        if not codecs:
            raise ValueError("a joint batch needs at least one JointCodec")
        n = self.n = len(codecs)
        self.codecs = codecs
        self.motor_ids = tuple(c.motor_id for c in codecs)
        # Replies, host side: columns motor id (factor 1, offset 0), p, v, t. Joined with
        # 2 pad bytes a reply fills a 64-bit lane id<<40 | p<<24 | v<<12 | t; the masks
        # and shifts move its fields to the 16-bit lanes id, p, v, t.
        self._rep_scale = np.hstack([np.ones((n, 1)), _table(codecs, "_p_s", "_v_s", "_t_s")])
        self._rep_lo = np.hstack([np.zeros((n, 1)), _table(codecs, "_p_lo", "_v_lo", "_t_lo")])
        self._rep_buf = np.empty((n, 4))
        # The 16-bit lanes, read through a fixed view of a fixed buffer (refilled in place).
        self._rep_bytes = bytearray(8 * n)
        self._rep_raw = np.ndarray((n, 4), _U16, self._rep_bytes, 8 * n - 2, (-8, -2))
        self._rep_masks = (_lanes(n, 64, 12, 0), _lanes(n, 64, 12, 12), _lanes(n, 64, 24, 24))
        self._rep_decoding = (
            *self._rep_masks,
            n,
            8 * n - 2,
            self._rep_bytes,
            self._rep_raw,
            self._rep_buf,
            self._rep_scale,
            self._rep_lo,
            8 * n,
        )
        # Commands, joint side: columns p, v, kp, kd, t; joined with 8 pad bytes a command
        # fills the low half of a 128-bit lane (p<<48 | v<<36 | kp<<24 | kd<<12 | t).
        # (computed as rows p, v, kp, kd, t of a (5, n) array: contiguous rows make the
        # cheapest numpy operands; the (n, 5) result is its transpose)
        self._cmd_scale = _table(codecs, "_p_s", "_v_s", "_kp_s", "_kd_s", "_t_s").T.copy()
        self._cmd_lo = _table(codecs, "_p_lo", "_v_lo", "_kp_lo", "_kd_lo", "_t_lo").T.copy()
        self._cmd_buf = np.empty((5, n))
        self._cmd_bytes = bytearray(16 * n)
        self._cmd_raw = np.ndarray((5, n), _U16, self._cmd_bytes, 16 * n - 8, (-2, -16))
        self._cmd_masks = tuple(
            _lanes(n, 128, bits, shift)
            for bits, shift in ((12, 0), (12, 12), (12, 24), (12, 36), (16, 48))
        )
        self._eights = [COMMAND_DLC] * n
        # Replies, joint side: clamp to [lo, hi], raw = int((x - lo) * q + 0.5); the raw
        # counts go to 16-bit lanes t, v, p, id (last joint first in memory: the integer
        # read little-endian then has the first joint in its most significant lane).
        self._rep_lanes = np.zeros((n, 4), dtype=_U16)
        self._rep_lanes[::-1, 3] = self.motor_ids
        lanes = self._rep_lanes[::-1, 2::-1]  # columns p, v, t
        # Fast path: a = x - lo in the middle of a stack [0, a, b_hi], one comparison
        # tests 0 <= a <= b_hi with b_hi just below fl(hi - lo): exact for lo, strict and
        # conservative for hi (rounding is monotonic; x == hi itself is clamped, which
        # gives the same frame). Anything else (out of range, NaN) is clamped.
        hi = _table(codecs, "_p_hi", "_v_hi", "_t_hi")
        lo = _table(codecs, "_p_lo", "_v_lo", "_t_lo")
        q = _table(codecs, "_p_q", "_v_q", "_t_q")
        b_hi = np.array(
            [[math.nextafter(h - v, -math.inf) for h, v in zip(hr, lr, strict=True)]
             for hr, lr in zip(hi.tolist(), lo.tolist(), strict=True)]
        )  # fmt: skip
        self._rep_tables = (
            self._reply_tables(hi, lo, q, b_hi, lanes),
            self._reply_tables(hi.T, lo.T, q.T, b_hi.T, lanes.T),
        )
        self._rep_pack_masks = (
            _lanes(n, 64, 12, 0),
            _lanes(n, 64, 12, 16),
            _lanes(n, 64, 24, 32),
        )
        self._rep_unpack = struct.Struct("2x6s" * n).unpack

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return f"JointBatch(motor_ids={self.motor_ids})"

    @staticmethod
    def _reply_tables(
        hi: np.ndarray, lo: np.ndarray, q: np.ndarray, b_hi: np.ndarray, lanes: np.ndarray
    ) -> tuple:
        """Operands of encode_replies for one layout of the values, all row-major."""
        stack = np.zeros((3, *hi.shape))
        stack[2] = b_hi
        ok = np.empty((2, *hi.shape), dtype=bool)
        return (
            np.ascontiguousarray(hi),
            np.ascontiguousarray(lo),
            np.ascontiguousarray(q),
            np.full(hi.shape, 0.5),
            stack[1],
            stack[:-1],
            stack[1:],
            ok,
            bytes([True]) * ok.size,
            np.empty(hi.shape),
            np.empty(hi.shape, dtype=bool),
            lanes,
        )

    # ------------------------------------------------------------------ host side

    def decode_replies(self, frames: Sequence[bytes | bytearray]) -> np.ndarray:
        """``(n, 4)`` array: motor id, position, velocity, torque of reply ``frames[i]``
        decoded with joint i's ranges. Raises :class:`FrameError` unless every frame is
        6 bytes, ValueError for a wrong number of frames. The motor id is not checked
        against the joint's: compare column 0 with :attr:`motor_ids` where it matters."""
        mt, mv, mpi, n, joined_size, lanes, raw, buf, scale, lo, size = self._rep_decoding
        joined = _REPLY_PAD.join(frames)
        # n frames of at most 6 bytes that join to n * 6 bytes (+ pads): all are 6 bytes
        if len(frames) != n or len(joined) != joined_size or max(map(len, frames)) != REPLY_DLC:
            raise _length_error(frames, n, REPLY_DLC, "reply")
        w = _from_bytes(joined, "big")
        w = (w & mt) | ((w & mv) << 4) | ((w & mpi) << 8)
        lanes[:] = w.to_bytes(size, "little")
        buf[...] = raw
        out = _mul(buf, scale)
        return _add(out, lo, out=out)

    # ------------------------------------------------------------------ joint side

    def decode_commands(
        self, frames: Sequence[bytes | bytearray], out: np.ndarray | None = None
    ) -> np.ndarray:
        """``(n, 5)`` array: position, velocity, kp, kd, torque of command ``frames[i]``
        decoded with joint i's ranges (the joint controller's view), written into
        ``out`` (a float ``(n, 5)`` array, fastest as the transpose of a row-major
        ``(5, n)`` one) if given. Raises :class:`FrameError` unless
        every frame is 8 bytes. Special frames are valid bit patterns too: sort them out
        first (:func:`decode_special`)."""
        n = self.n
        if list(map(len, frames)) != self._eights:
            raise _length_error(frames, n, COMMAND_DLC, "command")
        mt, mkd, mkp, mv, mp = self._cmd_masks
        w = _from_bytes(_COMMAND_PAD.join(frames), "big")
        w = (w & mt) | ((w & mkd) << 4) | ((w & mkp) << 8) | ((w & mv) << 12) | ((w & mp) << 16)
        self._cmd_bytes[:] = w.to_bytes(16 * n, "little")
        buf = self._cmd_buf
        buf[...] = self._cmd_raw
        if out is None:
            rows = _mul(buf, self._cmd_scale)
            return _add(rows, self._cmd_lo, out=rows).T
        rows = out.T  # a transposed row-major (5, n) array is the fastest out
        _mul(buf, self._cmd_scale, out=rows)
        _add(rows, self._cmd_lo, out=rows)
        return out

    def encode_replies(self, values: np.ndarray) -> list[bytes]:
        """The n reply frames of ``values``, an ``(n, 3)`` array of motor position,
        velocity and torque per joint, each clamped to its joint's ranges (as the
        firmware does). Raises :class:`NonFiniteTargetError` for NaN or infinity."""
        n = self.n
        if type(values) is not np.ndarray or values.dtype != _F64:
            values = np.asarray(values, dtype=_F64)
        if values.shape != (n, 3):
            raise ValueError(f"reply values: expected shape ({n}, 3), got {values.shape}")
        # Row-major (n, 3) or the transpose of a row-major (3, n): the same operations
        # on tables of the matching layout (small strided 2-D operands cost numpy twice).
        if values.flags.c_contiguous:
            v = values
            hi, lo, q, half, a, s_lo, s_hi, ok, all_ok, work, finite, lanes = self._rep_tables[0]
        else:
            v = values.T if values.T.flags.c_contiguous else np.ascontiguousarray(values.T)
            hi, lo, q, half, a, s_lo, s_hi, ok, all_ok, work, finite, lanes = self._rep_tables[1]
        _sub(v, lo, out=a)
        if _le(s_lo, s_hi, out=ok).tobytes() == all_ok:  # all inside the ranges
            r = _mul(a, q, out=work)
        else:
            if _isfinite(v, out=finite).tobytes() != all_ok[: finite.size]:
                i, k = np.argwhere(~np.isfinite(values))[0].tolist()
                name = ("position", "velocity", "torque")[k]
                raise NonFiniteTargetError(f"reply {i}: {name} = {values[i, k]!r} is not finite")
            r = _minimum(v, hi, out=work)
            _maximum(r, lo, out=r)
            _sub(r, lo, out=r)
            _mul(r, q, out=r)
        _add(r, half, out=r)
        lanes[...] = r  # truncation = int() of the positive raw values
        mt, mv, mpi = self._rep_pack_masks
        w = _from_bytes(self._rep_lanes.tobytes(), "little")
        w = (w & mt) | ((w & mv) >> 4) | ((w & mpi) >> 8)
        return list(self._rep_unpack(w.to_bytes(8 * n, "big")))


class CommandBatch:
    """Encode one command per joint for a fixed list of joints, all at once.

    ``commands[i]`` is joint i's (position, velocity, kp, kd, torque) in model space; the
    model-to-motor map of each joint is ``motor = direction * q + offset`` for the
    position and ``direction *`` velocity and torque. ``lower``/``upper`` are optional
    model-space position limits applied before the quantisation range.

    :meth:`encode` returns the frames' data bytes, None for a joint whose command was
    not finite. After each call :attr:`clamped` lists ``(index, mask, at_limit)`` of
    the joints whose values were clamped (mask: CLAMP_* bits of the quantisation
    range; at_limit: the position was clamped to lower/upper) and :attr:`rejected`
    the indices of the non-finite ones.

    Every frame is bit for bit the one of the per-joint path: clamp the position to
    [lower, upper], then ``JointCodec.encode_command(direction * p + offset,
    direction * v, kp, kd, direction * t)``. The common case (every value in range) is
    vectorised: the mapping, an exact range test, the quantisation and the bit packing
    of all joints in about ten numpy operations; joints with a value out of range or
    not finite take the per-joint path.
    """

    __slots__ = (
        "_a",
        "_b_hi",
        "_b_lo",
        "_codecs",
        "_d",
        "_dirs",
        "_encoding",
        "_fives",
        "_half",
        "_lanes",
        "_limits",
        "_lo",
        "_masks",
        "_mode",
        "_n",
        "_o",
        "_offs",
        "_ok",
        "_ok_all",
        "_packing",
        "_q",
        "_r",
        "_shape",
        "clamped",
        "rejected",
    )

    def __init__(
        self,
        codecs: Sequence[JointCodec],
        direction: Sequence[float] | None = None,
        offset: Sequence[float] | None = None,
        lower: Sequence[float] | None = None,
        upper: Sequence[float] | None = None,
    ) -> None:
        codecs = tuple(codecs)
        n = self._n = len(codecs)
        if n == 0:
            raise ValueError("a command batch needs at least one JointCodec")
        dirs = [1.0] * n if direction is None else [float(d) for d in direction]
        offs = [0.0] * n if offset is None else [float(o) for o in offset]
        los = [-math.inf] * n if lower is None else [float(x) for x in lower]
        his = [math.inf] * n if upper is None else [float(x) for x in upper]
        if not (len(dirs) == len(offs) == len(los) == len(his) == n):
            raise ValueError("codecs, direction, offset, lower and upper need equal lengths")
        for c, d, o, lo, hi in zip(codecs, dirs, offs, los, his, strict=True):
            if d == 0.0 or not math.isfinite(d) or not math.isfinite(o):
                raise ValueError(f"direction {d} / offset {o} of motor {c.motor_id} invalid")
            if not lo <= hi:
                raise ValueError(f"limits {lo} .. {hi} of motor {c.motor_id} invalid")
        self._codecs = codecs
        self._dirs = tuple(dirs)
        self._offs = tuple(offs)
        self._limits = tuple(zip(los, his, strict=True))
        # The model-to-motor map as the per-joint path computes it, with the operations
        # it needs: none (identity), d * x, or d * x + o. With |d| = 1 and a sane offset
        # it cannot overflow; otherwise (mode 3) it runs with overflow warnings off.
        if all(d == 1.0 for d in dirs) and not any(offs):
            self._mode = 0
        elif any(abs(d) != 1.0 for d in dirs) or any(abs(o) > 1e300 for o in offs):
            self._mode = 3
        elif not any(offs):
            self._mode = 1
        else:
            self._mode = 2
        ones = [1.0] * n
        self._d = np.array([dirs, dirs, ones, ones, dirs]).T.copy()
        self._o = np.zeros((n, 5))
        self._o[:, 0] = offs
        self._lo = _table(codecs, "_p_lo", "_v_lo", "_kp_lo", "_kd_lo", "_t_lo")
        hi = _table(codecs, "_p_hi", "_v_hi", "_kp_hi", "_kd_hi", "_t_hi")
        self._q = _table(codecs, "_p_q", "_v_q", "_kp_q", "_kd_q", "_t_q")
        self._half = np.full((n, 5), 0.5)
        # Vectorised range test on a = m - lo, m the motor values as the per-joint path
        # computes them and lo the quantisation range's lower ends: b_lo <= a <= b_hi in
        # one comparison of the stacked [b_lo, a, b_hi][:-1] <= [b_lo, a, b_hi][1:]. The
        # bounds are exact or strict and conservative: a >= 0 is exactly m >= lo; rounding
        # is monotonic, so m > hi would give a >= fl(hi - lo): a < fl(hi - lo) proves
        # m <= hi (m == hi itself takes the per-joint path, which gives the same frame).
        # Joint limits alike: x < lower implies m(x) <= m(lower) for d > 0 (>= for d < 0),
        # so a > fl(m(lower) - lo) proves x >= lower.
        stack = np.zeros((3, n, 5))
        stack[2] = [
            [math.nextafter(h - lo, -math.inf) for lo, h in zip(row_lo, row_hi, strict=True)]
            for row_lo, row_hi in zip(self._lo.tolist(), hi.tolist(), strict=True)
        ]
        for i, (d, (lo, up)) in enumerate(zip(dirs, self._limits, strict=True)):
            p_lo = float(self._lo[i, 0])
            a_lo, a_up = self._map(i, lo) - p_lo, self._map(i, up) - p_lo
            if d < 0:
                a_lo, a_up = a_up, a_lo
            stack[0, i, 0] = max(0.0, math.nextafter(a_lo, math.inf))
            stack[2, i, 0] = min(stack[2, i, 0], math.nextafter(a_up, -math.inf))
        self._a = stack[1]  # the current call's m - lo
        self._b_lo = stack[:-1]
        self._b_hi = stack[1:]
        self._ok = np.empty((2, n, 5), dtype=bool)
        self._ok_all = bytes([True]) * self._ok.size
        self._shape = (n, 5)
        self._r = np.empty((n, 5))
        # Raw counts in 16-bit lanes p, v, kp, kd, t: one 80-bit lane per joint of the
        # integer read little-endian (joint 0 in the lowest); the masks and shifts move
        # them to the command layout p<<48 | v<<36 | kp<<24 | kd<<12 | t in its low 64 bits.
        self._lanes = np.zeros((n, 5), dtype=_U16)
        self._masks = (
            _lanes(n, 80, 16, 0),
            _lanes(n, 80, 12, 16),
            _lanes(n, 80, 12, 32),
            _lanes(n, 80, 12, 48),
            _lanes(n, 80, 12, 64),
        )
        self._packing = (
            self._a,
            self._r,
            self._q,
            self._half,
            self._lanes,
            *self._masks,
            struct.Struct("2x8s" * n).unpack,
            10 * n,
        )
        self._fives = [5] * n
        self._encoding = (
            self._a,
            self._lo,
            self._d,
            self._o,
            self._mode,
            self._b_lo,
            self._b_hi,
            self._ok,
            self._ok_all,
            self._shape,
        )
        self.clamped: list[tuple[int, int, bool]] = []
        self.rejected: list[int] = []

    def __len__(self) -> int:
        return self._n

    def _map(self, i: int, x: float) -> float:
        """Model -> motor position of joint i, with the operations of the fast path."""
        if self._mode == 0:
            return x
        if self._mode == 1:
            return self._dirs[i] * x
        return self._dirs[i] * x + self._offs[i]  # modes 2 and 3

    def encode(self, commands: Sequence[Sequence[float]] | np.ndarray) -> list[bytes | None]:
        """Data bytes of one command per joint; ``commands`` is a sequence of n
        (position, velocity, kp, kd, torque) in model space, or an ``(n, 5)`` array
        (the fastest form). Never raises for the values themselves; ValueError for a
        wrong shape."""
        a, lo, d, o, mode, b_lo, b_hi, ok, ok_all, shape = self._encoding
        x = commands
        if type(x) is not np.ndarray or x.shape != shape or x.dtype is not _F64:
            x = self._as_array(x)
        if mode == 0:
            _sub(x, lo, out=a)
        elif mode == 3:
            with np.errstate(over="ignore", invalid="ignore"):
                _mul(x, d, out=a)
                _add(a, o, out=a)
                _sub(a, lo, out=a)
        else:
            _mul(x, d, out=a)
            if mode == 2:
                _add(a, o, out=a)
            _sub(a, lo, out=a)
        if _le(b_lo, b_hi, out=ok).tobytes() != ok_all:  # cheaper than a count
            return self._encode_mixed(x)
        if self.clamped:
            self.clamped = []
        if self.rejected:
            self.rejected = []
        return self._pack()

    def _as_array(self, commands: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        n = self._n
        if isinstance(commands, np.ndarray):
            if commands.shape != (n, 5):
                raise ValueError(f"commands: expected shape ({n}, 5), got {commands.shape}")
            return commands if commands.dtype == _F64 else commands.astype(_F64)
        if len(commands) != n:
            raise ValueError(f"commands: expected {n} joints, got {len(commands)}")
        try:
            sized = list(map(len, commands)) == self._fives
        except TypeError:  # rows without len(): any iterables of 5
            commands = [tuple(c) for c in commands]
            sized = list(map(len, commands)) == self._fives
        if not sized:
            bad = next(i for i, c in enumerate(commands) if len(c) != 5)
            raise ValueError(f"commands[{bad}] must have 5 values, got {len(commands[bad])}")
        return np.fromiter(_chain(commands), _F64, 5 * n).reshape(n, 5)

    def _pack(self) -> list[bytes | None]:
        """Quantise and pack ``self._a`` (every value in range)."""
        a, r, q, half, lanes, mp, mv, mkp, mkd, mt, unpack, size = self._packing
        _mul(a, q, out=r)
        _add(r, half, out=r)
        lanes[...] = r  # truncation = int() of the positive raw values
        w = _from_bytes(lanes.tobytes(), "little")
        w = (
            ((w & mp) << 48)
            | ((w & mv) << 20)
            | ((w & mkp) >> 8)
            | ((w & mkd) >> 36)
            | ((w & mt) >> 64)
        )
        frames = list(unpack(w.to_bytes(size, "big")))  # last joint first
        frames.reverse()
        return frames

    def _encode_mixed(self, x: np.ndarray) -> list[bytes | None]:
        """Some joint failed the range test: the others vectorised, it per joint."""
        self.clamped = []
        self.rejected = []
        bad = np.flatnonzero(~self._ok.all(axis=(0, 2))).tolist()
        self._a[bad] = 0.0  # any in-range value: its frame is replaced below
        frames = self._pack()
        rows = x.tolist()
        for i in bad:
            frames[i] = self._encode_one(i, *rows[i])
        return frames

    def _encode_one(
        self, i: int, p: float, v: float, kp: float, kd: float, t: float
    ) -> bytes | None:
        """The per-joint path: limits, then the joint's codec on the motor values."""
        if not (
            math.isfinite(p)
            and math.isfinite(v)
            and math.isfinite(kp)
            and math.isfinite(kd)
            and math.isfinite(t)
        ):
            self.rejected.append(i)
            return None
        lo, hi = self._limits[i]
        at_limit = False
        if p < lo:
            p, at_limit = lo, True
        elif p > hi:
            p, at_limit = hi, True
        d, o = self._dirs[i], self._offs[i]
        try:
            data, mask = self._codecs[i].encode_command(d * p + o, d * v, kp, kd, d * t)
        except NonFiniteTargetError:  # the map overflowed (|value| near 1e308)
            self.rejected.append(i)
            return None
        if mask or at_limit:
            self.clamped.append((i, mask, at_limit))
        return data
