"""The velocity scenarios (titan_daemon/lockstep/velocity_walks.py) in lockstep sim time:
walks driven by velocity commands as teleop sends them (10 a second), through the
daemon's per-tick logic and the whole CAN path; every figure from the plant's truth.

Each run is shortened with ``duration_s``, which scales the scenario's script uniformly
(every target's start and the walk's length): the expectations below are computed from
the scaled script (:func:`velocity_walks.script`), not from the full-length figures.
At the full defaults (measured when the scenarios were added): speed-change 0 swing
contacts, phi1_max 0.82 deg, speed tracking rms 0.004 m/s; turn 0 contacts, phi1_max
0.59 deg; square turned 360.8 deg, 0 contacts.
"""

from __future__ import annotations

import math

import pytest

from titan_daemon.lockstep import scenario, velocity_walks
from titan_daemon.runtime.velocity import wrap

pytestmark = [pytest.mark.slow]


def run(name: str, duration_s: float) -> tuple[dict, list[tuple[float, float, float]], float]:
    """The scenario's result and its script scaled to ``duration_s`` (as run_scenario
    scales it): [(from t s, vx m/s, wz rad/s)], walk length."""
    steps, walk_s = velocity_walks.script(name)
    k = duration_s / walk_s
    scaled = [(t0 * k, v, w) for t0, v, w in steps]
    r = scenario.run_scenario(scenario.scenario_config(name), name, duration_s)
    return r, scaled, duration_s


def assert_walked_well(r: dict, duration_s: float) -> None:
    """What every velocity walk must meet (with margins on the measured figures)."""
    assert r["sim_time_s"] >= duration_s, r["sim_time_s"]
    assert not r["fell"], r["fell_reason"]
    assert r["swing_contacts"] == 0, r["swing_contacts"]
    assert r["saturation_fraction"] < 0.05, r["saturation_fraction"]
    assert r["final_state"] == "standing", (r["final_state"], r["faults"])
    assert r["faults"] == [], r["faults"]
    assert r["missing_replies"] == 0 and r["ik_faults"] == 0, r
    assert r["phi1_max_deg"] < 3.0, r["phi1_max_deg"]


def path_at(r: dict, t: float) -> tuple[float, float]:
    """The walked path's (x, y) at script time t (a multiple of PATH_EVERY_S)."""
    for ti, x, y in r["path"]["walked"]:
        if abs(ti - t) < 1e-3:
            return x, y
    raise AssertionError(f"no path point at {t} s: {[p[0] for p in r['path']['walked']][:8]}")


def travel(r: dict, t0: float, t1: float) -> tuple[float, float]:
    """Speed (m/s) and direction (rad) of the body's travel between script times t0, t1."""
    (x0, y0), (x1, y1) = path_at(r, t0), path_at(r, t1)
    return math.hypot(x1 - x0, y1 - y0) / (t1 - t0), math.atan2(y1 - y0, x1 - x0)


@pytest.mark.timeout(150)
def test_speed_change_tracks_the_commanded_speed():
    """15 s (half the script): 0.1 m/s for 5 s, 0.3 for 5 s, 0.1 for 5 s, cycle 0.8 s
    (the scenario's setting). 0.3 m/s is reached within 5 s (a cycle's wait and three
    ramp steps of gait.max_accel_mps2 x 0.8 s = 0.08 m/s, each blended over a cycle:
    ~3.2 s), so each target has a settled stretch to track."""
    duration = 15.0
    r, steps, _ = run("speed-change", duration)
    assert [(t0, v) for t0, v, _ in steps] == [(0.0, 0.1), (5.0, 0.3), (10.0, 0.1)]
    assert_walked_well(r, duration)
    assert r["tracking_samples"] > 0
    assert r["speed_error_rms_mps"] < 0.02, r["speed_error_rms_mps"]
    assert r["speed_error_max_mps"] < 0.04, r["speed_error_max_mps"]
    # the plateaus from the truth's path, over 2 s = 5 half cycles (the body's forward
    # speed swings within each step, 0.26 to 0.33 m/s at 0.3): the last 2 s of the 0.3
    # m/s stretch (its ramp ends ~3 s after the command in this run: lockstep sim time
    # makes it the same every time) and the last 2 s of the walk, at 0.1 m/s again
    fast, _ = travel(r, 8.0, 10.0)
    slow, _ = travel(r, 13.0, 15.0)
    print(
        f"speed-change {duration:g} s: phi1_max {r['phi1_max_deg']:.2f} deg, contacts "
        f"{r['swing_contacts']}, speed rms {r['speed_error_rms_mps']:.4f} m/s; path "
        f"{fast:.3f} m/s over [8, 10] s, {slow:.3f} m/s over [13, 15] s"
    )
    assert fast == pytest.approx(0.3, abs=0.025), fast
    assert slow == pytest.approx(0.1, abs=0.015), slow
    assert abs(r["turned_deg"]) < 5.0, r["turned_deg"]  # a straight walk stays straight


