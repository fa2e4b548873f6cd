"""Real-time support of the service: tick timing statistics, the tick wait, and the
process set-up (SCHED_FIFO, mlockall, timer slack, GIL switch interval).

Waiting for a tick. asyncio's default (epoll) selector rounds every timer wait *up* to
whole milliseconds, so ``asyncio.sleep`` / ``call_at`` wake 0..1 ms after the deadline: at
500 Hz up to half a period. The service therefore runs on :func:`precise_event_loop`
(``select()``, microsecond timeouts; the JointBus reply timer then needs only 0.1 ms of
lead), and :func:`wait_until` waits with asyncio until ``precise_s`` before the deadline
(other tasks and Zenoh/CAN callbacks run meanwhile) and sleeps the rest with a blocking
``time.sleep`` on the monotonic clock, which releases the GIL and, with the timer slack
lowered to 1 us (:func:`setup_realtime`), wakes within tens of microseconds. Measured
(``tests/bench/bench_service.py``, 500 Hz, telemetry and recording on): p99 period error
0.14 ms this way, 0.5 ms with asyncio timers alone (``precise_s = 0``) on the same loop.

The GIL. Waking from the blocking sleep, the loop thread must get the GIL back from
whichever Python thread took it meanwhile (telemetry publisher, MCAP writer); that
thread gives it up at its next switch-interval check, or later when it was preempted
itself. ``spin_s`` ends the blocking sleep that much early and busy-waits the rest,
holding the GIL: the thread is back in the interpreter before the deadline. (The spin
is shorter than the switch interval, so it is not forced to hand the GIL over.)

Statistics. :class:`LoopTiming` keeps the last ``window`` ticks in ring buffers (the
live figures in telemetry and status) and whole-run histograms with 1 us bins (the
summary at exit), so neither grows with the run time.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import math
import os
import resource
import selectors
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "LoopTiming",
    "RealtimeReport",
    "percentile_from_histogram",
    "precise_event_loop",
    "run_precise",
    "set_timer_slack",
    "setup_realtime",
    "wait_until",
]

_HIST_BIN_S = 1e-6
_HIST_BINS = 100_000  # 0 .. 100 ms; longer values land in the last bin


def _hist_index(x: float) -> int:
    i = int(x * 1e6)
    return i if 0 <= i < _HIST_BINS else (_HIST_BINS - 1 if i > 0 else 0)


def percentile_from_histogram(hist: np.ndarray, q: float, bin_s: float = _HIST_BIN_S) -> float:
    """The q-th percentile (0..100) of the values counted in ``hist`` (bin i holds
    values in [i, i+1) * bin_s), as the upper edge of the bin it falls in; nan if empty."""
    n = int(hist.sum())
    if n == 0:
        return math.nan
    rank = max(1, math.ceil(q / 100.0 * n))
    i = int(np.searchsorted(np.cumsum(hist), rank))
    return (i + 1) * bin_s


class LoopTiming:
    """Per-tick timing of the control loop.

    Call :meth:`tick` at the start of every tick with the wake-up time and the deadline it
    was meant for, and :meth:`tick_end` when its work is done. Times are monotonic
    seconds. ``period`` is wake-up to wake-up; ``error`` its distance from the nominal
    period; ``late`` how long after its deadline a tick woke; ``work`` the time from
    wake-up to the end of the tick. An *overrun* is a tick whose work ended after the
    next deadline; ``skipped`` counts deadlines dropped to catch up after a stall.
    """

    def __init__(self, period_s: float, window: int = 4096) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s = {period_s!r} must be > 0")
        self.period_s = period_s
        self.window = window
        self._period = np.zeros(window)
        self._late = np.zeros(window)
        self._work = np.zeros(window)
        self._i = 0
        self._n = 0
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.first_wake: float | None = None
        self.last_wake: float | None = None
        self.last_end: float | None = None
        self.max_period_s = 0.0
        self.max_late_s = 0.0
        self.max_work_s = 0.0
        self.hist_error = np.zeros(_HIST_BINS, dtype=np.int64)
        self.hist_period = np.zeros(_HIST_BINS, dtype=np.int64)
        self.hist_work = np.zeros(_HIST_BINS, dtype=np.int64)
        self._wake = 0.0

    def tick(self, wake_s: float, deadline_s: float) -> None:
        """A tick woke at ``wake_s`` for ``deadline_s``."""
        i = self._i
        late = wake_s - deadline_s
        self._late[i] = late
        if late > self.max_late_s:
            self.max_late_s = late
        prev = self.last_wake
        if prev is not None:
            p = wake_s - prev
            self._period[i] = p
            if p > self.max_period_s:
                self.max_period_s = p
            self.hist_period[_hist_index(p)] += 1
            self.hist_error[_hist_index(abs(p - self.period_s))] += 1
        else:
            self.first_wake = wake_s
            self._period[i] = self.period_s
        self.last_wake = wake_s
        self._wake = wake_s
        self.ticks += 1

    def tick_end(self, end_s: float, next_deadline_s: float) -> None:
        i = self._i
        w = end_s - self._wake
        self._work[i] = w
        if w > self.max_work_s:
            self.max_work_s = w
        self.hist_work[_hist_index(w)] += 1
        if end_s > next_deadline_s:
            self.overruns += 1
        self.last_end = end_s
        self._i = (i + 1) % self.window
        if self._n < self.window:
            self._n += 1

    def _recent(self, a: np.ndarray) -> np.ndarray:
        return a[: self._n] if self._n < self.window else a

    def stats(self) -> dict[str, Any]:
        """Live figures over the last ``window`` ticks (the ``diagnostics.loop`` object of
        the telemetry: rate_hz, period_p50_s, period_p99_s, period_max_s, overruns, ticks,
        plus period_error_p99_s, late_p99_s, work_p50_s, work_p99_s, skipped)."""
        n = self._n
        if n < 2:
            nan = math.nan
            return {
                "rate_hz": nan,
                "period_p50_s": nan,
                "period_p99_s": nan,
                "period_max_s": nan,
                "overruns": self.overruns,
                "ticks": self.ticks,
                "period_error_p99_s": nan,
                "late_p99_s": nan,
                "work_p50_s": nan,
                "work_p99_s": nan,
                "skipped": self.skipped,
                "nominal_period_s": self.period_s,
            }
        period = self._recent(self._period)
        late = self._recent(self._late)
        work = self._recent(self._work)
        p50, p99 = np.percentile(period, (50, 99))
        err99 = float(np.percentile(np.abs(period - self.period_s), 99))
        w50, w99 = np.percentile(work, (50, 99))
        mean = float(period.mean())
        return {
            "rate_hz": 1.0 / mean if mean > 0 else math.nan,
            "period_p50_s": float(p50),
            "period_p99_s": float(p99),
            "period_max_s": float(period.max()),
            "overruns": self.overruns,
            "ticks": self.ticks,
            "period_error_p99_s": err99,
            "late_p99_s": float(np.percentile(late, 99)),
            "work_p50_s": float(w50),
            "work_p99_s": float(w99),
            "skipped": self.skipped,
            "nominal_period_s": self.period_s,
        }

    def run_stats(self) -> dict[str, Any]:
        """Whole-run figures from the histograms (1 us resolution)."""
        span = (
            (self.last_wake - self.first_wake)
            if self.first_wake is not None and self.last_wake is not None
            else 0.0
        )
        pct = percentile_from_histogram
        return {
            "ticks": self.ticks,
            "rate_hz": (self.ticks - 1) / span if span > 0 else math.nan,
            "nominal_rate_hz": 1.0 / self.period_s,
            "period_p50_s": pct(self.hist_period, 50),
            "period_p99_s": pct(self.hist_period, 99),
            "period_max_s": self.max_period_s,
            "period_error_p50_s": pct(self.hist_error, 50),
            "period_error_p99_s": pct(self.hist_error, 99),
            "period_error_p99_pct": 100.0 * pct(self.hist_error, 99) / self.period_s,
            "late_max_s": self.max_late_s,
            "work_p50_s": pct(self.hist_work, 50),
            "work_p99_s": pct(self.hist_work, 99),
            "work_max_s": self.max_work_s,
            "work_mean_s": _hist_mean(self.hist_work),
            "overruns": self.overruns,
            "skipped": self.skipped,
        }


def _hist_mean(hist: np.ndarray) -> float:
    n = int(hist.sum())
    if n == 0:
        return math.nan
    centres = (np.arange(hist.size) + 0.5) * _HIST_BIN_S
    return float((hist * centres).sum() / n)


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """An asyncio loop on ``select()`` (microsecond timeouts) instead of epoll
    (milliseconds). The loop watches only a handful of descriptors (its self-pipe and the
    CAN sockets), far below select's FD_SETSIZE. Marked ``titan_precise_timers``."""
    loop = asyncio.SelectorEventLoop(selectors.SelectSelector())
    loop.titan_precise_timers = True  # type: ignore[attr-defined]
    return loop


