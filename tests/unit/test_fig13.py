"""``titan-daemon paper fig13``: the qualitative outcome of Fig. 13 and the command itself.

The figures are recomputed here independently (python-control's simulation of A - B K,
our own peak/settling evaluation, the static shift from finite differences of the
model's potential, the joint ranges from the config's limits and the controller's IK).
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import control as ct
import numpy as np
import pytest

from titan_daemon.cli import main
from titan_daemon.config import LEGS, Config
from titan_daemon.control import attitude_model as am
from titan_daemon.control.kinematics import LegKinematics

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CFG = Config()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig13")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["paper", "fig13", "--json", "--out", str(out)])
    assert code == 0
    text = buf.getvalue()
    assert text.count("\n") == 1
    return json.loads(text), out


def _linear_metrics(method: str, K: list[float], t_end: float = 6.0):
    model = am.build_model(CFG, method)
    A, B = model.linearise()
    acl = A - B @ np.array([K])
    t = np.arange(0.0, t_end + 1e-9, 0.001)
    x0 = [math.radians(5.0), 0.0, 0.0, 0.0]
    r = ct.initial_response(ct.ss(acl, np.zeros((4, 1)), np.eye(4), np.zeros((4, 1))), t, x0)
    x = r.outputs.T
    u = -(x @ np.array(K))
    outside = np.nonzero(np.abs(x[:, 0]) > math.radians(0.1))[0]
    settle = None if outside[-1] == t.size - 1 else t[outside[-1] + 1]
    return model, np.max(np.abs(x[:, 2])), np.max(np.abs(u)), settle


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_fig13_figures_recomputed_independently(run):
    result, _ = run
    assert set(result["methods"]) == set(am.METHODS)
    for m, r in result["methods"].items():
        model, peak_c, peak_u, settle = _linear_metrics(m, r["K"])
        to_unit = 1.0 if m == "b" else math.degrees(1.0)
        assert r["control_unit"] == ("m" if m == "b" else "deg")
        assert r["linear"]["peak_control"] == pytest.approx(peak_c * to_unit, rel=2e-3)
        assert r["linear"]["peak_effort"] == pytest.approx(peak_u, rel=2e-3)
        if settle is None:
            assert r["linear"]["settling_time_s"] is None
        else:
            assert r["linear"]["settling_time_s"] == pytest.approx(settle, abs=0.01)
        assert r["input_limit"] == model.u_max
        assert r["paper_K"] == list(am.PAPER_REGULATORS[m].gains)
        assert (
            r["paper_equation"] == {"a": "Eq. 35", "b": "Eq. 38", "c": "Eq. 41", "d": "Eq. 44"}[m]
        )
        assert r["K_paper_form"][0] > 0


def _static_shift(phi0: float) -> float:
    """The body shift that holds the tilt phi0 statically in model (b): dV/dphi = 0 to
    first order, H11 phi + H12 x = 0 (Hessian by central differences of the potential)."""
    model = am.build_model(CFG, "b")
    h = 1e-4
    V = model.potential
    h11 = (V((h, 0)) - 2 * V((0, 0)) + V((-h, 0))) / h**2
    h12 = (V((h, h)) - V((h, -h)) - V((-h, h)) + V((-h, -h))) / (4 * h * h)
    return abs(h11 * phi0 / h12)


def _joint_range_deg(joint: int) -> float:
    """Distance of the swing legs' joint from its limits at the model's mid-swing pose."""
    kin = LegKinematics.from_config(CFG)
    feet = kin.nominal_feet()
    feet[[0, 3], 2] += CFG.gait.lift_height_m  # fl, rr swing over the fr-rl support
    q = kin.ik(feet).q_rad
    lo, hi = kin.lower_rad, kin.upper_rad
    legs = [LEGS.index("fl"), LEGS.index("rr")]
    return math.degrees(
        min(min(hi[i, joint] - q[i, joint], q[i, joint] - lo[i, joint]) for i in legs)
    )


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_fig13_qualitative_outcome(run):
    """Fig. 13: (a) needs a large body rotation (paper ~40 deg), (b) a large translation
    (0.2 m), (c) and (d) swing angles beyond the joint range (80, 70 deg)."""
    result, _ = run
    ms = result["methods"]
    assert ms["a"]["linear"]["peak_control"] >= 4 * 5.0
    assert ms["b"]["linear"]["peak_control"] >= 4 * _static_shift(math.radians(5.0))
    assert ms["c"]["linear"]["peak_control"] > _joint_range_deg(1)  # hip pitch
    assert ms["d"]["linear"]["peak_control"] > _joint_range_deg(0)  # hip yaw
    for m in am.METHODS:
        assert ms[m]["outcome"]["holds"] is True
    assert ms["c"]["outcome"]["reference"] == pytest.approx(_joint_range_deg(1))
    assert ms["d"]["outcome"]["reference"] == pytest.approx(_joint_range_deg(0))
    # every method brings phi1 back in its linear model
    for m in am.METHODS:
        assert ms[m]["linear"]["settling_time_s"] is not None


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_fig13_png_and_json_shape(run):
    result, out = run
    (path,) = result["plots"]
    assert path.endswith("fig13_attitude.png")
    assert (out / "fig13_attitude.png").read_bytes()[:8] == PNG_MAGIC
    assert result["setting"]["phi1_0_deg"] == 5.0
    assert result["setting"]["torque_limit_nm"] == 10.0
    assert result["setting"]["force_limit_n"] == 100.0
    assert result["model"]["total_mass_kg"] == pytest.approx(CFG.robot.total_mass_kg)
    for r in result["methods"].values():
        for key in ("peak_control", "peak_phi1_deg", "settling_time_s", "peak_effort"):
            assert key in r["linear"] and key in r["nonlinear"]
        assert len(r["K"]) == 4 and len(r["poles"]) == 4


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "args",
    [
        ["--phi1-deg", "0"],
        ["--phi1-deg", "nan"],
        ["--t-end", "0"],
        ["--set", "attitude.force_limit_n=-1"],
        ["--set", "attitude.nosuchkey=1"],
    ],
)
def test_fig13_bad_input_exits_2(capsys, args):
    assert main(["paper", "fig13", *args]) == 2
    err = capsys.readouterr().err
    assert "fig13" in err or "config error" in err


@pytest.mark.timeout(60)
def test_fig13_out_must_be_a_directory(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["paper", "fig13", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
