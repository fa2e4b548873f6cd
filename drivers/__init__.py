"""python-can drivers: the joint protocol, the sensor frames and bus supervision.

* :mod:`drivers.codec` - MIT mini-cheetah joint frames, both directions
  (:class:`JointCodec`, :class:`CommandBatch`, special frames).
* :mod:`drivers.sensors` - attitude and gyro frames, both directions, and
  :class:`SensorReader` (latest samples with staleness).
* :mod:`drivers.bus` - :class:`BusManager`: one supervised python-can Bus + Notifier per
  channel, error frames, send errors, reopen with backoff, bus load, :class:`EventLog`.
* :mod:`drivers.joint_bus` - :class:`JointBus`: ``cycle(targets, timeout)``, enable,
  disable, per-joint counters.
* :mod:`drivers.dbc` - :func:`generate_dbc`, the DBC text of a config.
* :mod:`drivers.robot_buses` - :class:`RobotBuses`: BusManager, JointBus and SensorReader
  wired for one config.
"""

from .bus import BusManager, CanChannel, DriverEvent, EventLog, decode_error_frame, frame_bits
from .codec import (
    CommandBatch,
    FrameError,
    JointBatch,
    JointCodec,
    MitCommand,
    MitReply,
    NonFiniteTargetError,
    Ranges,
    SpecialCommand,
    decode_special,
    special_frame,
)
from .dbc import generate_dbc
from .joint_bus import CycleResult, JointBus, JointState, JointTarget, SequenceResult
from .robot_buses import RobotBuses
from .sensors import (
    AttitudeFrame,
    GyroFrame,
    SensorReader,
    SensorSnapshot,
    decode_attitude,
    decode_gyro,
    encode_attitude,
    encode_gyro,
)

__all__ = [
    "AttitudeFrame",
    "BusManager",
    "CanChannel",
    "CommandBatch",
    "CycleResult",
    "DriverEvent",
    "EventLog",
    "FrameError",
    "GyroFrame",
    "JointBatch",
    "JointBus",
    "JointCodec",
    "JointState",
    "JointTarget",
    "MitCommand",
    "MitReply",
    "NonFiniteTargetError",
    "Ranges",
    "RobotBuses",
    "SensorReader",
    "SensorSnapshot",
    "SequenceResult",
    "SpecialCommand",
    "decode_attitude",
    "decode_error_frame",
    "decode_gyro",
    "decode_special",
    "encode_attitude",
    "encode_gyro",
    "frame_bits",
    "generate_dbc",
    "special_frame",
]