def run_precise(coro: Any) -> Any:
    """``asyncio.run`` on :func:`precise_event_loop`."""
    with asyncio.Runner(loop_factory=precise_event_loop) as runner:
        return runner.run(coro)


async def wait_until(deadline_s: float, precise_s: float, spin_s: float = 0.0) -> None:
    """Wait until the monotonic clock reaches ``deadline_s``: asyncio until
    ``precise_s`` before it, then a blocking sleep until ``spin_s`` before it, then a
    busy wait (see the module doc). Always yields to the loop at least once."""
    now = time.monotonic()
    coarse = deadline_s - precise_s
    if coarse > now:
        await asyncio.sleep(coarse - now)
    else:
        await asyncio.sleep(0)
    if precise_s > 0:
        mono = time.monotonic
        rest = deadline_s - spin_s - mono()
        if rest > 0:
            time.sleep(rest)
        while mono() < deadline_s:  # holding the GIL at the deadline (module doc)
            pass


# --------------------------------------------------------------------------- process set-up


@dataclass
class RealtimeReport:
    """What :func:`setup_realtime` did (printed at start, in status and the summary)."""

    scheduler: str = "SCHED_OTHER"
    priority: int = 0
    fifo: str = "not requested"
    mlockall: str = "not requested"
    timer_slack: str = "unchanged"
    switch_interval_s: float = 0.005
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "scheduler": self.scheduler,
            "priority": self.priority,
            "fifo": self.fifo,
            "mlockall": self.mlockall,
            "timer_slack": self.timer_slack,
            "gil_switch_interval_s": self.switch_interval_s,
        }

    def line(self) -> str:
        return (
            f"{self.scheduler} {self.priority} (fifo: {self.fifo}); mlockall: {self.mlockall}; "
            f"timer slack: {self.timer_slack}; GIL switch interval "
            f"{self.switch_interval_s * 1e6:g} us"
        )


