"""``titan-daemon teleop`` without a daemon or a real terminal: the Teleop state (keys,
stick, clamping, stop, e-stop, quit), the sender loop on a fake clock, key decoding, the
gamepad on a fake evdev module, the terminal mode on a pseudo-terminal, the usage errors."""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import termios
import types

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from titan_daemon.cli import main as cli_main
from titan_daemon.config import load_config
from titan_daemon.telemetry import teleop as tp
from titan_daemon.telemetry.commands import Command, CommandLimits, parse_command
from titan_daemon.telemetry.monitor import MonitorView
from titan_daemon.telemetry.teleop import (
    ESTOP,
    QUIT,
    STOP,
    ZERO,
    Axes,
    Gamepad,
    SelectInputs,
    Teleop,
    cbreak_terminal,
    decode_keys,
    drive,
    rate_warnings,
    status_line,
    stick_axis,
)

# limits of a loaded config that differ from the defaults (0.3 m/s, 0.3 rad/s)
CFG = load_config(None, ["gait.max_speed_mps=0.25", "gait.max_yaw_rate_radps=0.5"])
LIMITS = CommandLimits.from_config(CFG)


def teleop(**kw) -> Teleop:
    return Teleop(LIMITS, **kw)


def press(t: Teleop, keys: str | list[str]) -> list[str | None]:
    return [t.key(k) for k in (decode_keys(keys) if isinstance(keys, str) else keys)]


# --------------------------------------------------------------------------- Teleop


def test_keys_step_speed_and_yaw():
    t = teleop()
    assert not t.moving and t.command() == ZERO
    press(t, "www")
    assert t.vx_mps == 0.15  # rounded: not 0.15000000000000002
    press(t, "s")
    assert t.vx_mps == 0.1
    press(t, ["left"])
    assert t.wz_radps == 0.1  # positive turns left
    press(t, ["right", "d"])
    assert t.wz_radps == -0.1
    press(t, "a")
    assert t.command() == {"vx_mps": 0.1, "wz_radps": 0.0}
    press(t, ["up", "down", "up"])
    assert t.vx_mps == 0.15 and t.moving


def test_steps_are_configurable():
    t = teleop(vx_step_mps=0.1, wz_step_radps=0.25)
    press(t, "wa")
    assert t.command() == {"vx_mps": 0.1, "wz_radps": 0.25}


@pytest.mark.parametrize(("vx", "wz"), [(0.0, 0.1), (-0.05, 0.1), (0.05, 0.0)])
def test_bad_steps_are_refused(vx, wz):
    with pytest.raises(ValueError, match="steps"):
        teleop(vx_step_mps=vx, wz_step_radps=wz)


def test_speed_is_held_at_the_configs_limit_and_says_so():
    t = teleop()
    press(t, "w" * 10)
    assert t.vx_mps == 0.25  # gait.max_speed_mps of CFG, not the default 0.3
    assert t.notice == "vx held at 0.25 m/s (limit [0, 0.25]: gait.max_speed_mps)"
    press(t, "s")
    assert t.vx_mps == 0.2 and t.notice is None


def test_speed_never_goes_backwards():
    t = teleop()
    assert press(t, "s") == [None]  # nothing moved, nothing to stop
    assert t.vx_mps == 0.0 and "backwards walking is not built" in t.notice


def test_yaw_is_held_at_the_configs_limit_both_ways():
    t = teleop()
    press(t, "a" * 8)
    assert t.wz_radps == 0.5
    assert t.notice == "wz held at +0.50 rad/s (limit [-0.5, 0.5]: gait.max_yaw_rate_radps)"
    press(t, "d" * 20)
    assert t.wz_radps == -0.5 and "-0.50 rad/s" in t.notice


def test_a_step_that_overshoots_lands_on_the_limit():
    t = Teleop(CommandLimits.from_config(load_config(None, ["gait.max_speed_mps=0.12"])))
    press(t, "www")
    assert t.vx_mps == 0.12 and "0.12 m/s" in t.notice


