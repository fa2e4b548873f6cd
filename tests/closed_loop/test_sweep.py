"""``titan-daemon scenario sweep``: the robustness map over the gait's settings."""

from __future__ import annotations

import json

import pytest

from titan_daemon.cli import main
from titan_daemon.lockstep import sweep


def _result(**kw):
    r = {"fell": False, "faults": [], "swing_contacts": 0, "saturation_fraction": 0.0}
    r.update(kw)
    return r


def test_outcomes_name_what_failed_first():
    assert sweep.classify(_result()) == "walks"
    assert sweep.classify({"refused": "x"}) == "refused"
    assert sweep.classify(_result(fell=True, swing_contacts=3)) == "fell"
    assert sweep.classify(_result(faults=["joint"], swing_contacts=3)) == "fault"
    assert sweep.classify(_result(swing_contacts=1)) == "swing_contact"
    assert sweep.classify(_result(saturation_fraction=sweep.MAX_SATURATION * 1.01)) == "saturated"


def test_points_cover_the_grid_times_the_feedbacks():
    grid = {"speed_mps": (0.1, 0.2), "duty_factor": (0.5,), "cycle_s": (1.0, 2.0),
            "step_height_m": (0.0,)}  # fmt: skip
    pts = sweep.points(grid, ("none", "bc"))
    assert len(pts) == 8 and {p.feedback for p in pts} == {"none", "bc"}
    assert "sim.terrain=step" not in pts[0].overrides()
    step = sweep.SweepPoint(0.1, 0.5, 1.0, 0.04, "bc").overrides()
    assert "sim.terrain=step" in step and "sim.step_height_m=0.04" in step


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_small_sweep_walks_refuses_and_draws_its_map(tmp_path, capsys):
    """Two points in two processes: the generalized trot at T 3 s with the sway over the
    whole half cycle is refused by the torque check, at T 1 s it walks; the map is a PNG."""
    png = tmp_path / "map.png"
    argv = ["scenario", "sweep", "--speeds", "0.07", "--duties", "0.65", "--cycles", "1", "3",
            "--heights", "0", "--feedbacks", "none", "--workers", "2", "--json",
            "--png", str(png), "--set", "gait.sway_window=half"]  # fmt: skip
    assert main(argv) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    outcome = {r["point"]["cycle_s"]: r["outcome"] for r in rows}
    assert outcome == {1.0: "walks", 3.0: "refused"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