_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK = 29


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name or "libc.so.6", use_errno=True)


def _policy_name(policy: int) -> str:
    base = policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE"):
        if getattr(os, name, None) == base:
            return name
    return f"policy {base}"


def set_timer_slack(ns: int = 1000) -> str:
    """Timer slack of the calling thread (``prctl(PR_SET_TIMERSLACK)``, no privilege):
    how late the kernel may end its sleeps (default 50 us). Returns what happened."""
    try:
        if _libc().prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0) == 0:
            return f"{ns / 1000:g} us"
        return f"unchanged ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as e:
        return f"unchanged ({e})"


def setup_realtime(
    fifo_priority: int, lock_memory: bool, switch_interval_s: float
) -> RealtimeReport:
    """Prepare the calling thread (the control loop's) and the process for real time.

    * ``sys.setswitchinterval(switch_interval_s)``.
    * Timer slack of this thread to 1 us (``prctl(PR_SET_TIMERSLACK)``; no privilege), so
      the blocking tail of :func:`wait_until` wakes on time.
    * ``fifo_priority > 0``: SCHED_FIFO at that priority for this thread, with
      SCHED_RESET_ON_FORK so threads started later (Zenoh, recorder, CAN readers,
      ``asyncio.to_thread`` workers) begin under SCHED_OTHER. Needs CAP_SYS_NICE or an
      RLIMIT_RTPRIO (``LimitRTPRIO=`` in the unit) of at least that priority.
    * ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, only when the memory lock
      limit cannot be hit later (RLIMIT_MEMLOCK unlimited, or running as root): with a
      finite limit MCL_FUTURE would make later allocations fail.

    Never raises: refusals are reported in the returned :class:`RealtimeReport`.
    """
    rep = RealtimeReport()
    sys.setswitchinterval(switch_interval_s)
    rep.switch_interval_s = sys.getswitchinterval()
    rep.timer_slack = set_timer_slack()
    libc = None
    with contextlib.suppress(OSError):
        libc = _libc()
    if fifo_priority > 0:
        try:
            flags = getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, os.SCHED_FIFO | flags, os.sched_param(fifo_priority))
            rep.fifo = f"set, priority {fifo_priority}"
        except PermissionError:
            soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
            rep.fifo = (
                f"not permitted (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {fifo_priority}; "
                f"RLIMIT_RTPRIO is {soft}; under systemd use CPUSchedulingPolicy=fifo or "
                "LimitRTPRIO=)"
            )
        except (OSError, AttributeError) as e:
            rep.fifo = f"failed: {e}"
    else:
        rep.fifo = "not requested (service.sched_fifo_priority = 0)"
    with contextlib.suppress(OSError, AttributeError):
        rep.scheduler = _policy_name(os.sched_getscheduler(0))
        rep.priority = os.sched_getparam(0).sched_priority
    if lock_memory:
        soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        unlimited = soft == resource.RLIM_INFINITY
        if not unlimited and os.geteuid() != 0:
            rep.mlockall = (
                f"not permitted: RLIMIT_MEMLOCK is {soft} bytes (LimitMEMLOCK=infinity in the "
                "unit, or ulimit -l unlimited)"
            )
        elif libc is None:
            rep.mlockall = "failed: no libc"
        elif libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            rep.mlockall = "locked (current and future)"
        else:
            rep.mlockall = f"failed: {os.strerror(ctypes.get_errno())}"
    else:
        rep.mlockall = "not requested (service.lock_memory = false)"
    return rep