def test_space_stops_and_is_always_sent():
    t = teleop()
    press(t, "wwa")
    assert t.key("space") == STOP
    assert not t.moving and t.command() == ZERO
    assert t.key("space") == STOP  # also when nothing is set: the operator asks to stop


def test_stepping_down_to_zero_is_a_stop():
    t = teleop()
    assert press(t, "wa") == [None, None]
    assert press(t, "s") == [None]  # still turning
    assert press(t, "d") == [STOP]
    assert t.command() == ZERO


def test_estop_zeroes_the_velocity():
    t = teleop()
    press(t, "ww")
    assert t.key("e") == ESTOP
    assert t.command() == ZERO and t.estops == 1
    press(t, "E")
    assert t.estops == 2


@pytest.mark.parametrize("key", ["q", "Q", "\x03", "\x04"])
def test_quit_keys(key):
    t = teleop()
    press(t, "w")
    assert press(t, key) == [QUIT]
    assert t.vx_mps == 0.05  # quitting is the sender's business (it sends zero)


@pytest.mark.parametrize("key", ["x", "esc", "1", "enter"])
def test_other_keys_change_nothing(key):
    t = teleop()
    press(t, "wa")
    assert t.key(key) is None
    assert t.command() == {"vx_mps": 0.05, "wz_radps": 0.1}


def test_stick_scales_to_the_limits():
    t = teleop()
    assert t.axes(Axes(1.0, 0.0)) is None
    assert t.command() == {"vx_mps": 0.25, "wz_radps": 0.0}
    t.axes(Axes(0.5, -0.5))
    assert t.command() == {"vx_mps": 0.125, "wz_radps": -0.25}
    t.axes(Axes(-1.0, 2.0))  # backwards is not built; out-of-range input is clamped
    assert t.command() == {"vx_mps": 0.0, "wz_radps": 0.5}
    assert t.axes(Axes(0.0, 0.0)) == STOP  # released: stop once
    assert t.axes(Axes(0.0, 0.0)) is None


@settings(deadline=None, max_examples=200)
@given(
    keys=st.lists(
        st.sampled_from(["w", "s", "a", "d", "up", "down", "left", "right", "space", "e"])
    ),
    sticks=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), max_size=5),
)
def test_every_command_sent_is_one_the_daemon_accepts(keys, sticks):
    # the daemon's parser with the same config's limits: the teleop never sends a refusal
    t = teleop()
    for k in keys:
        t.key(k)
        assert isinstance(parse_command("velocity", _json(t.command()), LIMITS), Command)
    for fwd, yaw in sticks:
        t.axes(Axes(fwd, yaw))
        assert isinstance(parse_command("velocity", _json(t.command()), LIMITS), Command)


def _json(payload: dict) -> str:
    import json

    return json.dumps(payload)


def test_reply_text():
    t = teleop()
    assert t.reply_text() is None
    t.on_reply("velocity", {"ok": True, "state": "standing", "applies": "starting a walk"})
    assert t.reply_text() == "applies starting a walk" and not t.reply_failed
    t.on_reply("velocity", {"ok": True, "state": "walking"})
    assert t.reply_text() is None
    t.on_reply("velocity", {"ok": False, "error": "not allowed in state damping"})
    assert t.reply_text() == "velocity refused: not allowed in state damping"
    assert t.reply_failed
    t.on_reply("estop", {"ok": True, "state": "damping"})
    assert t.reply_text() == "e-stop: state damping"
    t.on_reply("velocity", None)
    assert "no reply to velocity" in t.reply_text() and t.reply_failed


