"""The config schema: one frozen dataclass per section, every key with its default,
type, range or choices (:func:`key`). Loading and export are in :mod:`.loading`.

Configuration: TOML files loaded into typed, frozen dataclasses.

Every key has a default (the values of TITAN-VIII as approximated in
``configs/titan8.toml``), a type, and where it matters a range or a set of
allowed values. Units are in the key names (``_m``, ``_s``, ``_hz``, ``_kg``,
``_deg``, ``_rad``, ``_nm``) or in the field's doc.

Loading never half-succeeds: unknown keys (with a "did you mean"), wrong types,
out-of-range values and inconsistent combinations raise :class:`ConfigError`,
whose message names the file, the dotted key, the value and what is allowed.
The CLI turns it into exit status 2.

Adding a key: add a field with :func:`key` to the section's dataclass. The
loader, ``check-config``, ``--set`` and the README's table are driven by it.

Why one module: it is the one list of every key (the reference in docs/configuration.md
is generated from it); split by section it would scatter the cross-section checks and
the one place a user reads to find a key.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


class ConfigError(ValueError):
    """A configuration value that cannot be accepted.

    ``source`` is the file (or ``--set``), ``key`` the dotted key, ``value`` the
    offending value and ``allowed`` a description of what would be accepted. The message
    is one line (line breaks and control characters escaped, long values shortened) so that
    the CLI's one-line error stays one line whatever the input.
    """

    def __init__(self, source: str, key: str, value: Any, allowed: str) -> None:
        self.source, self.key, self.value, self.allowed = source, key, value, allowed
        shown = "(missing)" if value is MISSING else _show(value)
        text = f"{_one_line(source)}: {_one_line(key)} = {shown}: {_one_line(allowed)}"
        super().__init__(text)


MISSING = object()

_SHOW_CHARS = 200  # a value in an error message is cut after this many characters
_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxstring, _SHOW.maxother = 3, 160, 160
_SHOW.maxlist = _SHOW.maxtuple = _SHOW.maxdict = 12


def _show(value: Any, level: int = 0) -> str:
    """A value as the user wrote it (TOML spelling), shortened: a value from a broken file
    may be megabytes long or nested hundreds of levels deep."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        if level >= _SHOW.maxlevel:
            text = "[...]"
        else:
            items = [_show(v, level + 1) for v in value[: _SHOW.maxlist]]
            text = "[" + ", ".join(items) + (", ..." if len(value) > _SHOW.maxlist else "") + "]"
    else:
        text = _SHOW.repr(value)
    if len(text) > _SHOW_CHARS:
        text = text[:_SHOW_CHARS] + "..."
    return text


def _one_line(text: str) -> str:
    """``text`` without line breaks (runs of whitespace become one space; zenoh's parse
    errors span lines) and with other control characters or lone surrogates escaped."""
    text = " ".join(str(text).split())
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def key(
    default: Any,
    doc: str,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
    max_exclusive: bool = False,
    choices: Sequence[Any] | None = None,
    length: int | None = None,
    pattern: str | None = None,
    values: str | None = None,
) -> Any:
    """A config field with its documentation and limits (ranges apply to numbers
    and to every element of a tuple of numbers; ``pattern``, a regular expression, to the
    whole of a string; ``values``, for a :class:`Table`: ``"scalar"`` or ``"table"`` of
    scalar tables)."""
    meta = {
        "doc": doc,
        "min": min,
        "max": max,
        "min_exclusive": min_exclusive,
        "max_exclusive": max_exclusive,
        "choices": tuple(choices) if choices is not None else None,
        "length": length,
        "pattern": pattern,
        "values": values,
    }
    if isinstance(default, list):
        raise TypeError("use a tuple default for list-valued keys (configs are frozen)")
    return field(default=default, metadata=meta)