@pytest.mark.timeout(150)
def test_turn_left_then_right_cancels():
    """12 s (0.4 of the script): a 1 m circle (0.15 m/s, 0.15 rad/s) to the left for 6 s,
    then to the right for 6 s: 0.9 rad (52 deg) each way commanded. Each half is read
    from the truth's path, as the direction of travel over one cycle (T = 1 s: the
    lateral sway swings it by +-20 deg within a step): the left half from the start
    (the cycle after the pre-sway) to the largest heading (the reversal reaches the walk
    up to a cycle after its command and is blended over a cycle: ~1.5 s late), the right
    half from there to the walk's last cycle (the stop comes a little after the script's
    end, so that misses the last ~0.5 s of the right turn). Commanded: +52 deg and about
    -45 deg; asserted: > 35 deg, < -25 deg, and the halves cancel within 20 deg, on the
    path and in the truth's total yaw change (turned_deg)."""
    duration = 12.0
    r, steps, _ = run("turn", duration)
    w = velocity_walks.TURN_SPEED_MPS / velocity_walks.TURN_RADIUS_M
    assert [(t0, wz) for t0, _, wz in steps] == [(0.0, w), (6.0, -w)]
    assert_walked_well(r, duration)
    T = 1.0  # gait.cycle_s of the scenario (the default)
    step = velocity_walks.PATH_EVERY_S
    times = [round(k * step, 3) for k in range(round((duration - T) / step) + 1)]
    heading = {t: math.degrees(travel(r, t, t + T)[1]) for t in times if t >= T}
    h_start = heading[T]
    t_peak = max(heading, key=heading.get)
    h_end = heading[duration - T]
    left = wrap_deg(heading[t_peak] - h_start)
    right = wrap_deg(h_end - heading[t_peak])
    print(
        f"turn {duration:g} s: phi1_max {r['phi1_max_deg']:.2f} deg, contacts "
        f"{r['swing_contacts']}; path heading: left half {left:+.1f} deg (to {t_peak:g} s), "
        f"right half {right:+.1f} deg; turned_deg {r['turned_deg']:+.2f}"
    )
    assert 6.0 <= t_peak <= 6.0 + 2.5, t_peak  # the reversal: within a cycle + the blend
    assert left > 35.0, left
    assert right < -25.0, right
    assert abs(left + right) < 20.0, (left, right)
    assert abs(r["turned_deg"]) < 20.0, r["turned_deg"]


def wrap_deg(a: float) -> float:
    return math.degrees(wrap(math.radians(a)))


@pytest.mark.timeout(150)
def test_square_turns_what_its_script_commands_and_ends_on_heading():
    """The square shortened to 24 s of its 44.9 s (every step scaled by 0.53: the full run
    is ~35 s wall on this machine, over the file's budget): the quarter turns in place
    shrink to ~48 deg each, so the expectation is the scaled script's integral of the
    commanded yaw rate (~192 deg), within 20 deg, and the heading at the end within 10
    deg of it (heading_error_end_deg)."""
    duration = 24.0
    r, steps, walk_s = run("square", duration)
    ends = [s[0] for s in steps[1:]] + [walk_s]
    expected = math.degrees(
        sum(wz * (t1 - t0) for (t0, _, wz), t1 in zip(steps, ends, strict=True))
    )
    assert 150.0 < expected < 230.0, expected  # four turns in place survive the scaling
    assert_walked_well(r, duration)
    print(
        f"square {duration:g} s: phi1_max {r['phi1_max_deg']:.2f} deg, contacts "
        f"{r['swing_contacts']}; turned {r['turned_deg']:.1f} deg of {expected:.1f} "
        f"commanded, heading error at the end {r['heading_error_end_deg']:+.2f} deg"
    )
    assert r["turned_deg"] == pytest.approx(expected, abs=20.0), r["turned_deg"]
    assert abs(r["heading_error_end_deg"]) < 10.0, r["heading_error_end_deg"]
