"""``titan-daemon paper table1`` and ``paper figures``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from titan_daemon.cli import main
from titan_daemon.control import sway

KEYS = {"rho", "rho_x", "rho_y", "rho_z", "a1x", "A"}
COLUMNS = {"lateral", "lateral_longitudinal", "lateral_longitudinal_vertical"}
# Table I as printed (rho rows to 3 decimals, A to 4).
PRINTED = {
    "lateral": {"rho": 0.623, "rho_y": 0.623, "a1x": 0.2, "A": 0.0204},
    "lateral_longitudinal": {
        "rho": 0.334,
        "rho_x": 0.155,
        "rho_y": 0.179,
        "a1x": 0.107,
        "A": 0.0204,
    },
    "lateral_longitudinal_vertical": {
        "rho": 0.331,
        "rho_x": 0.153,
        "rho_y": 0.175,
        "rho_z": 0.003,
        "a1x": 0.107,
        "A": 0.0207,
    },
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run_json(capsys, *args):
    assert main(["paper", "table1", "--json", *args]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object on one line
    return json.loads(out)


def test_table1_json_shape_and_paper_values(capsys):
    table = _run_json(capsys)
    assert set(table) == {"params", "columns"}
    assert table["params"] == {"T": 1.0, "H": 0.2, "L": 0.2, "theta_deg": 30.0, "d": 0.0, "g": 9.8}
    assert set(table["columns"]) == COLUMNS
    for name, col in table["columns"].items():
        assert set(col) == KEYS
        assert all(isinstance(v, float) and math.isfinite(v) for v in col.values())
        assert col["rho"] == pytest.approx(col["rho_x"] + col["rho_y"] + col["rho_z"], rel=1e-12)
        for key, printed in PRINTED[name].items():
            decimals = len(repr(printed).split(".")[1])
            assert abs(col[key] - printed) <= 0.5 * 10.0**-decimals + 1e-12, (name, key)


def test_table1_other_setting_matches_numeric_integration(capsys):
    table = _run_json(
        capsys, "--T", "0.8", "--H", "0.3", "--L", "0.15", "--theta-deg", "45", "--d", "0.02"
    )
    assert table["params"] == {
        "T": 0.8,
        "H": 0.3,
        "L": 0.15,
        "theta_deg": 45.0,
        "d": 0.02,
        "g": 9.8,
    }
    th = math.radians(45)
    for name, kind in (
        ("lateral", "lateral"),
        ("lateral_longitudinal", "lateral_longitudinal"),
        ("lateral_longitudinal_vertical", "3d"),
    ):
        col = table["columns"][name]
        traj = sway.SwayTrajectory(
            kind=kind,
            T=0.8,
            H=0.3,
            L=0.15,
            theta=th,
            d=0.02,
            a1x=col["a1x"],
            A=col["A"] if kind == "3d" else None,
        )
        num = sway.rho_numeric(traj)
        for key in ("rho", "rho_x", "rho_y", "rho_z"):
            assert col[key] == pytest.approx(getattr(num, key), rel=1e-6, abs=1e-12), key
    # The columns are ordered by cost (3D never worse).
    c = table["columns"]
    assert c["lateral_longitudinal_vertical"]["rho"] <= c["lateral_longitudinal"]["rho"]
    assert c["lateral_longitudinal"]["rho"] < c["lateral"]["rho"]


def test_table1_text_output(capsys):
    assert main(["paper", "table1"]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out
    for label in ("rho [m^2/s^3]", "(rho_x)", "(rho_y)", "(rho_z)", "a1x [m/s]", "A [s^2]"):
        assert label in out
    assert "0.6235" in out and "0.3307" in out


@pytest.mark.parametrize(
    "args, name",
    [
        (["--T", "0"], "--T"),
        (["--T", "-1"], "--T"),
        (["--H", "0"], "--H"),
        (["--H", "-0.2"], "--H"),
        (["--theta-deg", "0"], "--theta-deg"),
        (["--theta-deg", "90"], "--theta-deg"),
        (["--theta-deg", "120"], "--theta-deg"),
        (["--theta-deg", "-30"], "--theta-deg"),
        (["--T", "nan"], "--T"),
        (["--L", "inf"], "--L"),
        (["--g", "0"], "--g"),
    ],
)
def test_table1_bad_parameters_exit_2_naming_them(capsys, args, name):
    assert main(["paper", "table1", "--json", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert name in captured.err


def test_table1_unparsable_number_exits_2():
    with pytest.raises(SystemExit) as e:
        main(["paper", "table1", "--T", "fast"])
    assert e.value.code == 2


@pytest.mark.timeout(60)
def test_table1_as_a_subprocess():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "titan_daemon.cli",
            "paper",
            "table1",
            "--json",
            "--theta-deg",
            "20",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout)
    assert table["params"]["theta_deg"] == 20.0
    assert set(table["columns"]) == COLUMNS
    r = subprocess.run(
        [sys.executable, "-m", "titan_daemon.cli", "paper", "table1", "--H", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--H" in r.stderr


@pytest.mark.timeout(120)
def test_figures_are_written_as_png(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from matplotlib.image import imread

    out = tmp_path / "figs"
    assert main(["paper", "figures", "--out", str(out), "--dpi", "60"]) == 0
    printed = capsys.readouterr().out.split()
    names = {
        "fig3_trajectories.png",
        "fig4_rho_vs_theta.png",
        "fig5_rho_vs_H.png",
        "fig6_rho_vs_T.png",
    }
    assert {p.rsplit("/", 1)[-1] for p in printed} == names
    for p in printed:
        with open(p, "rb") as fh:
            assert fh.read(8) == PNG_MAGIC
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        assert img[..., :3].std() > 0.05  # not a blank canvas


def test_figures_refuses_a_file_as_output_dir(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["paper", "figures", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_figures_without_matplotlib(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes the import fail
    assert main(["paper", "figures", "--out", str(tmp_path)]) == 1
    assert "matplotlib is not installed" in capsys.readouterr().err