class Table(Mapping[str, Any]):
    """A free-form TOML table, frozen (configs are): keys a user names, not the schema, e.g.
    python-can keyword arguments. Values are TOML scalars, or Tables for a table of tables
    (the loader checks which, :func:`key`'s ``values``)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[str, Any] | None = None) -> None:
        self._items = dict(items or {})

    def __getitem__(self, name: str) -> Any:
        return self._items[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._items.items())))

    def __repr__(self) -> str:
        return f"Table({self._items!r})"


def _section(factory: Any, doc: str) -> Any:
    return field(default_factory=factory, metadata={"doc": doc, "section": True})


# --------------------------------------------------------------------------- schema

LEGS = ("fl", "fr", "rl", "rr")
"""Leg names: front-left, front-right, rear-left, rear-right (x forward, y left)."""

JOINTS_PER_LEG = ("hip_yaw", "hip_pitch", "knee")
"""TITAN-VIII leg joints: j1 turns the leg plane about the vertical axis, j2 and j3
lift and extend the leg in that plane (sprawling-leg, GDA-like layout)."""

ROBOT_ID_PATTERN = r"[A-Za-z0-9_.-]{1,64}"
"""What ``robot.id`` may be (:class:`RobotConfig`; the loader and the Zenoh key space,
``telemetry.session.KeySpace``, both check this one rule): one Zenoh key chunk (no ``/``,
wildcards or ``@``), a file name part as it is (the MCAP files start with it) and plain
ASCII, so every tool prints and types it the same way."""


@dataclass(frozen=True)
class RobotConfig:
    """The controller's model of the robot. All geometry is an approximation of
    TITAN-VIII (the paper gives no masses or lengths; see configs/titan8.toml)."""

    id: str = key(
        "titan8",
        "robot id: the Zenoh key space titan/<id>/... and the start of the MCAP file names",
        pattern=ROBOT_ID_PATTERN,
    )
    body_mass_kg: float = key(11.0, "mass of the body without legs", min=0.1, max=100)
    hip_yaw_mass_kg: float = key(0.5, "mass of each hip link (j1 to j2)", min=0.0, max=20)
    thigh_mass_kg: float = key(1.0, "mass of each thigh (j2 to j3)", min=0.0, max=20)
    shank_mass_kg: float = key(0.5, "mass of each shank (j3 to foot)", min=0.0, max=20)
    body_length_m: float = key(0.50, "body box length along x", min=0.05, max=2)
    body_width_m: float = key(0.30, "body box width along y", min=0.05, max=2)
    body_thickness_m: float = key(0.10, "body box thickness along z", min=0.01, max=1)
    hip_x_m: float = key(0.20, "|x| of the hip yaw axes from the body centre", min=0.0, max=1)
    hip_y_m: float = key(0.15, "|y| of the hip yaw axes from the body centre", min=0.0, max=1)
    coxa_m: float = key(0.06, "horizontal offset from j1 axis to j2 axis", min=0.0, max=1)
    thigh_m: float = key(0.25, "length j2 to j3", min=0.01, max=2)
    shank_m: float = key(0.28, "length j3 to the sole", min=0.01, max=2)
    foot_x_m: float = key(0.20, "|x| of the nominal stance foot from the body centre", min=0.0)
    foot_y_m: float = key(0.35, "|y| of the nominal stance foot from the body centre", min=0.0)
    body_height_m: float = key(
        0.25, "nominal height of the body centre over flat ground", min=0.05, max=1.5
    )

    @property
    def total_mass_kg(self) -> float:
        leg = self.hip_yaw_mass_kg + self.thigh_mass_kg + self.shank_mass_kg
        return self.body_mass_kg + 4 * leg

    @property
    def support_diagonal_deg(self) -> float:
        """Angle of the nominal support diagonal from the lateral (y) axis (paper's theta)."""
        return math.degrees(math.atan2(self.foot_x_m, self.foot_y_m))

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        reach = self.thigh_m + self.shank_m
        dy = self.foot_y_m - self.hip_y_m - self.coxa_m
        dx = self.foot_x_m - self.hip_x_m
        dist = math.sqrt(dx * dx + dy * dy + self.body_height_m**2)
        if dist >= reach:
            yield (
                "body_height_m",
                self.body_height_m,
                f"the nominal stance foot is {dist:.3f} m from the thigh joint but the "
                f"leg reaches only thigh_m + shank_m = {reach:.3f} m",
            )


@dataclass(frozen=True)
class GaitConfig:
    """Gait and body trajectory (Sec. 2 of the paper)."""

    duty_factor: float = key(
        0.5, "fraction of the cycle each leg supports (0.5 = trot)", min=0.5, max=0.75
    )
    cycle_s: float = key(1.0, "walking cycle T", min=0.1, max=60, min_exclusive=True)
    speed_mps: float = key(0.2, "commanded mean walking speed V = L/T", min=0.0, max=1.0)
    lift_height_m: float = key(0.05, "swing foot lift height", min=0.0, max=0.3)
    transition_max_s: float = key(
        1.5,
        "longest four-leg pre-sway before a walk and post-sway after it: they last "
        "min(cycle_s, this) (a quintic over a long cycle swings the body far off the "
        "stance to reach the sway's start acceleration)",
        min=0.1,
        max=60.0,
    )
    torque_check: str = key(
        "refuse",
        "a walk whose feedforward exceeds the actuators' torque (gait.max_torque_fraction, "
        "actuator.*_torque_nm): refuse it, or walk it and report the excess (the scenarios' "
        "torque_check key; for comparing trajectories the actuators cannot all carry)",
        choices=("refuse", "report"),
    )
    max_torque_fraction: float = key(
        0.9,
        "a walk is refused when its feedforward torque of any joint exceeds this fraction "
        "of the joint's actuator.peak_torque_nm (the rest is the PD loop's and the "
        "feedback's), or its rms over a cycle exceeds actuator.continuous_torque_nm",
        min=0.1,
        max=1.0,
    )
    sway: str = key(
        "3d",
        "body trajectory: 3d = lateral+longitudinal+vertical (optimum), "
        "lateral_longitudinal, lateral (conventional), none (straight line)",
        choices=("3d", "lateral_longitudinal", "lateral", "none"),
    )
    sway_point: str = key(
        "com",
        "the point that follows the sway trajectory: com = the centre of mass of body and "
        "legs (masses from [robot]; the body is placed under it), body = the body centre "
        "as a point mass (the paper's model)",
        choices=("com", "body"),
    )
    sway_window: str = key(
        "two_leg",
        "generalized trot (duty factor > 0.5): the sway over the two-leg window of each half "
        "cycle and a shift between the diagonals in the three-leg phases (two_leg), or the "
        "sway over the whole half cycle (half)",
        choices=("two_leg", "half"),
    )
    pattern: str = key(
        "generalized",
        "generalized trot (duty factor 0.5..0.75) or intermittent trot",
        choices=("generalized", "intermittent"),
    )
    # Velocity commands while walking (cmd velocity, runtime/core.py): the limits a
    # command may ask for, and how fast the walk follows it at its cycle boundaries.
    max_speed_mps: float = key(
        0.3,
        "largest forward speed a velocity command may ask (vx_mps in [0, this]; backwards "
        "walking is not built)",
        min=0.0,
        max=1.0,
    )
    max_yaw_rate_radps: float = key(
        0.3,
        "largest yaw rate a velocity command may ask (wz_radps in [-this, this], positive "
        "turns left)",
        min=0.0,
        max=2.0,
    )
    max_accel_mps2: float = key(
        0.1,
        "speed changes while walking: at each cycle boundary the walk's speed moves toward "
        "the commanded one by at most this times the cycle, blended over the next cycle",
        min=0.001,
        max=2.0,
    )
    max_yaw_accel_radps2: float = key(
        0.3,
        "yaw-rate changes while walking: at most this times the cycle per cycle boundary",
        min=0.001,
        max=5.0,
    )
    heading_gain_per_s: float = key(
        0.5,
        "heading correction while walking: the planned yaw rate adds this times the "
        "difference between the commanded heading (the integral of the commanded yaw rate) "
        "and the measured yaw, so that a straight walk stays straight; 0 disables it",
        min=0.0,
        max=5.0,
    )
    max_heading_correction_radps: float = key(
        0.1, "bound of the heading correction's yaw rate", min=0.0, max=1.0
    )
    # Swing-leg recovery path (control/swing.py) and the speed law of the duty factor
    # (control/gait.py duty_factor_for_speed).
    liftoff_fraction: float = key(
        0.2, "fraction of the swing after lift-off in which the foot only rises", min=0.0, max=0.45
    )
    touchdown_fraction: float = key(
        0.2,
        "fraction of the swing before touch-down in which the foot only descends",
        min=0.0,
        max=0.45,
    )
    stretch_m: float = key(
        0.0,
        "lateral outward stretch of the swing foot peaking mid-swing, to raise the swing "
        "legs' inertia (Fig. 16(b)); 0 = plain recovery path",
        min=0.0,
        max=0.3,
    )
    crawl_speed_mps: float = key(
        0.05, "duty_factor_for_speed: duty factor 0.75 at or below this speed", min=0.0, max=1.0
    )
    trot_speed_mps: float = key(
        0.25, "duty_factor_for_speed: duty factor 0.5 at or above this speed", min=0.0, max=1.0
    )

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        if self.liftoff_fraction + self.touchdown_fraction > 0.9:
            yield (
                "touchdown_fraction",
                self.touchdown_fraction,
                f"liftoff_fraction + touchdown_fraction must be <= 0.9 (leaves the "
                f"horizontal transfer of the swing), liftoff_fraction = "
                f"{self.liftoff_fraction}",
            )
        if self.trot_speed_mps <= self.crawl_speed_mps:
            yield (
                "trot_speed_mps",
                self.trot_speed_mps,
                f"must be greater than crawl_speed_mps = {self.crawl_speed_mps}",
            )


@dataclass(frozen=True)
class ActuatorConfig:
    """The joint modules, shared by all joints unless a joint overrides them: their torque
    limits (physics: the motor, gearing and driver; the simulator's actuators and the
    planner's feasibility check use them) and the MIT protocol's quantisation ranges
    (encoding only; values of the mini-cheetah SPIne, check your firmware). TITAN-VIII's
    torques are not published: 18 N m peak and 9 N m continuous are an approximation of
    joint modules of this size."""

    peak_torque_nm: float = key(
        18.0, "peak joint torque the actuator delivers (either sign)", min=0.1, max=1000.0
    )
    continuous_torque_nm: float = key(
        9.0,
        "torque the actuator sustains without overheating: the limit of the rms feedforward "
        "torque over a gait cycle",
        min=0.1,
        max=1000.0,
    )

    p_min_rad: float = key(-12.5, "position range minimum")
    p_max_rad: float = key(12.5, "position range maximum")
    v_min_radps: float = key(-65.0, "velocity range minimum")
    v_max_radps: float = key(65.0, "velocity range maximum")
    kp_min: float = key(0.0, "kp range minimum [N m/rad]", min=0.0)
    kp_max: float = key(500.0, "kp range maximum [N m/rad]", min=0.0)
    kd_min: float = key(0.0, "kd range minimum [N m s/rad]", min=0.0)
    kd_max: float = key(5.0, "kd range maximum [N m s/rad]", min=0.0)
    t_min_nm: float = key(-18.0, "feed-forward torque / reply torque range minimum")
    t_max_nm: float = key(18.0, "feed-forward torque / reply torque range maximum")

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        for lo, hi in (
            ("p_min_rad", "p_max_rad"),
            ("v_min_radps", "v_max_radps"),
            ("kp_min", "kp_max"),
            ("kd_min", "kd_max"),
            ("t_min_nm", "t_max_nm"),
        ):
            if getattr(self, lo) >= getattr(self, hi):
                yield (hi, getattr(self, hi), f"must be greater than {lo} = {getattr(self, lo)}")
        if self.continuous_torque_nm > self.peak_torque_nm:
            yield (
                "continuous_torque_nm",
                self.continuous_torque_nm,
                f"must be at most peak_torque_nm = {self.peak_torque_nm}",
            )
        reach = min(self.t_max_nm, -self.t_min_nm)
        if self.peak_torque_nm > reach:
            yield (
                "peak_torque_nm",
                self.peak_torque_nm,
                f"must be within the protocol's torque range (t_min_nm = {self.t_min_nm}, "
                f"t_max_nm = {self.t_max_nm}), which replies report torque in",
            )


@dataclass(frozen=True)
class JointConfig:
    """One joint controller: its name, CAN id, channel, limits and optional
    per-joint quantisation ranges (omitted keys come from [actuator])."""

    name: str = key("", "joint name <leg>_<joint>, e.g. fl_hip_yaw")
    id: int = key(
        1, "CAN id of the controller (standard 11-bit, command frame id)", min=1, max=0x7FF
    )
    channel: str = key("can0", "CAN channel the controller is on (one of can.channels)")
    lower_rad: float = key(-1.0, "lower joint limit")
    upper_rad: float = key(1.0, "upper joint limit")
    direction: int = key(1, "sign between model joint angle and motor angle", choices=(1, -1))
    offset_rad: float = key(0.0, "motor angle at model joint angle 0")
    ranges: ActuatorConfig | None = key(
        None, "quantisation ranges of this joint (default: [actuator])"
    )

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        legs = "|".join(LEGS)
        joints = "|".join(JOINTS_PER_LEG)
        leg, _, joint = self.name.partition("_")
        if leg not in LEGS or joint not in JOINTS_PER_LEG:
            yield ("name", self.name, f"must be <{legs}>_<{joints}>")
        if self.lower_rad >= self.upper_rad:
            yield (
                "upper_rad",
                self.upper_rad,
                f"must be greater than lower_rad = {self.lower_rad}",
            )


# Joint limits of the approximated TITAN-VIII leg (model angles, rad).
_JOINT_LIMITS = {"hip_yaw": (-1.0, 1.0), "hip_pitch": (-1.2, 1.5), "knee": (-2.6, 0.2)}


def default_joints() -> tuple[JointConfig, ...]:
    """Twelve joints, ids 1..12 in leg order fl, fr, rl, rr; one channel per leg."""
    out = []
    for i, leg in enumerate(LEGS):
        for k, j in enumerate(JOINTS_PER_LEG):
            lo, hi = _JOINT_LIMITS[j]
            out.append(
                JointConfig(
                    name=f"{leg}_{j}",
                    id=1 + 3 * i + k,
                    channel=f"can{i}",
                    lower_rad=lo,
                    upper_rad=hi,
                )
            )
    return tuple(out)


@dataclass(frozen=True)
class CanConfig:
    """The CAN buses (python-can; python-can's own config file and CAN_* environment
    variables are ignored: everything is here, docs/can.md)."""

    interface: str = key(
        "socketcan",
        "python-can interface name (one of can.interfaces.VALID_INTERFACES: python-can's "
        "own and those registered by packages, e.g. pcan, kvaser, slcan, gs_usb, "
        "socketcand); virtual = python-can's in-process bus, what run --sim uses",
        pattern=r"[A-Za-z0-9_.-]{1,64}",
    )
    channels: tuple[str, ...] = key(
        ("can0", "can1", "can2", "can3"),
        "channels to open, one python-can Bus each (the interface's channel names, e.g. "
        "can0, PCAN_USBBUS1, /dev/ttyACM0)",
    )
    bitrate: int = key(
        1_000_000,
        "bit rate of the links [bit/s]: passed to every Bus as bitrate (socketcan ignores "
        "it: there systemd-networkd sets it on the link), and the bus-load figure's base",
        min=10_000,
        max=8_000_000,
    )
    options: Table = key(
        Table(),
        "more keyword arguments of every channel's python-can Bus, e.g. fd = true, "
        "data_bitrate = 2000000 (the interface's own; TOML scalars)",
        values="scalar",
    )
    channel_options: Table = key(
        Table(),
        "keyword arguments of one channel's Bus over can.options: a table per channel "
        "name, e.g. [can.channel_options.can1] with index = 1 (gs_usb)",
        values="table",
    )
    master_id: int = key(
        0, "CAN id the joint controllers reply on (MIT: CAN_MASTER)", min=0, max=0x7FF
    )
    reply_timeout_s: float = key(
        0.0015, "deadline for all joint replies of one cycle", min=0.0001, max=0.1
    )
    reopen_backoff_s: tuple[float, ...] = key(
        (0.1, 0.5, 2.0),
        "backoff between attempts to reopen a failed channel (last value repeats)",
        min=0.0,
    )
    silent_after_s: float = key(0.5, "a channel with no frame for this long is reopened", min=0.01)

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        if not self.channels:
            yield ("channels", list(self.channels), "at least one channel")
        if len(set(self.channels)) != len(self.channels):
            yield ("channels", list(self.channels), "channels must be unique")
        if not self.reopen_backoff_s:
            yield ("reopen_backoff_s", list(self.reopen_backoff_s), "at least one value")
        valid = can_interfaces()
        if self.interface not in valid:
            yield ("interface", self.interface, "must be one of " + ", ".join(sorted(valid)))
        for name, opts in [("options", self.options), *self.channel_options.items()]:
            where = "options" if name == "options" else f"channel_options.{name}"
            for reserved in sorted(set(RESERVED_BUS_OPTIONS) & set(opts)):
                yield (
                    f"{where}.{reserved}",
                    opts[reserved],
                    f"is set by the daemon ({RESERVED_BUS_OPTIONS[reserved]})",
                )
        for name in self.channel_options:
            if name not in self.channels:
                yield (
                    f"channel_options.{name}",
                    dict(self.channel_options[name]),
                    "must name one of can.channels: " + ", ".join(self.channels),
                )


RESERVED_BUS_OPTIONS = {
    "interface": "can.interface",
    "bustype": "can.interface",
    "channel": "can.channels",
    "bitrate": "can.bitrate",
    "can_filters": "the receive filters of the expected ids",
    "receive_own_messages": "always false",
    "ignore_config": "always true: python-can's config file and environment are ignored",
    "config_context": "python-can's config file is ignored",
}
"""Keyword arguments of can.Bus that can.options may not set, and where they come from."""


def can_interfaces() -> frozenset[str]:
    """python-can's interface names: its own and those of the ``can.interface`` entry
    points of installed packages (this project's titan-virtual and titan-ipc too)."""
    from can.interfaces import VALID_INTERFACES

    return VALID_INTERFACES


@dataclass(frozen=True)
class SensorsConfig:
    """Attitude sensor and the two gyros (frames defined in configs/titan8.dbc)."""

    channel: str = key("can0", "channel the sensors are on")
    attitude_id: int = key(0x101, "CAN id of the attitude frame", min=1, max=0x7FF)
    gyro_roll_id: int = key(0x102, "CAN id of the roll-rate gyro frame", min=1, max=0x7FF)
    gyro_pitch_id: int = key(0x103, "CAN id of the pitch-rate gyro frame", min=1, max=0x7FF)
    stale_after_s: float = key(
        0.02, "a sample older than this marks the sensor stale", min=0.001, max=10
    )
    frozen_after: int = key(
        5,
        "this many samples with a repeated sequence counter mark the sensor frozen (stale)",
        min=1,
        max=1000,
    )
    rate_hz: float = key(
        500.0,
        "sample rate of the attitude sensor and the gyros: their sequence counters advance "
        "at it, which dates each sample for the delay check (sim: sim.sensor_rate_hz)",
        min=1,
        max=2000,
    )
    max_delay_s: float = key(
        0.01,
        "samples arriving this much later than the best latency seen (dated by their "
        "sequence counter at rate_hz) for stale_after_s mark the sensor delayed (stale)",
        min=0.0005,
        max=10,
    )


@dataclass(frozen=True)
class SimConfig:
    """The MuJoCo plant and its emulated CAN nodes (sim_bus/)."""

    physics_dt_s: float = key(0.001, "physics step", min=0.0001, max=0.002)
    seed: int = key(0, "seed for noise and rough terrain", min=0)
    terrain: str = key("flat", "ground", choices=("flat", "step", "rough"))
    step_height_m: float = key(0.03, "height of the step (terrain = step)", min=0.0, max=0.2)
    step_x_m: float = key(0.25, "x of the step's near edge from the start pose", min=-2, max=5)
    step_lean_deg: float = key(5.0, "lean of the step's top surface about x", min=-30, max=30)
    step_length_m: float = key(0.3, "length of the step along x", min=0.01, max=10)
    step_width_m: float = key(0.2, "width of the step along y", min=0.01, max=10)
    step_y_m: float = key(
        -0.35, "y of the step's centre line (default: under the right feet)", min=-5, max=5
    )
    rough_amplitude_m: float = key(0.01, "peak height of rough ground", min=0.0, max=0.1)
    sensor_rate_hz: float = key(500.0, "rate of attitude and gyro frames", min=1, max=2000)
    attitude_noise_deg: float = key(0.05, "attitude noise (1 sigma)", min=0.0, max=10)
    gyro_noise_degps: float = key(0.2, "gyro noise (1 sigma)", min=0.0, max=100)
    gyro_bias_degps: float = key(0.0, "gyro bias", min=-100, max=100)
    sensor_latency_s: float = key(0.002, "sensor latency", min=0.0, max=0.1)
    watchdog_s: float = key(
        0.1, "actuator watchdog: no command for this long -> damping", min=0.001, max=10
    )
    watchdog_kd: float = key(
        1.0, "damping gain the actuator applies after the watchdog", min=0.0, max=5
    )
    initial_tilt_deg: float = key(
        0.0,
        "initial tilt of the body about the horizontal axis tilt_axis_deg (default: roll)",
        min=-45,
        max=45,
    )
    tilt_axis_deg: float = key(
        0.0,
        "horizontal axis of the initial tilt, from +x towards +y "
        "(0: roll about x; about 60: the fl-rr support diagonal)",
        min=-180,
        max=180,
    )
    initial_pose: str = key(
        "stand",
        "start pose: stand = nominal stance (robot.foot_x_m, "
        "foot_y_m, body_height_m), sit = body resting on the ground",
        choices=("stand", "sit"),
    )
    sit_height_m: float = key(
        0.05,
        "body centre height over the soles in the sit pose "
        "(0.05: body and soles both on the ground)",
        min=0.02,
        max=0.5,
    )
    push_time_s: float = key(-1.0, "time of a push on the body (< 0: no push)")
    push_force_n: tuple[float, ...] = key(
        (0.0, 50.0, 0.0), "push force in the world frame", length=3
    )
    push_duration_s: float = key(0.1, "duration of the push", min=0.0, max=5)
    payload_kg: float = key(
        0.0,
        "a mass fixed to the body that the controller does not know (0: none)",
        min=0.0,
        max=20.0,
    )
    payload_offset_m: tuple[float, ...] = key(
        (0.0, 0.15, 0.06), "where the payload sits in the body frame (from its centre)", length=3
    )
    mass_scale: float = key(
        1.0,
        "the plant's link masses and inertias as this multiple of the [robot] masses the "
        "controller plans with (1: the model is right); the payload is not scaled",
        min=0.5,
        max=2.0,
    )


@dataclass(frozen=True)
class ControlConfig:
    """The control loop, joint gains and the safety limits of the service."""

    rate_hz: float = key(500.0, "control loop rate", min=10, max=2000)
    kp: float = key(60.0, "joint position gain sent to the actuators [N m/rad]", min=0, max=500)
    kd: float = key(1.5, "joint velocity gain sent to the actuators [N m s/rad]", min=0, max=5)
    hip_yaw_kp: float = key(
        300.0,
        "position gain of the hip yaw joints [N m/rad] (kp applies to hip pitch and knee): "
        "they carry only horizontal forces and the soles' twist friction in stance, a few "
        "N m, so they can be stiff where the weight-carrying joints have little torque left",
        min=0,
        max=500,
    )
    hip_yaw_kd: float = key(3.0, "velocity gain of the hip yaw joints [N m s/rad]", min=0, max=5)
    damping_kd: float = key(
        1.0, "kd of the damping command (kp = 0) on fault or e-stop", min=0.01, max=5
    )
    stand_up_s: float = key(2.0, "duration of the stand-up interpolation", min=0.1, max=60)
    sit_down_s: float = key(2.0, "duration of the sit-down interpolation", min=0.1, max=60)
    sit_height_m: float = key(
        0.06,
        "body height at the end of sit-down: just above its resting height (half the body "
        "thickness), so the motors go off with the belly set down, not 7 cm up",
        min=0.02,
        max=1,
    )
    recovery_kp: float = key(
        30.0,
        "position gain of the recovery motion after mode reset [N m/rad]: half of kp, enough "
        "to slide the soles of a collapsed robot, too little to lift its body or to force a "
        "leg caught under it",
        min=0,
        max=500,
    )
    recovery_kd: float = key(1.0, "velocity gain of the recovery motion [N m s/rad]", min=0, max=5)
    recovery_speed_radps: float = key(
        0.5,
        "peak joint speed of the recovery motion (measured pose -> joints back within their "
        "limits -> sit pose) [rad/s]",
        min=0.05,
        max=5,
    )
    max_missed_replies: int = key(
        5, "a joint missing this many consecutive replies is a fault", min=1, max=1000
    )
    max_late_replies: int = key(
        5,
        "a joint whose replies come after their deadline, answering older commands, this "
        "many consecutive cycles is a fault",
        min=1,
        max=1000,
    )
    frozen_replies: int = key(
        25,
        "a joint whose replies are bit-identical this many times in a row while its "
        "commanded angle moves by frozen_motion_rad is frozen, a fault (at rest a joint "
        "repeats its reply legitimately)",
        min=2,
        max=100000,
    )
    frozen_motion_rad: float = key(
        0.01,
        "commanded motion over frozen_replies that a live joint's replies must show "
        "(26 position steps of the MIT frame, kp times it in torque)",
        min=0.001,
        max=1,
    )
    tracking_error_limit_rad: float = key(
        0.2,
        "|commanded - measured| joint angle beyond this for tracking_error_time_s is a "
        "fault (measured in the simulator: walking 0.03 rad; the hip pitches as a "
        "stand-up catches a body sagging from its start pose up to 0.26 rad, over 0.15 "
        "rad for at most 0.04 s)",
        min=0.001,
        max=3,
    )
    tracking_error_time_s: float = key(
        0.1,
        "how long the tracking error must stay beyond tracking_error_limit_rad",
        min=0.0,
        max=10,
    )
    tilt_limit_deg: float = key(30.0, "|roll| or |pitch| beyond this is a fault", min=1, max=90)
    velocity_timeout_s: float = key(
        1.0,
        "dead-man of velocity commands: a walk driven by cmd velocity stops at four-leg "
        "support when no velocity command came for this long; 0 disables it",
        min=0.0,
        max=60.0,
    )
    com_estimation: bool = key(
        True,
        "measure the centre of mass from the joint torques while standing (the soles' loads "
        "from J^T) and walk with the model's centre of mass planned off by the difference, "
        "so that the true one follows the sway (a payload, a model error)",
    )
    joint_limit_margin_rad: float = key(
        0.05, "a measured joint angle beyond its limit by this much is a fault", min=0, max=1
    )
    gravity_feedforward: bool = key(
        True,
        "feed-forward torque J^T f carrying the weight on the support legs (shared for a "
        "centre of pressure at the planned ZMP) plus the legs' own weight",
    )
    dynamic_feedforward: bool = key(
        True,
        "with gravity_feedforward: the support legs also carry the planned centre-of-mass "
        "acceleration, and the legs' link inertia along the planned motion is fed forward",
    )
    feedback: str = key(
        "none",
        "attitude feedback in two-leg support: none, a (body rotation), b (body translation), "
        "c (vertical swing), d (horizontal swing), bc (b + c, the paper's choice)",
        choices=("none", "a", "b", "c", "d", "bc"),
    )


@dataclass(frozen=True)
class AttitudeConfig:
    """Adaptive attitude control in two-leg support (Sec. 3, Appendix A): the 3-link
    models' parameters and the LQR design. Approximations of TITAN-VIII."""

    torque_limit_nm: float = key(
        10.0, "actuator torque limit of methods (a), (c), (d) (Appendix A)", min=0.1, max=1000
    )
    force_limit_n: float = key(
        100.0, "actuator force limit of method (b) (Appendix A)", min=0.1, max=10000
    )
    swing_min_height_m: float = key(
        0.05, "swing-leg feedback acts only above this sole height (Fig. 22)", min=0, max=0.5
    )
    # LQR weights (Bryson's rule, control/attitude.py): Q = diag(1/phi1_max^2, 0,
    # 1/c_max^2, 0), R = 1/limit^2. The c_max values also clamp the runtime feedback.
    phi1_max_deg: float = key(
        5.0,
        "LQR weight: acceptable tilt of the support legs about the diagonal",
        min=0.1,
        max=45,
    )
    body_rotation_max_deg: float = key(
        10.0, "(a) acceptable body rotation about the diagonal (LQR weight, clamp)", min=0.1, max=60
    )
    body_translation_max_m: float = key(
        0.05,
        "(b) acceptable body translation across the diagonal (LQR weight, clamp)",
        min=0.001,
        max=0.5,
    )
    swing_angle_max_deg: float = key(
        30.0, "(c), (d) acceptable swing angle phi2 (LQR weight, clamp)", min=0.1, max=120
    )
    limit_effort: bool = key(
        True,
        "scale Bryson's Q down until the response to design_tilt_deg stays within the "
        "actuator limit (as the paper's gains do); false: plain Bryson",
    )
    design_tilt_deg: float = key(
        5.0,
        "tilt the regulators must recover within the actuator limit (Fig. 13)",
        min=0.1,
        max=45,
    )
    swing_gate_blend_m: float = key(
        0.01,
        "swing-leg feedback fades in over this height above swing_min_height_m",
        min=0.0,
        max=0.2,
    )
    decay_s: float = key(
        0.2,
        "time constant of the feedback's return to zero when inactive (not in two-leg "
        "support, stale attitude, swing foot low)",
        min=0.01,
        max=10,
    )
    sole_moment: bool = key(
        False, "include the soles' restoring moment (Sec. 4.1) in the models and the design"
    )
    sole_recovery_deg: float = key(
        8.0, "tilt below which the soles alone bring the body back (Sec. 4.1)", min=0.0, max=45
    )
    sole_elastic_deg: float = key(
        1.0,
        "tilt at which the sole moment reaches its limit (sole/leg compliance)",
        min=0.01,
        max=45,
    )
    feedback_band_deg: float = key(
        1.0,
        "the runtime feedback engages when the support legs tilt more than this about the "
        "diagonal and lets go below half of it: inside, the soles hold the body and the "
        "free-pivot regulators would destabilise it (0: always engaged)",
        min=0.0,
        max=20,
    )
    translation_input: str = key(
        "com",
        "what (b) regulates: com = the measured centre of mass's offset from the measured "
        "support line (joint angles + IMU), less the plan's, by a slow PI; tilt = the LQR "
        "on the body's tilt beyond the band (rocks the robot over an unknown step)",
        choices=("tilt", "com"),
    )
    com_gain_i_per_s: float = key(
        3.0, "translation_input com: integral gain (body m/s per m of offset)", min=0.0, max=100
    )
    com_gain_p: float = key(
        0.0, "translation_input com: proportional gain (body m per m of offset)", min=0.0, max=20
    )
    com_rate_limit_mps: float = key(
        0.05,
        "translation_input com: the integral rests while the offset changes faster than "
        "this (a push: moving the body then tips the robot further; a walking push of "
        "100 N for 0.1 s felled bc without it); unknown ground's offset grows slower "
        "(0: never rests)",
        min=0.0,
        max=10,
    )
    com_band_m: float = key(
        0.0,
        "translation_input com: only the offset beyond this acts",
        min=0.0,
        max=0.05,
    )
    catch_tilt_deg: float = key(
        6.0,
        "in two-leg support, a tilt of the support legs beyond this brings both swing "
        "soles down to the ground where they are (an early touchdown) until the body has "
        "stayed level (1 deg; with b, the centre of mass within 3 mm of the diagonal) for "
        "catch_hold_s; then they lift back over catch_hold_s (0: never)",
        min=0.0,
        max=45,
    )
    catch_hold_s: float = key(
        1.0,
        "catch: how long the body must stay level before the caught soles lift again, "
        "and how long they take to lift",
        min=0.01,
        max=10,
    )
    catch_speed_mps: float = key(
        0.5,
        "catch: the speed at which the caught soles go down (0.1 m/s once one bears load)",
        min=0.01,
        max=5,
    )
    touchdown: str = key(
        "contact",
        "swing soles: plan = follow the planned path to the planned ground; contact = a sole "
        "that meets ground in the second half of its swing (the ground's force on it, from "
        "its joint torques) stays there through its stance, the offset fading over the "
        "first half of its next swing",
        choices=("plan", "contact"),
    )
    touchdown_min_height_m: float = key(
        0.005,
        "touchdown contact: a sole planned lower than this when it meets ground is landing "
        "as planned",
        min=0.0,
        max=0.1,
    )
    touchdown_force_n: float = key(
        8.0,
        "touchdown contact: a swing sole pressed up by this much (its joint torques less "
        "its links' weight) and standing touchdown_stop_m above its command has landed",
        min=0.5,
        max=200,
    )
    touchdown_confirm_s: float = key(
        0.02,
        "touchdown contact: a sole has landed once it has read as landed (force and stop "
        "above) this long: a fast swing's sole decelerating in the air reads so for a few "
        "ms and, held there, would stand in the air through its stance",
        min=0.0,
        max=0.5,
    )
    touchdown_stop_m: float = key(
        0.008,
        "touchdown contact: a sole this far above its command relative to the support "
        "soles (forward kinematics turned by the IMU) and pressed up has landed",
        min=0.0,
        max=0.1,
    )


@dataclass(frozen=True)
class ServiceConfig:
    """The daemon service (``titan-daemon run``)."""

    stand_on_start: bool = key(
        False,
        "enable the joints and stand up once every joint answered and the sensors are "
        "fresh (the built-in simulator config of run --sim turns it on; on the robot send "
        "mode stand)",
    )
    walk_on_start: bool = key(
        False,
        "start walking once standing (the built-in simulator config of run --sim turns it on)",
    )
    stand_on_start_timeout_s: float = key(
        3.0,
        "stand_on_start gives up (logged; the robot stays disabled, commands still work) if "
        "the joints do not all answer or the sensors are not fresh this long after start",
        min=0.1,
        max=600.0,
    )
    sched_fifo_priority: int = key(
        0,
        "SCHED_FIFO priority to request for the control loop thread (0: leave as started, "
        "e.g. by systemd's CPUSchedulingPolicy=fifo); refused requests are reported",
        min=0,
        max=99,
    )
    lock_memory: bool = key(
        True,
        "mlockall(MCL_CURRENT | MCL_FUTURE) when permitted (root, or RLIMIT_MEMLOCK "
        "unlimited as LimitMEMLOCK=infinity in the unit); reported when not",
    )
    telemetry: bool = key(
        True, "serve Zenoh telemetry, status and commands (false: none, e.g. for benchmarks)"
    )
    precise_wait_s: float = key(
        0.0012,
        "the last part of the wait for each tick is a blocking sleep on the monotonic clock "
        "instead of an asyncio timer (late by the loop's and the GIL's latency); 0: asyncio "
        "timers only",
        min=0.0,
        max=0.01,
    )
    spin_wait_s: float = key(
        0.00015,
        "the last part of that blocking wait is a busy wait holding the GIL, so the loop "
        "does not wait for the GIL at its deadline (0: none; at most precise_wait_s)",
        min=0.0,
        max=0.002,
    )
    gil_switch_interval_s: float = key(
        0.0002,
        "sys.setswitchinterval: how long the control loop may wait for the GIL held by "
        "another Python thread (Python's default 0.005 s is 2.5 control periods)",
        min=0.00001,
        max=0.1,
    )
    stop_timeout_s: float = key(
        15.0,
        "on SIGTERM: the longest time for stop, sit-down and disable before damping",
        min=0.5,
        max=300,
    )
    status_interval_s: float = key(
        5.0, "seconds between status lines on stdout (0: none)", min=0.0, max=3600
    )


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session of the daemon and its telemetry (key space titan/<robot.id>/...).

    The defaults are loopback-only with multicast scouting off; remote monitoring and
    fleets use the documented files in configs/zenoh/ via ``config_file``."""

    config_file: str = key(
        "", "a Zenoh JSON5 config file to start from (empty: built-in loopback peer config)"
    )
    mode: str = key("peer", "Zenoh session mode", choices=("peer", "client", "router"))
    listen: tuple[str, ...] = key(("tcp/127.0.0.1:7447",), "endpoints to listen on")
    connect: tuple[str, ...] = key((), "endpoints to connect to")
    multicast_scouting: bool = key(
        False, "Zenoh multicast scouting (joins 224.0.0.224; keep off on the robot)"
    )
    telemetry_rate_hz: float = key(
        100.0, "rate of every telemetry stream (decimated from the loop)", min=0.1, max=1000
    )
    command_rate_hz: float = key(
        20.0,
        "commands accepted per second from each client (token bucket; estop exempt); "
        "excess commands are refused",
        min=0.1,
        max=1000,
    )
    command_burst: int = key(
        5, "commands accepted back to back before the rate limit applies", min=1, max=1000
    )
    command_timeout_s: float = key(
        1.0,
        "how long a command waits for the service to handle it before it is refused",
        min=0.01,
        max=30,
    )
    gait_rate_hz: float = key(
        2.0,
        "gait commands accepted per second from all clients together (each is planned and "
        "checked off the loop: 0.05-0.2 s of CPU); excess ones are refused",
        min=0.01,
        max=100,
    )
    command_queue: int = key(
        8,
        "commands (other than estop) in flight at once; more are refused as busy",
        min=1,
        max=1000,
    )


@dataclass(frozen=True)
class RecorderConfig:
    """MCAP recording of every tick (Foxglove opens the files without plugins)."""

    enabled: bool = key(True, "record MCAP files")
    dir: str = key("/var/lib/titan-daemon/recordings", "directory of the MCAP files")
    rotate_mb: float = key(512.0, "start a new file after this many MiB", min=1, max=1e6)
    rotate_s: float = key(3600.0, "start a new file after this many seconds", min=1, max=1e7)
    flush_s: float = key(1.0, "flush and fsync at least this often", min=0.05, max=10)
    raw_can: bool = key(False, "also record every raw CAN frame")
    queue_size: int = key(
        4096, "samples buffered before the recorder drops (counted)", min=16, max=1_000_000
    )
    process: bool = key(
        True,
        "titan-daemon run writes the MCAP files in a child process (as a thread its Python "
        "work competes with the control loop for the GIL); false: a writer thread in the "
        "daemon",
    )


@dataclass(frozen=True)
class Config:
    """The whole daemon configuration."""

    robot: RobotConfig = _section(RobotConfig, "the controller's robot model")
    gait: GaitConfig = _section(GaitConfig, "gait and body trajectory")
    can: CanConfig = _section(CanConfig, "CAN buses")
    actuator: ActuatorConfig = _section(ActuatorConfig, "default joint quantisation ranges")
    joints: tuple[JointConfig, ...] = key(default_joints(), "the twelve joint controllers")
    sensors: SensorsConfig = _section(SensorsConfig, "attitude sensor and gyros")
    sim: SimConfig = _section(SimConfig, "simulator")
    control: ControlConfig = _section(ControlConfig, "control loop, gains, safety limits")
    attitude: AttitudeConfig = _section(AttitudeConfig, "attitude feedback (Sec. 3)")
    service: ServiceConfig = _section(ServiceConfig, "the daemon service")
    zenoh: ZenohConfig = _section(ZenohConfig, "Zenoh telemetry and commands")
    recorder: RecorderConfig = _section(RecorderConfig, "MCAP recorder")

    def joint_ranges(self, joint: JointConfig) -> ActuatorConfig:
        return joint.ranges if joint.ranges is not None else self.actuator

    def _validate(self) -> Iterable[tuple[str, Any, str]]:
        names = [j.name for j in self.joints]
        expected = {f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG}
        if set(names) != expected or len(names) != len(expected):
            missing = sorted(expected - set(names))
            dup = sorted({n for n in names if names.count(n) > 1})
            yield (
                "joints",
                names,
                f"exactly the 12 joints {sorted(expected)} once each"
                + (f"; missing {missing}" if missing else "")
                + (f"; repeated {dup}" if dup else ""),
            )
        ids = [j.id for j in self.joints]
        if len(set(ids)) != len(ids):
            yield ("joints", ids, "joint ids must be unique")
        reserved = {
            self.can.master_id,
            self.sensors.attitude_id,
            self.sensors.gyro_roll_id,
            self.sensors.gyro_pitch_id,
        }
        for i, j in enumerate(self.joints):
            if j.channel not in self.can.channels:
                yield (
                    f"joints[{i}].channel",
                    j.channel,
                    f"must be one of can.channels {list(self.can.channels)}",
                )
            if j.id in reserved:
                yield (f"joints[{i}].id", j.id, "must differ from can.master_id and the sensor ids")
        if self.sensors.channel not in self.can.channels:
            yield (
                "sensors.channel",
                self.sensors.channel,
                f"must be one of can.channels {list(self.can.channels)}",
            )
        sensor_ids = [
            self.sensors.attitude_id,
            self.sensors.gyro_roll_id,
            self.sensors.gyro_pitch_id,
        ]
        if len(set(sensor_ids)) != 3 or self.can.master_id in sensor_ids:
            yield ("sensors", sensor_ids, "sensor ids must be unique and differ from can.master_id")
