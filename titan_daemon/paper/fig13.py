"""``titan-daemon paper fig13``: the attitude-control simulation of Fig. 13 (Sec. 3).

The four planar models of Appendix A (control/attitude.py), built from the robot in
the config, each under its optimum regulator, released from phi1 = 5 deg with
everything else at rest. Per method: the peak of the control variable (body rotation,
body translation, swing angle), the peak tilt, the settling time of phi1 (2 % band =
0.1 deg), the peak actuator effort against its limit, our LQR gains next to the
paper's (Eq. 35, 38, 41, 44), and the qualitative outcome of Fig. 13:

(a) needs a large body rotation        peak |phi2| >= 4 x the initial tilt (paper: ~40 deg)
(b) needs a large body translation     peak |x| >= 4 x the static shift that would hold
                                       the initial tilt, G phi1(0) / (g m_body) (paper: 0.2 m)
(c), (d) need swing angles beyond      peak |phi2| > the swing leg's hip pitch (c) or hip
    the joint range                    yaw (d) range from the model pose (paper: 80, 70 deg)

The linear models are Fig. 13's; the nonlinear models (actuator limited, ended where the
planar model leaves its range) are printed beside them as a check.

The paper's gains come from TITAN-VIII's unknown masses and lengths: a plausibility
reference, not a target.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from titan_daemon.control.vectors import finite

PHI1_0_DEG = 5.0
T_END_S = 6.0
DT_S = 0.002
LARGE_FACTOR = 4.0

PAPER_FIG13 = {"a": (40.0, "deg"), "b": (0.2, "m"), "c": (80.0, "deg"), "d": (70.0, "deg")}
"""The peaks of the control variable reported with Fig. 13 (Sec. 3 text)."""

_OUTCOME = {
    "a": "needs a large body rotation",
    "b": "needs a large body translation",
    "c": "needs a swing angle beyond the hip pitch range",
    "d": "needs a swing angle beyond the hip yaw range",
}


def _joint_margin_deg(cfg: Any, geo: Any, joint: int) -> float:
    """Smallest distance of the swing legs' joint ``joint`` (0 hip yaw, 1 hip pitch) from
    its limits at the model pose, deg."""
    from titan_daemon.config import JOINTS_PER_LEG

    limits = {j.name: (j.lower_rad, j.upper_rad) for j in cfg.joints}
    margin = math.inf
    for leg, q in zip(geo.swing_legs, geo.swing_q_rad, strict=True):
        lo, hi = limits[f"{leg}_{JOINTS_PER_LEG[joint]}"]
        margin = min(margin, hi - q[joint], q[joint] - lo)
    return math.degrees(margin)


def reproduce(
    cfg: Any, phi1_0_deg: float = PHI1_0_DEG, t_end_s: float = T_END_S
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(result, runs): the JSON-ready result and per method (regulator, linear response,
    nonlinear response) for plotting."""
    import numpy as np

    from titan_daemon.control import attitude_model as am

    geo = am.diagonal_geometry(cfg)
    regs = am.design_all(cfg)
    phi0 = math.radians(phi1_0_deg)
    sole_n, sole_z = geo.swing_sole_m[0]
    touch_deg = math.degrees(math.atan2(sole_z, abs(sole_n)))
    methods: dict[str, Any] = {}
    runs: dict[str, Any] = {}
    for m, reg in regs.items():
        model = reg.model
        lin = am.simulate(reg, phi0, t_end_s, DT_S)
        nl = am.simulate(reg, phi0, t_end_s, DT_S, nonlinear=True)
        runs[m] = (reg, lin, nl)
        to_unit = 1.0 if model.joint == "prismatic" else math.degrees(1.0)
        unit = "m" if model.joint == "prismatic" else "deg"

        def summary(r: Any, unit_factor: float = to_unit) -> dict[str, Any]:
            p = r.peaks()
            return {
                "peak_control": p["control"] * unit_factor,
                "peak_phi1_deg": math.degrees(p["phi1"]),
                "settling_time_s": finite(float(r.settling_time())),
                "peak_effort": p["effort"],
                "saturated": r.saturated,
                "stopped_s": r.stopped_s,
            }

        lin_s = summary(lin)
        peak = lin_s["peak_control"]
        if m == "a":
            ref, ref_name = LARGE_FACTOR * phi1_0_deg, f"{LARGE_FACTOR:g} x the initial tilt"
            holds = peak >= ref
        elif m == "b":
            distal = model.groups[0].body.mass_kg
            static = model.gravity_stiffness_nm_per_rad * phi0 / (model.g * distal)
            ref = LARGE_FACTOR * static
            ref_name = (
                f"{LARGE_FACTOR:g} x the static shift {static:.3f} m that would hold the "
                "initial tilt"
            )
            holds = peak >= ref
        else:
            ref = _joint_margin_deg(cfg, geo, 1 if m == "c" else 0)
            ref_name = ("hip pitch" if m == "c" else "hip yaw") + " range from the model pose"
            holds = peak > ref
        paper = am.PAPER_REGULATORS[m]
        # The printed gains (u = +k x) on our linear model: do they stabilise it?
        paper_poles = np.linalg.eigvals(reg.A + reg.B @ np.array([paper.gains]))
        methods[m] = {
            "title": am.METHOD_TITLES[m],
            "control": am.CONTROL_NAMES[m],
            "control_unit": unit,
            "input": model.input_name,
            "input_unit": model.input_unit,
            "input_limit": model.u_max,
            "linear": lin_s,
            "nonlinear": summary(nl),
            "K": [float(v) for v in reg.K],
            "K_paper_form": [float(v) for v in am.paper_form(reg)],
            "paper_K": list(paper.gains),
            "paper_equation": paper.equation,
            "paper_K_stabilises_our_model": bool(np.all(paper_poles.real < 0.0)),
            "paper_K_poles_on_our_model": [[float(p.real), float(p.imag)] for p in paper_poles],
            "paper_fig13_peak": PAPER_FIG13[m][0],
            "q_scale": reg.q_scale,
            "limit_met": reg.limit_met,
            "poles": [[float(p.real), float(p.imag)] for p in reg.poles],
            "sole_lever_m": model.sole_lever_m,
            "outcome": {
                "claim": _OUTCOME[m],
                "holds": bool(holds),
                "reference": ref,
                "reference_name": ref_name,
            },
        }
    att = cfg.attitude
    result = {
        "setting": {
            "phi1_0_deg": phi1_0_deg,
            "t_end_s": t_end_s,
            "settling_band_deg": max(0.02 * phi1_0_deg, 0.1),
            "torque_limit_nm": att.torque_limit_nm,
            "force_limit_n": att.force_limit_n,
            "phi1_max_deg": att.phi1_max_deg,
            "body_rotation_max_deg": att.body_rotation_max_deg,
            "body_translation_max_m": att.body_translation_max_m,
            "swing_angle_max_deg": att.swing_angle_max_deg,
            "limit_effort": att.limit_effort,
            "design_tilt_deg": att.design_tilt_deg,
            "sole_moment": att.sole_moment,
        },
        "model": {
            "total_mass_kg": geo.total_mass_kg,
            "support_legs": list(geo.support_legs),
            "diagonal_theta_deg": math.degrees(geo.theta_rad),
            "gravity_stiffness_nm_per_rad": regs["a"].model.gravity_stiffness_nm_per_rad,
            "swing_sole_touchdown_tilt_deg": touch_deg,
        },
        "methods": methods,
    }
    return result, runs


