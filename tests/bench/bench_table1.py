"""Benchmark: ``titan-daemon paper table1`` runs in well under a second.

Run: ``python -m tests.bench.bench_table1 [--json] [--repeat N]``

Figures, each next to a baseline measured in the same run (the machines are shared and
absolute times drift):

* table1 (closed forms + 1-D optimisation in A), in-process, per call, against the same
  three columns evaluated by numeric integration (scipy quad of the trajectories);
* the CLI in-process (``main(["paper", "table1", "--json"])``, printing included);
* the CLI as a fresh process, against a bare ``python -c pass`` and a process that only
  imports numpy and scipy.optimize (the floor for any command using them).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import statistics
import subprocess
import sys
import time


def _per_call(fn, repeat: int) -> float:
    """Median seconds per call over ``repeat`` timed calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _process(argv: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=50, help="timed in-process calls")
    ap.add_argument("--process-repeat", type=int, default=5, help="timed process starts")
    args = ap.parse_args()

    from titan_daemon.cli import main as cli_main
    from titan_daemon.control import sway
    from titan_daemon.paper import section2 as paper

    th = math.radians(30.0)

    def closed_form() -> None:
        paper.table1()

    def numeric() -> None:
        for build in sway.OPTIMA.values():
            sway.rho_numeric(build(1.0, 0.2, 0.2, th))

    def cli_in_process() -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            cli_main(["paper", "table1", "--json"])

    py = sys.executable
    results = {
        "table1_closed_form_s": _per_call(closed_form, args.repeat),
        "table1_numeric_integration_s": _per_call(numeric, max(5, args.repeat // 5)),
        "cli_in_process_s": _per_call(cli_in_process, args.repeat),
        "cli_process_s": _process(
            [py, "-m", "titan_daemon.cli", "paper", "table1", "--json"], args.process_repeat
        ),
        "baseline_python_pass_s": _process([py, "-c", "pass"], args.process_repeat),
        "baseline_import_numpy_scipy_s": _process(
            [py, "-c", "import numpy, scipy.optimize"], args.process_repeat
        ),
    }
    results["speedup_closed_form_vs_numeric"] = (
        results["table1_numeric_integration_s"] / results["table1_closed_form_s"]
    )
    if args.json:
        print(json.dumps(results))
        return 0
    r = results
    print("paper table1 benchmark (median)")
    print(f"  table1 closed form, in-process     {r['table1_closed_form_s'] * 1e3:9.3f} ms")
    print(
        f"  same columns by numeric quad       {r['table1_numeric_integration_s'] * 1e3:9.3f} ms"
        f"   ({r['speedup_closed_form_vs_numeric']:.0f}x slower)"
    )
    print(f"  CLI main([...]) in-process         {r['cli_in_process_s'] * 1e3:9.3f} ms")
    print(f"  CLI as a new process               {r['cli_process_s'] * 1e3:9.1f} ms")
    print(f"    baseline: python -c pass         {r['baseline_python_pass_s'] * 1e3:9.1f} ms")
    print(
        f"    baseline: import numpy, scipy    {r['baseline_import_numpy_scipy_s'] * 1e3:9.1f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
