"""``titan-daemon paper``: reproduce the paper's Section 2 from the command line.

Subcommands:

``table1``   Table I (minimum of the sum of squared acceleration) for any setting.
``figures``  PNG plots of Fig. 3 (trajectories), Fig. 4-6 (rho vs theta, H, T).

``fig13``    the attitude-control simulation of Sec. 3 (:mod:`titan_daemon.paper.fig13`).

The math lives in :mod:`titan_daemon.control.sway`; it and matplotlib are imported
inside the commands so that building the CLI stays cheap.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from titan_daemon.control.gravity import G
from titan_daemon.paper import fig13

EXIT_BAD_PARAMS = 2

# Table I's setting (Sec. 2.4).
PAPER_SETTING = {"T": 1.0, "H": 0.2, "L": 0.2, "theta_deg": 30.0, "d": 0.0, "g": G}

COLUMNS = ("lateral", "lateral_longitudinal", "lateral_longitudinal_vertical")
COLUMN_TITLES = {
    "lateral": "lateral only",
    "lateral_longitudinal": "lateral+longitudinal",
    "lateral_longitudinal_vertical": "lat+long+vertical",
}
ROWS = (
    ("rho", "rho [m^2/s^3]"),
    ("rho_x", "(rho_x)"),
    ("rho_y", "(rho_y)"),
    ("rho_z", "(rho_z)"),
    ("a1x", "a1x [m/s]"),
    ("A", "A [s^2]"),
)


class ParamError(ValueError):
    """A bad command-line parameter; the message names it."""


def check_params(T: float, H: float, L: float, theta_deg: float, d: float, g: float) -> None:
    """Raise ParamError naming the first bad parameter of a Table I setting."""
    for name, value in (
        ("--T", T),
        ("--H", H),
        ("--L", L),
        ("--theta-deg", theta_deg),
        ("--d", d),
        ("--g", g),
    ):
        if not math.isfinite(value):
            raise ParamError(f"{name} must be a finite number (got {value})")
    if T <= 0:
        raise ParamError(f"--T (walking cycle) must be > 0 s (got {T})")
    if H <= 0:
        raise ParamError(f"--H (body height) must be > 0 m (got {H})")
    if not 0.0 < theta_deg < 90.0:
        raise ParamError(
            f"--theta-deg (support diagonal from the lateral axis) must be in "
            f"(0, 90) deg (got {theta_deg})"
        )
    if g <= 0:
        raise ParamError(f"--g (gravity) must be > 0 m/s^2 (got {g})")


def table1(
    T: float = 1.0,
    H: float = 0.2,
    L: float = 0.2,
    theta_deg: float = 30.0,
    d: float = 0.0,
    g: float = G,
) -> dict[str, Any]:
    """Table I for a setting: ``{"params": {...}, "columns": {name: {row: value}}}``.

    Uses the closed forms (Eq. 28, 30, 31 corrected, rho_z) and the 1-D optimisation in
    A for the third column. Raises ParamError on a bad setting.
    """
    from titan_daemon.control import sway

    check_params(T, H, L, theta_deg, d, g)
    theta = math.radians(theta_deg)
    columns: dict[str, dict[str, float]] = {}
    builders = (
        ("lateral", sway.optimum_lateral),
        ("lateral_longitudinal", sway.optimum_lateral_longitudinal),
        ("lateral_longitudinal_vertical", sway.optimum_3d),
    )
    for name, build in builders:
        traj = build(T, H, L, theta, d, g)
        cost = sway.rho_closed_form(T, H, L, theta, traj.a1x, traj.A, g)
        columns[name] = {
            "rho": float(cost.rho),
            "rho_x": float(cost.rho_x),
            "rho_y": float(cost.rho_y),
            "rho_z": float(cost.rho_z),
            "a1x": float(traj.a1x),
            "A": float(traj.A),
        }
    params = {"T": T, "H": H, "L": L, "theta_deg": theta_deg, "d": d, "g": g}
    return {"params": params, "columns": columns}


def format_table1(table: dict[str, Any]) -> str:
    """Table I as aligned text, in the paper's layout."""
    p = table["params"]
    lines = [
        "Table I. Minimum of squared acceleration (one support phase, Eq. 27)",
        f"T = {p['T']:g} s, H = {p['H']:g} m, L = {p['L']:g} m, theta = {p['theta_deg']:g} deg, "
        f"d = {p['d']:g} m, g = {p['g']:g} m/s^2",
        "",
        f"{'':<16}" + "".join(f"{COLUMN_TITLES[c]:>22}" for c in COLUMNS),
    ]
    for key, label in ROWS:
        cells = "".join(f"{table['columns'][c][key]:>22.4g}" for c in COLUMNS)
        lines.append(f"{label:<16}{cells}")
    return "\n".join(lines)