def _fmt_s(v: float | None) -> str:
    return "never" if v is None else f"{v:.2f} s"


def format_text(result: dict[str, Any]) -> str:
    """The result as an aligned table."""
    s, mdl = result["setting"], result["model"]
    lines = [
        f"Fig. 13: attitude control in two-leg support from phi1 = {s['phi1_0_deg']:g} deg "
        f"({s['t_end_s']:g} s, settling band {s['settling_band_deg']:g} deg)",
        f"model: {mdl['total_mass_kg']:.1f} kg, support {'+'.join(mdl['support_legs'])}, "
        f"diagonal {mdl['diagonal_theta_deg']:.1f} deg from the lateral axis, gravity "
        f"stiffness {mdl['gravity_stiffness_nm_per_rad']:.1f} N m/rad; a swing sole touches "
        f"the ground at {mdl['swing_sole_touchdown_tilt_deg']:.1f} deg",
        "linear model (nonlinear model, actuator limited, in brackets)",
        "",
        f"{'':4}{'control variable':<22}{'peak':>20}{'paper':>9}{'phi1 peak':>20}"
        f"{'settling':>30}{'peak effort':>26}",
    ]
    for m, r in result["methods"].items():
        lin, nl, unit = r["linear"], r["nonlinear"], r["control_unit"]
        fmt = "{:.3f}" if unit == "m" else "{:.1f}"
        peak = f"{fmt.format(lin['peak_control'])} ({fmt.format(nl['peak_control'])}) {unit}"
        phi = f"{lin['peak_phi1_deg']:.1f} ({nl['peak_phi1_deg']:.1f}) deg"
        nl_settle = (
            f"out of range {nl['stopped_s']:.2f} s"
            if nl["stopped_s"] is not None
            else _fmt_s(nl["settling_time_s"])
        )
        settle = f"{_fmt_s(lin['settling_time_s'])} ({nl_settle})"
        eff = (
            f"{lin['peak_effort']:.1f} ({nl['peak_effort']:.1f}) / {r['input_limit']:g} "
            f"{r['input_unit']}"
        )
        paper = f"{r['paper_fig13_peak']:g} {unit}"
        lines.append(
            f"({m}) {r['control']:<22.22}{peak:>20}{paper:>9}{phi:>20}{settle:>30}{eff:>26}"
        )
    lines += ["", "gains, paper form: input = k . (phi1, phi1dot, c, cdot)  (ours: u = -K x)"]
    for m, r in result["methods"].items():
        ours = "  ".join(f"{v:9.2f}" for v in r["K_paper_form"])
        paper = "  ".join(f"{v:9.2f}" for v in r["paper_K"])
        note = "" if r["limit_met"] else "  (no design meets the limit: plain Bryson)"
        lines.append(f"({m}) ours  {ours}   Q scale {r['q_scale']:.3g}{note}")
        stab = "stabilises" if r["paper_K_stabilises_our_model"] else "does not stabilise"
        lines.append(f"    paper {paper}   {r['paper_equation']} ({stab} our model)")
    lines += ["", "outcome of Fig. 13:"]
    for m, r in result["methods"].items():
        o = r["outcome"]
        unit = r["control_unit"]
        fmt = "{:.3f}" if unit == "m" else "{:.1f}"
        lines.append(
            f"({m}) {o['claim']}: {'yes' if o['holds'] else 'NO'} "
            f"(peak {fmt.format(r['linear']['peak_control'])} {unit}, reference "
            f"{fmt.format(o['reference'])} {unit} = {o['reference_name']})"
        )
    return "\n".join(lines)


