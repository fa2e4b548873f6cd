"""Benchmark of ``titan-daemon run --sim``: control-loop timing in real time, and the cost
of telemetry + recording per tick against the same run with both off.

Each configuration is one ``titan-daemon run --sim --duration S --json`` process (stand
up, walk, then the controlled stop), on a free loopback port, recordings in a temporary
directory. Figures from the daemon's own summary (its LoopTiming histograms, 1 us bins):

* period error p99: |wake-to-wake interval - nominal period|, 99th percentile, and as a
  percentage of the period (target: < 10 % at 500 Hz with telemetry and recording on);
* overruns: ticks whose work ended after the next deadline;
* work mean / p99: wake-up to end of tick (send, replies, checks, telemetry, recording,
  the next targets);
* CPU per tick: the daemon process's user + system time / ticks (the simulator child is
  not counted).

Baselines measured in the same run: telemetry and recording off (their cost per tick is
the difference), and the wait with asyncio timers only (``service.precise_wait_s = 0``).

    python -m tests.bench.bench_service [--seconds 10] [--repeat 3] [--json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from tests.support.daemon import free_port, run_sim_command


def run(seconds: float, *overrides: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = run_sim_command(
            free_port(),
            tmp,
            "--duration",
            str(seconds),
            "--json",
            "--set",
            "service.status_interval_s=0",
        )
        for o in overrides:
            cmd += ["--set", o]
        r = subprocess.run(
            cmd, capture_output=True, text=True, timeout=seconds + 120, cwd=tmp, env=os.environ
        )
    if r.returncode != 0:
        raise SystemExit(f"run failed ({r.returncode}): {' '.join(overrides)}\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def figures(d: dict) -> dict:
    lp = d["loop"]
    ticks = max(lp["ticks"], 1)
    return {
        "rate_hz": lp["rate_hz"],
        "nominal_hz": lp["nominal_rate_hz"],
        "ticks": lp["ticks"],
        "period_error_p99_us": lp["period_error_p99_s"] * 1e6,
        "period_error_p99_pct": lp["period_error_p99_pct"],
        "period_max_us": lp["period_max_s"] * 1e6,
        "overruns": lp["overruns"],
        "work_mean_us": lp["work_mean_s"] * 1e6,
        "work_p99_us": lp["work_p99_s"] * 1e6,
        "cpu_per_tick_us": d["cpu_s"] / ticks * 1e6,
        "joint_replies_missing": d["frames"]["joint_replies_missing"],
        "faults": d["faults"],
        "state": d["state"],
        "scheduler": d["realtime"]["scheduler"],
        "mlockall": d["realtime"]["mlockall"],
    }


CASES = {
    "500Hz telemetry+recording": ("control.rate_hz=500",),
    "500Hz both off": (
        "control.rate_hz=500",
        "service.telemetry=false",
        "recorder.enabled=false",
    ),
    "500Hz telemetry only": ("control.rate_hz=500", "recorder.enabled=false"),
    "500Hz recording only": ("control.rate_hz=500", "service.telemetry=false"),
    "500Hz asyncio-timer wait": ("control.rate_hz=500", "service.precise_wait_s=0"),
    "500Hz writer thread": ("control.rate_hz=500", "recorder.process=false"),
    "1kHz telemetry+recording": ("control.rate_hz=1000",),
    "1kHz both off": (
        "control.rate_hz=1000",
        "service.telemetry=false",
        "recorder.enabled=false",
    ),
}


def _line(name: str, f: dict) -> str:
    return (
        f"{name:28s} {f['rate_hz']:7.1f} Hz  p99 period error "
        f"{f['period_error_p99_us']:6.0f} us ({f['period_error_p99_pct']:4.1f} %)  "
        f"overruns {f['overruns']:4d}/{f['ticks']}  "
        f"work mean {f['work_mean_us']:5.0f} us p99 {f['work_p99_us']:5.0f} us  "
        f"cpu/tick {f['cpu_per_tick_us']:5.0f} us  missing {f['joint_replies_missing']}  "
        f"[{f['scheduler']}, {f['state']}{': ' + f['faults'][0] if f['faults'] else ''}]"
    )


# The default duration ends the walk at a half-cycle boundary: a stop at a whole-cycle
# boundary currently trips the controller's post-sway (see the service report).
def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=9.7, help="duration of each run")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true", help="only the two 500 Hz cases")
    p.add_argument("--case", action="append", default=[], help="run only this case")
    p.add_argument("--set", dest="extra", action="append", default=[], help="extra override")
    p.add_argument("--repeat", type=int, default=3, help="rounds over all cases (median)")
    args = p.parse_args()
    names = list(CASES)
    if args.quick:
        names = ["500Hz telemetry+recording", "500Hz both off"]
    if args.case:
        names = [n for n in names if n in args.case]
    cases = {n: CASES[n] for n in names}
    # Rounds: every case once per round, in the same order, so a noisy spell of this shared
    # host hits all cases alike; per case the median run (by p99 period error) is reported,
    # with the range over the rounds.
    runs: dict[str, list[dict]] = {n: [] for n in cases}
    for k in range(args.repeat):
        for name, overrides in cases.items():
            f = figures(run(args.seconds, *overrides, *args.extra))
            runs[name].append(f)
            if not args.json:
                print(f"round {k + 1}/{args.repeat}  {_line(name, f)}", flush=True)
    out = {}
    for name, rs in runs.items():
        ranked = sorted(rs, key=lambda f: f["period_error_p99_us"])
        out[name] = dict(ranked[len(ranked) // 2])
        out[name]["period_error_p99_pct_range"] = [
            ranked[0]["period_error_p99_pct"],
            ranked[-1]["period_error_p99_pct"],
        ]
    if not args.json:
        print(f"median of {args.repeat} rounds (p99 period error range over the rounds):")
        for name, f in out.items():
            lo, hi = f["period_error_p99_pct_range"]
            print(f"{_line(name, f)}  range {lo:.1f}-{hi:.1f} %")
    for hz in ("500Hz", "1kHz"):
        on, off = out.get(f"{hz} telemetry+recording"), out.get(f"{hz} both off")
        if on and off:
            cost = {
                "work_mean_us": on["work_mean_us"] - off["work_mean_us"],
                "cpu_per_tick_us": on["cpu_per_tick_us"] - off["cpu_per_tick_us"],
            }
            out[f"{hz} telemetry+recording cost per tick"] = cost
            if not args.json:
                print(
                    f"{hz}: telemetry + recording cost per tick: loop work "
                    f"{cost['work_mean_us']:+.0f} us, process CPU {cost['cpu_per_tick_us']:+.0f} us"
                )
    out["load_average"] = os.getloadavg()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"load average at the end: {out['load_average']} (2 cores; other work skews these)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