def _cmd_table1(args: argparse.Namespace) -> int:
    try:
        table = table1(args.T, args.H, args.L, args.theta_deg, args.d, args.g)
    except ParamError as e:
        print(f"titan-daemon paper table1: {e}", file=sys.stderr)
        return EXIT_BAD_PARAMS
    if args.json:
        print(json.dumps(table))
    else:
        print(format_table1(table))
    return 0


# ---------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------

# Line styles chosen so that curves lying on top of each other stay visible.
_STYLE = {
    "lateral": {"color": "tab:blue", "ls": "-", "lw": 2.4, "label": "lateral only (conventional)"},
    "lateral_longitudinal": {
        "color": "tab:orange",
        "ls": "--",
        "lw": 2.0,
        "label": "lateral + longitudinal",
    },
    "3d": {
        "color": "tab:green",
        "ls": "-",
        "lw": 1.2,
        "label": "lateral + longitudinal + vertical (3D)",
    },
}
Z_MAGNIFICATION = 20.0  # Fig. 3's side view magnifies the vertical axis 20 times.


def _new_figure(figsize: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _fig3(path: Path, dpi: int) -> None:
    import numpy as np

    from titan_daemon.control import sway

    s = PAPER_SETTING
    T, H, L, theta = s["T"], s["H"], s["L"], math.radians(s["theta_deg"])
    fig = _new_figure((8.0, 7.0))
    top, side = fig.subplots(2, 1)
    n_phases = 4
    t = np.linspace(0.0, n_phases * T / 2.0, 801)
    for kind, build in sway.OPTIMA.items():
        traj = build(T, H, L, theta, s["d"], s["g"])
        pos, _, _ = traj.cycle_state(t)
        top.plot(pos[:, 0], pos[:, 1], **_STYLE[kind])
        side.plot(pos[:, 0], pos[:, 2], **_STYLE[kind])
    # The 3D trajectory's ZMP: one segment of each phase's support diagonal (it jumps
    # from one diagonal to the next at the support switch).
    ref = sway.optimum_3d(T, H, L, theta, s["d"], s["g"])
    zmp = ref.zmp(np.linspace(0.0, T / 2.0, 51))
    for k in range(n_phases):
        top.plot(
            zmp[:, 0] + k * ref.stroke,
            (-1) ** k * zmp[:, 1],
            color="0.35",
            lw=0.9,
            ls=":",
            label="ZMP of the 3D trajectory (on the support diagonals)" if k == 0 else None,
        )
    top.set_title("seen from above (x-y plane)")
    top.set_xlabel("x (walking direction) [m]")
    top.set_ylabel("y (lateral) [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    side.set_title(f"seen from the side (x-z plane), vertical axis magnified x{Z_MAGNIFICATION:g}")
    side.set_xlabel("x (walking direction) [m]")
    side.set_ylabel("z (height) [m]")
    side.set_aspect(Z_MAGNIFICATION, adjustable="datalim")
    side.grid(True, alpha=0.3)
    fig.legend(
        *top.get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize="small"
    )
    fig.suptitle(
        f"Fig. 3: body trajectories over two walking cycles\n(T = {T:g} s, "
        f"H = {H:g} m, L = {L:g} m, theta = {s['theta_deg']:g} deg, d = 0)"
    )
    fig.savefig(path, dpi=dpi)


def _sweep_figure(path: Path, dpi: int, *, xs: Any, xlabel: str, title: str, setting: Any) -> None:
    """Plot rho(lateral only) and rho(3D) over a sweep; setting(x) -> (T, H, L, theta)."""
    import numpy as np

    from titan_daemon.control import sway

    g = PAPER_SETTING["g"]
    rho = {"lateral": [], "3d": []}
    for x in xs:
        T, H, L, theta = setting(float(x))
        rho["lateral"].append(sway.rho_eq28(T, H, L, theta, g))
        a1x, A = sway.optimum_3d_parameters(T, H, L, theta, g)
        rho["3d"].append(sway.rho_closed_form(T, H, L, theta, a1x, A, g).rho)
    fig = _new_figure((7.0, 4.8))
    ax = fig.subplots()
    for kind, values in rho.items():
        ax.plot(xs, np.asarray(values), **_STYLE[kind])
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("minimum sum of squared acceleration rho [m^2/s^3]")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=dpi)


def write_figures(out: Path, dpi: int = 120) -> list[Path]:
    """Write Fig. 3-6 as PNG files into ``out`` (created if needed); returns the paths."""
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    th30 = math.radians(30.0)
    paths = {
        "fig3": out / "fig3_trajectories.png",
        "fig4": out / "fig4_rho_vs_theta.png",
        "fig5": out / "fig5_rho_vs_H.png",
        "fig6": out / "fig6_rho_vs_T.png",
    }
    _fig3(paths["fig3"], dpi)
    _sweep_figure(
        paths["fig4"],
        dpi,
        xs=np.linspace(10.0, 80.0, 141),
        xlabel="theta, angle between the support diagonal and the y axis [deg]",
        title="Fig. 4: effect of the angle between the support legs\n"
        "(T = 1 s, H = 0.2 m, L = 0.2 m, d = 0)",
        setting=lambda x: (1.0, 0.2, 0.2, math.radians(x)),
    )
    _sweep_figure(
        paths["fig5"],
        dpi,
        xs=np.linspace(0.05, 0.6, 111),
        xlabel="H, height of the body [m]",
        title="Fig. 5: effect of the height of the body\n"
        "(T = 1 s, L = 0.2 m, theta = 30 deg, d = 0)",
        setting=lambda x: (1.0, x, 0.2, th30),
    )
    _sweep_figure(
        paths["fig6"],
        dpi,
        xs=np.linspace(0.2, 3.0, 141),
        xlabel="T, walking cycle [s]",
        title="Fig. 6: effect of the walking cycle\n(H = 0.2 m, L = 0.2 m, theta = 30 deg, d = 0)",
        setting=lambda x: (x, 0.2, 0.2, th30),
    )
    return list(paths.values())


def _cmd_figures(args: argparse.Namespace) -> int:
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError:
        print(
            "titan-daemon paper figures: matplotlib is not installed; install the 'plot' "
            "extra: pip install 'titan-daemon[plot]'",
            file=sys.stderr,
        )
        return 1
    if args.dpi <= 0:
        print(f"titan-daemon paper figures: --dpi must be > 0 (got {args.dpi})", file=sys.stderr)
        return EXIT_BAD_PARAMS
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(
            f"titan-daemon paper figures: --out {out} exists and is not a directory",
            file=sys.stderr,
        )
        return EXIT_BAD_PARAMS
    for path in write_figures(out, args.dpi):
        print(path)
    return 0


# ---------------------------------------------------------------------------------------
# Registration
# ---------------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add the ``paper`` command (subcommands table1, figures, and extensions)."""
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's tables and figures",
        description="Reproduce results of Kurazume, Yoneda, Hirose (2002), Sec. 2: "
        "the 3D sway compensation trajectory and its energy index rho.",
    )
    sub = p.add_subparsers(dest="paper_command", metavar="SUBCOMMAND", required=True)

    t = sub.add_parser(
        "table1",
        help="print Table I (minimum of squared acceleration)",
        description="Print Table I: rho (Eq. 27, one support phase) and its parts, the ZMP "
        "speed a1x and the parameter A for the lateral, lateral+longitudinal and "
        "lateral+longitudinal+vertical sway, at the paper's setting or the one given. "
        "Exit 2 on a bad parameter.",
    )
    d = PAPER_SETTING
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.add_argument(
        "--T",
        type=float,
        default=d["T"],
        metavar="S",
        help=f"walking cycle, s (default {d['T']:g})",
    )
    t.add_argument(
        "--H", type=float, default=d["H"], metavar="M", help=f"body height, m (default {d['H']:g})"
    )
    t.add_argument(
        "--L",
        type=float,
        default=d["L"],
        metavar="M",
        help=f"body stroke per cycle, m (default {d['L']:g})",
    )
    t.add_argument(
        "--theta-deg",
        type=float,
        default=d["theta_deg"],
        metavar="DEG",
        help="support diagonal angle from the lateral axis, deg, in (0, 90) "
        f"(default {d['theta_deg']:g})",
    )
    t.add_argument(
        "--d",
        type=float,
        default=d["d"],
        metavar="M",
        help=f"support diagonal offset, m (default {d['d']:g})",
    )
    t.add_argument(
        "--g",
        type=float,
        default=d["g"],
        metavar="MPS2",
        help=f"gravity, m/s^2 (default {d['g']:g}, as in the paper)",
    )
    t.set_defaults(func=_cmd_table1)

    f = sub.add_parser(
        "figures",
        help="write Fig. 3-6 as PNG files",
        description="Write PNG plots of Fig. 3 (the three trajectories from above and from "
        "the side, vertical axis x20), Fig. 4 (rho vs theta), Fig. 5 (rho vs H) and Fig. 6 "
        "(rho vs T) into DIR and print their paths. Needs matplotlib (extra 'plot').",
    )
    f.add_argument("--out", required=True, metavar="DIR", help="output directory")
    f.add_argument("--dpi", type=int, default=120, help="resolution (default 120)")
    f.set_defaults(func=_cmd_figures)

    fig13.register_paper(sub)