def write_plots(result: dict[str, Any], runs: dict[str, Any], out: Path, dpi: int = 120):
    """Write fig13_attitude.png (4 methods x (phi1, control variable, effort)) into out;
    returns the paths."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(14.0, 13.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 3)
    s = result["setting"]
    touch = result["model"]["swing_sole_touchdown_tilt_deg"]
    for row, (m, (_reg, lin, nl)) in enumerate(runs.items()):
        r = result["methods"][m]
        unit = r["control_unit"]
        scale = 1.0 if unit == "m" else math.degrees(1.0)
        a_phi, a_c, a_u = axes[row]
        for resp, style, label in ((lin, "-", "linear"), (nl, "--", "nonlinear, limited")):
            a_phi.plot(resp.t, np.degrees(resp.x[:, 0]), ls=style, color="tab:blue", label=label)
            a_c.plot(resp.t, resp.x[:, 2] * scale, ls=style, color="tab:red", label=label)
            a_u.plot(resp.t, resp.u, ls=style, color="tab:green", label=label)
        for sign in (1, -1):
            a_phi.axhline(sign * touch, color="0.5", ls=":", lw=1)
            a_u.axhline(sign * r["input_limit"], color="0.3", ls=":", lw=1.2)
        a_phi.axhline(touch, color="0.5", ls=":", lw=1, label="swing sole touches ground")
        paper_peak = r["paper_fig13_peak"]
        a_c.axhline(
            paper_peak, color="0.4", ls="-.", lw=1, label=f"paper: |peak| {paper_peak:g} {unit}"
        )
        a_c.axhline(-paper_peak, color="0.4", ls="-.", lw=1)
        if m in ("c", "d"):
            rng = r["outcome"]["reference"]
            a_c.axhline(rng, color="tab:purple", ls=":", lw=1.2, label=f"joint range {rng:.0f} deg")
            a_c.axhline(-rng, color="tab:purple", ls=":", lw=1.2)
        a_u.axhline(r["input_limit"], color="0.3", ls=":", lw=1.2, label="actuator limit")
        a_phi.set_ylabel(f"{r['title']}\n\nphi1 [deg]", fontsize="small")
        a_c.set_ylabel(f"{r['control']} [{unit}]", fontsize="small")
        a_u.set_ylabel(f"{r['input']} [{r['input_unit']}]")
        lin_s = r["linear"]
        fmt = "{:.3f}" if unit == "m" else "{:.0f}"
        a_c.set_title(
            f"peak {fmt.format(lin_s['peak_control'])} {unit} (paper {paper_peak:g} {unit})",
            fontsize="small",
        )
        a_phi.set_title(
            f"settles in {_fmt_s(lin_s['settling_time_s'])}, peak {lin_s['peak_phi1_deg']:.1f} deg",
            fontsize="small",
        )
        a_u.set_title(
            f"peak {lin_s['peak_effort']:.1f} {r['input_unit']} (limit {r['input_limit']:g})",
            fontsize="small",
        )
        for ax in (a_phi, a_c, a_u):
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="x-small", loc="best")
            if row == 3:
                ax.set_xlabel("t [s]")
    fig.suptitle(
        f"Fig. 13: attitude control from phi1 = {s['phi1_0_deg']:g} deg, planar models of "
        "Appendix A with our LQR (solid: linear, dashed: nonlinear with the actuator limit)"
    )
    path = out / "fig13_attitude.png"
    fig.savefig(path, dpi=dpi)
    return [path]


def _cmd_fig13(args: argparse.Namespace) -> int:
    from titan_daemon.config.args import config_from_args

    prog = "titan-daemon paper fig13"
    if not (math.isfinite(args.phi1_deg) and 0.0 < args.phi1_deg <= 30.0):
        print(f"{prog}: --phi1-deg must be in (0, 30] (got {args.phi1_deg})", file=sys.stderr)
        return 2
    if not (math.isfinite(args.t_end) and 0.1 <= args.t_end <= 60.0):
        print(f"{prog}: --t-end must be in [0.1, 60] s (got {args.t_end})", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        print(f"{prog}: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    if out is not None:
        try:
            import matplotlib  # noqa: F401
        except ModuleNotFoundError:
            print(
                f"{prog}: matplotlib is not installed; install the 'plot' extra: "
                "pip install 'titan-daemon[plot]'",
                file=sys.stderr,
            )
            return 1
    cfg = config_from_args(args)
    try:
        result, runs = reproduce(cfg, args.phi1_deg, args.t_end)
    except ValueError as e:  # e.g. a swing pose out of reach for this robot
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    if out is not None:
        result["plots"] = [str(p) for p in write_plots(result, runs, out, args.dpi)]
    if args.json:
        print(json.dumps(result))
    else:
        print(format_text(result))
        for p in result.get("plots", []):
            print(p)
    return 0


def register_paper(sub: Any) -> None:
    """Add ``fig13`` to the ``paper`` command's subparsers."""
    from titan_daemon.config.args import add_config_args

    p = sub.add_parser(
        "fig13",
        help="attitude-control simulation of Fig. 13 (Sec. 3, Appendix A)",
        description="Simulate the four planar attitude-control models of Appendix A (body "
        "rotation, body translation, vertical and horizontal swing), built from the "
        "config's robot, under our LQR from phi1 = 5 deg, and print per method the peak of "
        "the control variable, the settling time of phi1, the peak actuator effort, our "
        "gains next to the paper's Eq. 35/38/41/44 and whether Fig. 13's outcome holds. "
        "Exit 2 on a bad parameter or config.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="also write fig13_attitude.png into DIR")
    p.add_argument("--dpi", type=int, default=110, help="PNG resolution (default 110)")
    p.add_argument(
        "--phi1-deg",
        type=float,
        default=PHI1_0_DEG,
        metavar="DEG",
        help=f"initial tilt about the support diagonal (default {PHI1_0_DEG:g})",
    )
    p.add_argument(
        "--t-end",
        type=float,
        default=T_END_S,
        metavar="S",
        help=f"simulated time (default {T_END_S:g} s)",
    )
    add_config_args(p)
    p.set_defaults(func=_cmd_fig13)
