"""The titan-sim command line."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from sim_bus.cli import main


def test_help_documents_the_options_and_the_bench(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for word in (
        "--interface",
        "--channels",
        "socketcan",
        "virtual",
        "--fault",
        "bench",
        "SIGTERM",
        "--config",
        "--set",
        "--status-interval",
    ):
        assert word in out
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    assert "--json" in capsys.readouterr().out


@pytest.mark.timeout(120)
def test_bench_json_reports_the_rtf_the_split_and_the_baseline(capsys):
    assert main(["bench", "--json", "--seconds", "0.2"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["control_hz"] == 500 and r["physics_hz"] == 1000
    assert r["rtf_simulator"] > 0 and r["rtf_closed_loop"] > 0
    assert r["rtf_simulator"] > r["rtf_closed_loop"]
    p = r["per_period_us"]
    assert p["physics"] + p["nodes"] + p["bus"] == pytest.approx(p["simulator"], abs=0.05)
    assert p["simulator"] + p["controller"] == pytest.approx(p["total"], abs=0.05)
    assert r["baseline"]["bare_mj_step_per_s"] > 0
    assert r["frames_per_period"] == {"commands": 12, "replies": 12.0, "sensor": 3.0}
    assert r["stand_check"]["tilt_deg"] < 0.5


@pytest.mark.timeout(60)
def test_runs_in_real_time_on_virtual_and_prints_status_lines(capsys):
    assert (
        main(
            [
                "--interface",
                "virtual",
                "--channels",
                "sa,sb,sc,sd",
                "--duration",
                "0.6",
                "--status-interval",
                "0.2",
                "--fault",
                "fl_knee:silent=true@0.1",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "virtual can0->sa" in out and "titan-sim: stopped" in out
    status = [line for line in out.splitlines() if line.startswith("titan-sim t=")]
    assert len(status) >= 3
    assert "faults=fl_knee" in status[-1]


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["--set", "sim.terrain=lava", "--duration", "0.1"], "sim.terrain"),
        (["--interface", "virtual", "--channels", "a,b", "--duration", "0.1"], "config has 4"),
        (
            ["--interface", "virtual", "--fault", "fl_knee:loud=1", "--duration", "0.1"],
            "unknown key",
        ),
        (
            ["--interface", "virtual", "--fault", "nobody:silent=1", "--duration", "0.1"],
            "no fault target",
        ),
        (["bench", "--set", "sim.physics_dt_s=0.0015", "--seconds", "0.1"], "physics steps"),
    ],
)
def test_bad_input_exits_2_naming_the_problem(capsys, argv, msg):
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


@contextlib.contextmanager
def _running_titan_sim():
    """``titan-sim --interface virtual`` as a process, yielded once its first status line
    is out (its signal handlers are installed then); killed if it is still running."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "sim_bus.cli", "--interface", "virtual", "--status-interval", "0.2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        first = p.stdout.readline()
        assert first.startswith("titan-sim: virtual"), first + p.stderr.read()
        assert p.stdout.readline().startswith("titan-sim t=")
        yield p
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.timeout(60)
def test_the_process_stops_cleanly_on_sigterm():
    with _running_titan_sim() as p:
        time.sleep(0.1)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    assert "titan-sim: stopped" in out


@pytest.mark.timeout(60)
def test_a_burst_of_signals_still_stops_it():
    """What a child with PR_SET_PDEATHSIG gets when the daemon dies (one SIGTERM per
    exiting daemon thread): a handler that took a lock (threading.Event.set) could be
    re-entered inside itself and wait for that lock forever (seen in the run --sim
    simulator, 1 kill in ~10 under load). sim_bus.StopRequest takes no lock."""
    with _running_titan_sim() as p:
        for k in range(300):
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGTERM if k % 2 else signal.SIGINT)
        out, err = p.communicate(timeout=20)  # a deadlocked handler never returns
    # The first signal stops it; one that lands after it restored the default handlers on
    # its way out terminates it (-SIGTERM, -SIGINT): either way it ended.
    assert p.returncode in (0, -signal.SIGTERM, -signal.SIGINT), err
    if p.returncode == 0:
        assert "titan-sim: stopped" in out


def test_stop_request_is_set_by_a_signal_handler_call():
    from sim_bus import StopRequest

    stop = StopRequest()
    assert not stop.is_set()
    stop.set(signal.SIGTERM, None)  # the handler's arguments
    stop.set()
    assert stop.is_set()