def test_status_line_with_and_without_velocity_telemetry():
    t = teleop()
    press(t, "wwa")
    view = MonitorView("t1")
    line = status_line(t, view)
    assert line == "state unknown | send vx 0.10 wz +0.10"
    view.started = 0.0
    assert status_line(t, view, now=2.0) == (
        "state unknown | send vx 0.10 wz +0.10 | !! no telemetry yet (waiting 2.0 s)"
    )
    gait = {
        "state": "walking",
        "velocity": {
            "commanded": {"vx_mps": 0.1, "vy_mps": 0.0, "wz_radps": 0.1},
            "measured": {"vx_mps": 0.093, "vy_mps": 0.004, "wz_radps": None},
        },
    }
    view.on_sample("titan/t1/telemetry/gait", _json(gait).encode(), 1.0)
    t.on_reply("velocity", {"ok": True, "applies": "at the next cycle boundary"})
    press(t, "w" * 5)
    assert status_line(t, view) == (
        "state walking | send vx 0.25 wz +0.10 | vx held at 0.25 m/s (limit [0, 0.25]: "
        "gait.max_speed_mps) | robot vx 0.10 wz +0.10 | measured vx 0.09 vy 0.00 wz - | "
        "applies at the next cycle boundary"
    )
    assert status_line(t, view, now=1.5) == status_line(t, view)  # fresh: no warning
    assert "!! no telemetry for 2.0 s" in status_line(t, view, now=3.0)
    # a refusal comes before the telemetry (a narrow terminal cuts the end)
    t.on_reply("velocity", {"ok": False, "error": "not allowed in state damping"})
    press(t, "s")
    assert status_line(t, view).startswith(
        "state walking | send vx 0.20 wz +0.10 | velocity refused: not allowed in state damping"
    )


# --------------------------------------------------------------------------- sender


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class Script:
    """Inputs at given times of the fake clock; waiting advances the clock. None (the
    input ended) once the script is done, so that every run ends."""

    def __init__(self, clock: FakeClock, events: list[tuple[float, list]]):
        self.clock, self.events = clock, list(events)
        self.t0 = clock.t

    def __call__(self, timeout_s: float):
        assert timeout_s >= 0
        if not self.events:
            return None
        at, items = self.events[0]
        if self.t0 + at <= self.clock.t + timeout_s:
            self.clock.t = max(self.clock.t, self.t0 + at)
            self.events.pop(0)
            if isinstance(items, BaseException):
                raise items
            return items
        self.clock.t += timeout_s
        return []


class Recorder:
    def __init__(self, clock: FakeClock):
        self.clock, self.sent = clock, []

    def send(self, verb, payload):
        self.sent.append((round(self.clock.t - 100.0, 9), verb, dict(payload)))


def run_script(events, rate_hz=10.0, **kw):
    clock = FakeClock()
    transport = Recorder(clock)
    ticks = []
    drive(
        kw.pop("teleop", None) or teleop(),
        Script(clock, events),
        transport,
        rate_hz=rate_hz,
        clock=clock,
        on_tick=lambda: ticks.append(clock.t),
        **kw,
    )
    return transport.sent, ticks


def test_a_set_velocity_is_sent_at_a_steady_rate_and_stop_sends_zero_once():
    sent, _ = run_script([(0.25, ["w"]), (0.52, ["a"]), (1.03, ["space"]), (1.5, ["q"])])
    velocity = [(t, p) for t, v, p in sent if v == "velocity"]
    moving = [t for t, p in velocity if p != ZERO]
    # from the next slot of the 10 Hz grid after the key, every 0.1 s, until the stop
    assert moving == pytest.approx([0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    assert [p for t, p in velocity if t in (0.3, 0.5)] == [{"vx_mps": 0.05, "wz_radps": 0.0}] * 2
    assert velocity[3][1] == {"vx_mps": 0.05, "wz_radps": 0.1}  # the change at its slot
    # the stop at once, nothing while stopped, zero once more on quit
    assert velocity[-2:] == [(1.03, ZERO), (1.5, ZERO)]
    assert [v for _, v, _ in sent] == ["velocity"] * len(sent)


@pytest.mark.parametrize("rate_hz", [2.0, 10.0, 25.0])
def test_the_rate_is_rate_hz(rate_hz):
    sent, _ = run_script([(0.0, ["w"]), (4.0, ["q"])], rate_hz=rate_hz)
    times = [t for t, _, p in sent if p != ZERO]
    assert len(times) == pytest.approx(4.0 * rate_hz, abs=1)
    gaps = {round(b - a, 6) for a, b in itertools.pairwise(times)}
    assert gaps == {round(1.0 / rate_hz, 6)}


def test_estop_is_sent_at_once_and_the_velocity_stops():
    sent, _ = run_script([(0.05, ["w"]), (0.33, ["e"]), (0.8, ["q"])])
    assert (0.33, "estop", {}) in sent
    after = [(t, v, p) for t, v, p in sent if t > 0.33]
    assert after == [(0.8, "velocity", ZERO)]  # nothing more until quit


def test_quit_while_moving_sends_zero():
    sent, _ = run_script([(0.0, ["w", "w"]), (0.35, ["q"])])
    assert sent[-1] == (0.35, "velocity", ZERO)
    assert [p for _, _, p in sent[:-1]] == [{"vx_mps": 0.1, "wz_radps": 0.0}] * 4


def test_the_input_ending_sends_zero():
    sent, _ = run_script([(0.0, ["w"]), (0.25, [])])  # then None
    assert sent[-1][1:] == ("velocity", ZERO)


def test_ctrl_c_sends_zero_and_propagates():
    clock = FakeClock()
    transport = Recorder(clock)
    events = [(0.0, ["w"]), (0.3, KeyboardInterrupt())]
    with pytest.raises(KeyboardInterrupt):
        drive(teleop(), Script(clock, events), transport, rate_hz=10.0, clock=clock)
    assert transport.sent[-1] == (0.3, "velocity", ZERO)


def test_stick_release_stops_once():
    sent, _ = run_script(
        [(0.0, [Axes(1.0, 0.0)]), (0.25, [Axes(0.0, 0.0)]), (0.26, [Axes(0.0, 0.0)]), (1.0, [])]
    )
    assert [(t, p) for t, _, p in sent] == [
        (0.0, {"vx_mps": 0.25, "wz_radps": 0.0}),
        (0.1, {"vx_mps": 0.25, "wz_radps": 0.0}),
        (0.2, {"vx_mps": 0.25, "wz_radps": 0.0}),
        (0.25, ZERO),
        (1.0, ZERO),  # the end
    ]


def test_no_burst_after_a_stall():
    clock = FakeClock()
    transport = Recorder(clock)
    calls = [0]

    def inputs(timeout_s):
        calls[0] += 1
        if calls[0] == 1:
            return ["w"]
        if calls[0] == 3:
            clock.t += 2.0  # the process was stopped for 2 s
            return []
        if clock.t - 100.0 > 2.45:
            return ["q"]
        clock.t += timeout_s
        return []

    drive(teleop(), inputs, transport, rate_hz=10.0, clock=clock)
    times = [t for t, _, p in transport.sent if p != ZERO]
    assert all(b - a >= 0.1 - 1e-9 for a, b in itertools.pairwise(times))


def test_status_is_redrawn_at_every_wake_up():
    _, ticks = run_script([(0.0, ["w"]), (1.0, ["q"])])
    assert len(ticks) >= 10


def test_rate_warnings():
    assert rate_warnings(10.0, load_config(None)) == []
    [slow] = rate_warnings(2.0, load_config(None))
    assert "control.velocity_timeout_s = 1 s" in slow and "at least 5 Hz" in slow
    assert rate_warnings(2.0, load_config(None, ["control.velocity_timeout_s=0"])) == []
    assert rate_warnings(4.0, load_config(None, ["control.velocity_timeout_s=2"])) == []
    [fast] = rate_warnings(30.0, load_config(None))
    assert "zenoh.command_rate_hz = 20" in fast


# --------------------------------------------------------------------------- keys and stick


@pytest.mark.parametrize(
    ("text", "keys"),
    [
        ("wasd", ["w", "a", "s", "d"]),
        ("WQ", ["w", "q"]),
        ("\x1b[A\x1b[B\x1b[C\x1b[D", ["up", "down", "right", "left"]),
        ("\x1bOA\x1bOD", ["up", "left"]),
        (" e\x03\x04", ["space", "e", "ctrl-c", "ctrl-d"]),
        ("w\x1b[15~s", ["w", "s"]),  # F5 skipped whole
        ("\x1b[1;5Aq", ["q"]),  # Ctrl-up: a parameterised sequence, skipped
        ("\x1b", ["esc"]),
        ("\x1b[", []),  # a sequence cut short
    ],
)
def test_decode_keys(text, keys):
    assert decode_keys(text) == keys


@pytest.mark.parametrize(
    ("value", "lo", "hi", "x"),
    [
        (0, -32768, 32767, 0.0),
        (-32768, -32768, 32767, -1.0),
        (32767, -32768, 32767, 1.0),
        (128, 0, 255, 0.0),  # within the deadzone of the centre
        (255, 0, 255, 1.0),
        (0, 0, 255, -1.0),
        (300, 0, 255, 1.0),
        (5, 5, 5, 0.0),  # a broken axis range
    ],
)
def test_stick_axis(value, lo, hi, x):
    assert stick_axis(value, lo, hi) == pytest.approx(x)


def test_stick_axis_starts_from_zero_beyond_the_deadzone():
    assert stick_axis(0.1, -1, 1, deadzone=0.1) == 0.0
    assert stick_axis(0.55, -1, 1, deadzone=0.1) == pytest.approx(0.5)
    assert stick_axis(-0.55, -1, 1, deadzone=0.1) == pytest.approx(-0.5)


def fake_evdev(devices: dict[str, dict]) -> types.ModuleType:
    """A stand-in for the evdev package: devices by path, each with its capabilities and
    the events its read() yields."""
    ecodes = types.SimpleNamespace(
        EV_KEY=1, EV_ABS=3, ABS_X=0, ABS_Y=1, BTN_SOUTH=304, BTN_EAST=305
    )
    info = types.SimpleNamespace

    class InputDevice:
        def __init__(self, path):
            if path not in devices:
                raise OSError(f"no such device {path}")
            self.path, self.name = path, devices[path]["name"]
            self.events = list(devices[path].get("events", []))
            self.closed = False

        def capabilities(self):
            return {
                ecodes.EV_ABS: [
                    (code, info(min=lo, max=hi))
                    for code, (lo, hi) in devices[self.path].get("abs", {}).items()
                ]
            }

        def fileno(self):
            return 99

        def read(self):
            if not self.events:
                raise BlockingIOError
            out, self.events = self.events, []
            return iter(out)

        def close(self):
            self.closed = True

    mod = types.ModuleType("evdev")
    mod.ecodes = ecodes
    mod.InputDevice = InputDevice
    mod.list_devices = lambda: list(devices)
    return mod


def ev(type_, code, value):
    return types.SimpleNamespace(type=type_, code=code, value=value)


def test_gamepad_reads_the_left_stick_and_the_buttons():
    evdev = fake_evdev(
        {
            "/dev/input/event3": {"name": "keyboard"},
            "/dev/input/event5": {
                "name": "pad",
                "abs": {0: (0, 255), 1: (0, 255)},
                "events": [ev(3, 1, 0), ev(3, 0, 0), ev(1, 305, 1), ev(1, 304, 0)],
            },
        }
    )
    pad = Gamepad.open(evdev, None)  # the keyboard has no stick: the pad is picked
    assert pad.device.path == "/dev/input/event5"
    # stick full up and full left: forward and yaw left; the east button (B) e-stops,
    # a button release (value 0) is nothing
    assert pad.read() == ["e", Axes(forward=1.0, yaw=1.0)]
    assert pad.read() == []
    pad.close()
    assert pad.device.closed


def test_gamepad_without_a_stick_is_refused():
    evdev = fake_evdev({"/dev/input/event3": {"name": "keyboard"}})
    with pytest.raises(ValueError, match="no gamepad"):
        Gamepad.open(evdev, None)
    with pytest.raises(ValueError, match="no left stick"):
        Gamepad.open(evdev, "/dev/input/event3")


# --------------------------------------------------------------------------- terminal


def test_cbreak_terminal_restores_the_mode_also_on_an_exception():
    master, slave = os.openpty()  # a pseudo-terminal: no real terminal needed
    try:
        before = termios.tcgetattr(slave)
        with pytest.raises(KeyboardInterrupt), cbreak_terminal(slave):
            inside = termios.tcgetattr(slave)
            assert not inside[3] & termios.ICANON and not inside[3] & termios.ECHO
            raise KeyboardInterrupt
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_select_inputs_reads_keys_without_blocking_and_sees_the_end():
    r, w = os.pipe()
    inputs = SelectInputs(r)
    try:
        assert inputs(0.0) == []  # nothing typed: returns at once
        os.write(w, b"w\x1b[Aq")
        assert inputs(1.0) == ["w", "up", "q"]
        os.close(w)
        assert inputs(1.0) is None
    finally:
        inputs.close()
        os.close(r)


# --------------------------------------------------------------------------- command line


def teleop_args(*argv) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    tp.register(p.add_subparsers(dest="command", required=True))
    return p.parse_args(["teleop", *argv])


def test_defaults():
    args = teleop_args()
    assert (args.rate_hz, args.vx_step, args.wz_step, args.gamepad) == (10.0, 0.05, 0.1, None)
    assert args.robot is None  # robot.id of the config
    assert teleop_args("--gamepad").gamepad == "auto"
    assert teleop_args("--gamepad", "/dev/input/event5").gamepad == "/dev/input/event5"


def test_missing_evdev_is_a_usage_error_naming_the_package(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "evdev", None)  # import evdev raises ImportError
    assert tp.run_teleop(teleop_args("--gamepad")) == 2
    err = capsys.readouterr().err
    assert "pip install evdev" in err and "titan-daemon[gamepad]" in err


def test_no_gamepad_attached_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "evdev", fake_evdev({}))
    assert tp.run_teleop(teleop_args("--gamepad")) == 2
    assert "no gamepad" in capsys.readouterr().err


def test_without_a_terminal_or_gamepad_it_exits_2(monkeypatch, capsys):
    r, w = os.pipe()
    with os.fdopen(r) as stdin:
        monkeypatch.setattr(sys, "stdin", stdin)
        assert tp.run_teleop(teleop_args()) == 2
    os.close(w)
    assert "not a terminal" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["--rate-hz", "0"], "--rate-hz must be in"),
        (["--rate-hz", "nan"], "--rate-hz must be in"),
        (["--vx-step", "0"], "steps must be > 0"),
    ],
)
def test_bad_options_exit_2(argv, why, capsys):
    assert tp.run_teleop(teleop_args(*argv)) == 2
    assert why in capsys.readouterr().err


def test_the_rate_warning_is_printed(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "evdev", None)  # stop right after the warnings
    args = teleop_args("--rate-hz", "2", "--gamepad")
    assert tp.run_teleop(args) == 2
    assert "warning: --rate-hz 2 sends fewer than 5" in capsys.readouterr().err


def test_a_bad_config_override_exits_2(capsys):
    assert cli_main(["teleop", "--set", "gait.max_speed_mps=7"]) == 2
    assert "gait.max_speed_mps" in capsys.readouterr().err


def test_teleop_is_a_command_of_the_cli(capsys):
    with pytest.raises(SystemExit) as e:
        cli_main(["teleop", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--rate-hz" in out and "--gamepad" in out and "control.velocity_timeout_s" in out
