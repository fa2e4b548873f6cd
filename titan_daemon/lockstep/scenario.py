"""``titan-daemon scenario NAME``: closed-loop runs in lockstep sim time.

The whole path is exercised: TrotController -> JointBus (drivers) -> python-can
virtual CAN -> emulated joint controllers -> MuJoCo plant -> emulated sensors ->
SensorReader (drivers) -> controller. The simulator owns time: every control period
it advances the plant by exactly that period, so a run is faster than real time and
does not depend on the machine's speed (the controller waits for every frame the
simulator sent before it computes the next tick).

Metrics (the JSON keys), all from the plant's truth (``SimRobot.truth()``), never from
what the controller believes:

* ``distance_m``, ``mean_speed_mps``: forward (x) travel of the true body centre during
  the walk mode (from the first to the last support phase), and that over its duration;
  ``distance_commanded_m`` = commanded speed x that duration, ``distance_ratio`` their
  quotient; ``lateral_drift_m`` and ``yaw_drift_deg`` the body's y and heading change
  over the walk.
* ``phi1_rms_deg``, ``phi1_max_deg``: the paper's phi1, the inclination of the true body
  about the TRUE support diagonal (the line through the two support soles as the plant
  has them), sampled in the plan's two-leg support.
* ``zmp_to_diagonal_rms_m``, ``zmp_to_diagonal_max_m``: distance of the point-mass ZMP of
  the true centre of mass from that diagonal in two-leg support. The CoM acceleration is
  the second derivative of a Savitzky-Golay fit (cubic, ``ZMP_SMOOTH_S`` window) of the
  sampled CoM trajectory within each two-leg phase (never across a support switch, where
  the ZMP jumps to the other diagonal), so it is not the noise of a one-tick finite
  difference; what it leaves out is the legs' centroidal angular momentum (a few
  millimetres). The soles are 0.052 m pads: a ZMP within 0.026 m of the diagonal is on
  them.
* ``swing_contacts``: times a foot touched the ground while the plan had it more than
  ``SWING_CLEARANCE_M`` above it (a stubbed or dragged swing; touch-down itself is not
  counted).
* ``energy_j``: positive mechanical work of all joints; ``specific_resistance`` Eq. 32:
  energy / (weight * distance).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from titan_daemon.config import LEGS, Config
from titan_daemon.control.attitude import make_feedback
from titan_daemon.control.support import line_distance, support_line
from titan_daemon.control.sway import G
from titan_daemon.control.trot import RobotState, TrotController, posture_blend

SCENARIOS = ("stand", "flat-trot", "energy", "generalized-trot", "step", "push")
STAND_HOLD_S = 5.0
FLAT_TROT_S = 20.0
ENERGY_SWAYS = ("lateral", "lateral_longitudinal", "3d", "none")
# In lockstep the wait for replies is bounded by wall time only to survive a broken
# simulator: the simulator answers every command before the cycle awaits.
LOCKSTEP_REPLY_TIMEOUT_S = 0.5
# Metrics: a swinging sole planned this high must not touch the ground; the CoM's
# acceleration for the ZMP is smoothed over this window.
SWING_CLEARANCE_M = 0.01
ZMP_SMOOTH_S = 0.05


def phi1_of_truth(truth: Any, support: Any) -> tuple[float, float, float]:
    """The paper's phi1 [rad] from the plant's truth: the tilt of the body's z axis about
    the TRUE support diagonal through the soles of the two ``support`` legs, (z x b_z) . e
    with e = (-sin theta, cos theta, 0), a right-handed rotation about e
    (control/attitude.py's sense); with that diagonal's (theta, d)."""
    i, j = (LEGS.index(leg) for leg in support)
    feet = truth.foot_pos_m
    theta, d = support_line(feet[i], feet[j])
    w, qx, qy, qz = (float(v) for v in truth.body_quat)
    bx, by = 2.0 * (qx * qz + w * qy), 2.0 * (qy * qz - w * qx)
    tilt = bx * math.cos(theta) + by * math.sin(theta)
    return math.asin(max(-1.0, min(1.0, tilt))), theta, d


def savgol_second_derivative(x: np.ndarray, window: int, delta_s: float) -> np.ndarray:
    """d2x/dt2 of samples ``x`` (n, ...) spaced ``delta_s`` apart, by a Savitzky-Golay fit:
    a cubic least-squares fit over each centred window of ``window`` (odd) samples; the
    first and last window//2 samples take the derivative of the fit to the first and last
    window (scipy.signal.savgol_filter(x, window, 3, deriv=2, mode="interp"); scipy.signal
    takes 0.6 s to import, a tenth of a short scenario)."""
    n, half = len(x), window // 2
    if window % 2 == 0 or window < 5 or n < window:
        raise ValueError(f"window {window} must be odd, >= 5 and <= the {n} samples")
    s = np.arange(-half, half + 1, dtype=float)
    vander = np.vander(s, 4, increasing=True)  # columns 1, s, s^2, s^3
    pinv = np.linalg.pinv(vander)  # rows: the fit's coefficients from the window's samples
    x = np.asarray(x, dtype=float)
    flat = x.reshape(n, -1)
    out = np.empty_like(flat)
    # interior: the second derivative at the centre is 2 * c2 of the centred fit
    windows = np.lib.stride_tricks.sliding_window_view(flat, window, axis=0)  # (n-w+1, k, w)
    out[half : n - half] = 2.0 * windows @ pinv[2]
    # edges: the fit to the first / last window, its second derivative 2 c2 + 6 c3 s
    for rows, sel in (
        (slice(0, window), slice(0, half)),
        (slice(n - window, n), slice(n - half, n)),
    ):
        c = pinv @ flat[rows]  # (4, k)
        pos = s[:half] if sel.start == 0 else s[half + 1 :]
        out[sel] = 2.0 * c[2] + 6.0 * c[3] * pos[:, None]
    return (out / delta_s**2).reshape(x.shape)


@dataclass
class Metrics:
    """Accumulates the figures of one run from the plant's truth (see module doc)."""

    mass_kg: float
    height_m: float
    speed_mps: float = 0.0  # commanded, for distance_commanded_m
    t_walk0: float | None = None
    x_walk0: float = 0.0
    y_walk0: float = 0.0
    yaw_walk0: float = 0.0
    t_walk1: float | None = None
    x_walk1: float = 0.0
    y_walk1: float = 0.0
    yaw_walk1: float = 0.0
    phi1: list[float] = field(default_factory=list)
    swing_contacts: int = 0
    energy_j: float = 0.0
    fell: bool = False
    dt_s: float = 0.0
    com: list[tuple[float, float, float]] = field(default_factory=list)
    # (sample index into com, support phase, theta, d of the true support diagonal) in
    # two-leg support
    diagonals: list[tuple[int, Any, float, float]] = field(default_factory=list)
    stubbed: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))

    def update(self, truth: Any, plan: Any, dt: float, t: float) -> None:
        self.dt_s = dt
        self.energy_j += float(np.maximum(truth.tau_nm * truth.qd_radps, 0.0).sum()) * dt
        roll, pitch, yaw = (float(v) for v in truth.body_rpy_rad)
        if truth.body_pos_m[2] < 0.5 * self.height_m or max(abs(roll), abs(pitch)) > math.radians(
            45
        ):
            self.fell = True
        self.com.append(tuple(float(v) for v in truth.com_pos_m))
        if plan.mode != "walk":
            return
        x, y = float(truth.body_pos_m[0]), float(truth.body_pos_m[1])
        if self.t_walk0 is None:
            self.t_walk0, self.x_walk0, self.y_walk0, self.yaw_walk0 = t, x, y, yaw
        self.t_walk1, self.x_walk1, self.y_walk1, self.yaw_walk1 = t, x, y, yaw
        contact = np.asarray(truth.foot_contact, dtype=bool)
        high = np.array(
            [
                plan.swing[i] is not None and plan.swing_height_m[i] > SWING_CLEARANCE_M
                for i in range(4)
            ]
        )
        stubbed = contact & high
        self.swing_contacts += int(np.count_nonzero(stubbed & ~self.stubbed))
        self.stubbed = stubbed
        if plan.support_diagonal is not None and sum(plan.support) == 2:
            phi1, theta, d = phi1_of_truth(truth, plan.support_diagonal[2])
            self.phi1.append(phi1)
            phase = (plan.gait.cycle, plan.gait.half) if plan.gait is not None else None
            self.diagonals.append((len(self.com) - 1, phase, theta, d))

    def zmp_distances(self) -> np.ndarray:
        """|distance| (m) of the smoothed point-mass ZMP from the true support diagonal at
        each two-leg sample (module doc). The fit runs over each two-leg phase on its own:
        at a support switch the ZMP jumps to the other diagonal and the CoM acceleration
        jumps with it, which a window across the switch would smear."""
        com = np.asarray(self.com)
        window = max(5, 2 * round(ZMP_SMOOTH_S / self.dt_s / 2) + 1) if self.dt_s else 0
        out = []
        k = 0
        while k < len(self.diagonals):
            end = k + 1  # a phase: consecutive samples on the same diagonal
            while (
                end < len(self.diagonals)
                and self.diagonals[end][0] == self.diagonals[end - 1][0] + 1
                and self.diagonals[end][1] == self.diagonals[k][1]
            ):
                end += 1
            run = self.diagonals[k:end]
            k = end
            if window == 0 or len(run) < window:
                continue
            c = com[run[0][0] : run[-1][0] + 1]
            a = savgol_second_derivative(c, window, self.dt_s)
            lever = c[:, 2] / (G + a[:, 2])
            zmp = c[:, :2] - lever[:, None] * a[:, :2]
            for z, (_, _, theta, d) in zip(zmp.tolist(), run, strict=True):
                out.append(abs(line_distance(z, theta, d)))
        return np.asarray(out)

    def result(self) -> dict[str, Any]:
        phi = np.degrees(np.asarray(self.phi1)) if self.phi1 else np.zeros(1)
        dist = self.x_walk1 - self.x_walk0
        walk_t = (self.t_walk1 or 0.0) - (self.t_walk0 or 0.0)
        z = self.zmp_distances()
        z = z if z.size else np.zeros(1)
        commanded = self.speed_mps * walk_t
        return {
            "distance_m": dist,
            "distance_commanded_m": commanded,
            "distance_ratio": dist / commanded if commanded > 0 else None,
            "mean_speed_mps": dist / walk_t if walk_t > 0 else 0.0,
            "lateral_drift_m": self.y_walk1 - self.y_walk0,
            "yaw_drift_deg": math.degrees(
                math.remainder(self.yaw_walk1 - self.yaw_walk0, 2 * math.pi)
            ),
            "phi1_rms_deg": float(np.sqrt(np.mean(phi**2))),
            "phi1_max_deg": float(np.max(np.abs(phi))),
            "zmp_to_diagonal_rms_m": float(np.sqrt(np.mean(z**2))),
            "zmp_to_diagonal_max_m": float(np.max(z)),
            "swing_contacts": self.swing_contacts,
            "fell": self.fell,
            "energy_j": self.energy_j,
            "specific_resistance": (
                self.energy_j / (self.mass_kg * G * dist) if dist > 1e-6 else None
            ),
        }


class LockstepBus:
    """The controller's end of a virtual channel in lockstep.

    Every frame the simulator sends is known to be in once ``respond``/``advance``
    returned, so the rig handles them right then with :meth:`CanChannel.poll` on the
    loop thread: no reader wakes up. The file descriptor is a pipe nobody writes: it
    puts the bus on the drivers' reader path (whose reader then never fires) instead of
    python-can's Notifier thread. Behaviour at the wire is the virtual bus's.
    """

    def __init__(self, inner: Any) -> None:
        from sim_bus.canbus import put_unbounded

        self._put = put_unbounded  # the simulator's own hand-over into a receive queue
        self.inner = inner
        self.channel_info = f"lockstep {inner.channel_info}"
        self._r, self._w = os.pipe()

    def fileno(self) -> int:
        return self._r

    def recv(self, timeout: float | None = None) -> Any:
        # Lockstep is single-threaded and nobody blocks on these queues: pop the virtual
        # bus's deque directly (VirtualBus.recv's queue.get costs a lock and a condition
        # per frame); with filters set, python-can's own recv applies them.
        inner = self.inner
        if inner.filters:
            return inner.recv(0)
        dq = inner.queue.queue
        return dq.popleft() if dq else None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        # VirtualBus.send deep-copies the frame for every receiver; the drivers build a
        # fresh Message per frame and the simulator is the only receiver, so hand it over.
        inner = self.inner
        inner._check_if_open()
        msg.channel = inner.channel_id
        msg.is_rx = True
        own = inner.queue
        for q in inner.channel:
            if q is not own:
                self._put(q, [msg])

    def set_filters(self, filters: Any = None) -> None:
        self.inner.set_filters(filters)

    @property
    def state(self) -> Any:
        return self.inner.state

    def shutdown(self) -> None:
        self.inner.shutdown()
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)


class LockstepRig:
    """Simulator + drivers on virtual CAN, stepped in lockstep (see module doc)."""

    def __init__(self, cfg: Config) -> None:
        from drivers.bus import BusManager
        from drivers.joint_bus import JointBus
        from drivers.sensors import SensorReader
        from sim_bus.robot import SimRobot

        cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, interface="virtual"))
        self.cfg = cfg
        self.sim = SimRobot(cfg)
        self._plant, self._dt = self.sim.plant, self.sim.plant.dt_s
        clock = self.now
        self._lockstep_buses: dict[str, LockstepBus] = {}

        def factory(_interface: str, channel: str, _filters: Any) -> LockstepBus:
            bus = LockstepBus(self.sim.open_host_bus(channel))
            self._lockstep_buses[channel] = bus  # a reopened channel replaces its end
            return bus

        self.buses = BusManager(cfg.can, bus_factory=factory, clock=clock)
        self._channels = list(self.buses.channels.values())
        self.joints = JointBus(cfg, self.buses, damping_kd=cfg.control.damping_kd)
        self.reader = SensorReader(cfg.sensors, clock=clock)
        self.reader.attach(self.buses)
        self.period_s = 1.0 / cfg.control.rate_hz

    def now(self) -> float:
        return self._plant.steps * self._dt  # sim.t_s without its property chain: per frame

    @property
    def rx_frames(self) -> int:
        """Frames the drivers received (every channel's counter)."""
        return sum(ch.c.rx_frames for ch in self._channels)

    async def __aenter__(self) -> LockstepRig:
        await self.buses.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.buses.stop()
        self.sim.close()

    def _pump(self) -> None:
        """Hand every frame the simulator sent to the drivers, now; they must all arrive
        (the virtual bus does not lose frames: a shortfall is a broken rig)."""
        for ch in self._channels:
            ch.poll()
        expected, got = self.sim.counters["frames_tx"], self.rx_frames
        if got < expected:
            raise RuntimeError(
                f"lockstep: {expected - got} frames from the simulator never arrived"
            )

    async def _exchange(self, coro: Any) -> Any:
        """Run a drivers' exchange (``joints.cycle``/``enable``) with the simulator
        answering in between. The coroutine is driven here, not as a task: it sends its
        frames and yields the future of its replies; the simulator responds, the replies
        are handled (:meth:`_pump`), and the coroutine goes on at once. A future still
        pending (a joint did not answer) is awaited: its reply deadline resolves it."""
        fut = None
        try:
            while True:
                fut = coro.send(None)
                if fut is None:  # a bare yield (asyncio.sleep(0))
                    continue
                if not fut.done():
                    self.sim.respond()
                    self._pump()
                if not fut.done():
                    await asyncio.wait([fut])
        except StopIteration as stop:
            return stop.value
        finally:
            coro.close()

    async def enable(self) -> Any:
        return await self._exchange(self.joints.enable(timeout=LOCKSTEP_REPLY_TIMEOUT_S))

    async def start(self, ctl: TrotController) -> tuple[RobotState, np.ndarray, np.ndarray]:
        """Enable every joint and take one measuring tick with zero stiffness: returns the
        state, the measured joint angles (the stand-up starts there) and the controller's
        stand pose. Raises RuntimeError if a joint does not answer the enable."""
        en = await self.enable()
        if not en.ok:
            raise RuntimeError(f"enable failed: joints {en.missing} did not answer")
        stand = ctl.step(None, 0.0)[0]
        res = await self.tick(_targets_array(stand) * [1, 1, 0, 1, 0])
        state = self.robot_state(res)
        return state, state.q_rad.copy(), stand.q_rad

    async def tick(self, targets: np.ndarray) -> Any:
        """One control period: commands out, replies in, plant advanced, sensors in."""
        result = await self._exchange(self.joints.cycle(targets, timeout=LOCKSTEP_REPLY_TIMEOUT_S))
        self.sim.advance(self.period_s)
        self._pump()
        return result

    def robot_state(self, result: Any) -> RobotState:
        q = np.zeros(12)
        qd = np.zeros(12)
        tau = np.zeros(12)
        for i, s in enumerate(self.joints.last_states):
            if s is not None:
                q[i], qd[i], tau[i] = s.position_rad, s.velocity_radps, s.torque_nm
        snap = self.reader.snapshot(self.now())
        att = snap.attitude.sample
        rr, pr = snap.roll_rate.sample, snap.pitch_rate.sample
        return RobotState(
            q.reshape(4, 3),
            qd.reshape(4, 3),
            tau.reshape(4, 3),
            roll_rad=att.roll_rad if att else 0.0,
            pitch_rad=att.pitch_rad if att else 0.0,
            yaw_rad=att.yaw_rad if att else 0.0,
            roll_rate_radps=rr.rate_radps if rr else 0.0,
            pitch_rate_radps=pr.rate_radps if pr else 0.0,
            attitude_valid=not snap.stale,
        )


def _targets_array(targets: Any) -> np.ndarray:
    q, qd, kp, kd, tau = targets.flat()
    return np.stack([q, qd, kp, kd, tau], axis=1)


# Called once per control tick after the replies and sensors of that tick are in:
# observer(t_s, state, plan, targets, rig, truth): truth is the plant's after the tick, without
# the sole forces (Plant.truth(forces=False), the metrics' own). Recording hooks here.
TickObserver = Callable[[float, RobotState, Any, Any, "LockstepRig", Any], None]


async def run_walk(
    cfg: Config,
    *,
    walk_s: float | None,
    name: str,
    progress: bool = False,
    observer: TickObserver | None = None,
) -> dict[str, Any]:
    """Enable, stand up, (walk for walk_s and stop,) hold; returns the JSON result."""
    t_wall = time.perf_counter()
    ctl = TrotController(cfg, feedback=make_feedback(cfg))
    metrics = Metrics(cfg.robot.total_mass_kg, cfg.robot.body_height_m, cfg.gait.speed_mps)
    faults: list[str] = []
    async with LockstepRig(cfg) as rig:
        state, q0, stand_q = await rig.start(ctl)
        t_up = rig.now()
        stand_up_s = cfg.control.stand_up_s
        t_walk = t_up + stand_up_s + 1.0
        stop_at = None if walk_s is None else t_walk + walk_s
        end = (t_walk + STAND_HOLD_S) if walk_s is None else None
        started = stopped = False
        rest_at = math.inf
        next_print = 0.0
        while True:
            t = rig.now()
            if t < t_up + stand_up_s:
                targets, plan, f = ctl.step(state, t)
                q, qd = posture_blend(q0, stand_q, stand_up_s, t - t_up)
                targets = dataclasses.replace(targets, q_rad=q, qd_radps=qd)
            else:
                if walk_s is not None and not started and t >= t_walk:
                    ctl.start_walk(t)
                    started = True
                if stop_at is not None and not stopped and t >= stop_at:
                    rest_at = ctl.request_stop(t)
                    stopped = True
                targets, plan, f = ctl.step(state, t)
            faults.extend(f)
            res = await rig.tick(_targets_array(targets))
            state = rig.robot_state(res)
            truth = rig.sim.truth(forces=False)
            metrics.update(truth, plan, rig.period_s, t)
            if observer is not None:
                observer(t, state, plan, targets, rig, truth)
            if progress and time.perf_counter() >= next_print:
                next_print = time.perf_counter() + 0.5
                print(
                    f"\r{name}: sim t = {t:6.2f} s  mode {plan.mode:9s}",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
            if metrics.fell:
                break
            if end is not None and t >= end:
                break
            if stopped and t >= rest_at + 0.5:
                break
        sim_t = rig.now()
        counters = rig.joints.diagnostics()
    if progress:
        print(file=sys.stderr)
    out = {
        "scenario": name,
        "feedback": cfg.control.feedback,
        "sway": cfg.gait.sway,
        "speed_mps_commanded": cfg.gait.speed_mps,
        "sim_time_s": sim_t,
        "wall_time_s": time.perf_counter() - t_wall,
    }
    out.update(metrics.result())
    out["realtime_factor"] = sim_t / out["wall_time_s"]
    out["ik_faults"] = len(faults)
    out["missing_replies"] = sum(
        int(v.get("missing", 0)) for v in counters.get("joints", {}).values()
    )
    return out


# observer_for(label, cfg, run name) -> the observer of that run (or None): label "" for a
# single-run scenario, the body trajectory for each run of energy.
ObserverFor = Callable[[str, Config, str], "TickObserver | None"]


def recording_labels(name: str) -> list[str] | None:
    """The run labels of scenario ``name`` as :func:`run_scenario` hands them to
    ``observer_for`` ("" for one run); None for a scenario that cannot be recorded."""
    if name == "energy":
        return list(ENERGY_SWAYS)
    return None if name == "push" else [""]


def scenario_runs(
    cfg: Config, name: str, duration_s: float | None = None
) -> list[tuple[str, Config, float | None, str]]:
    """``(label, cfg, walk_s, run name)`` of each :func:`run_walk` run of scenario
    ``name`` (stand, flat-trot, energy); [] for the others."""
    walk = FLAT_TROT_S if duration_s is None else duration_s
    if name == "stand":
        return [("", cfg, None, name)]
    if name == "flat-trot":
        return [("", cfg, walk, name)]
    if name == "energy":
        return [
            (sway, dataclasses.replace(cfg, gait=dataclasses.replace(cfg.gait, sway=sway)), walk,
             f"energy/{sway}")
            for sway in ENERGY_SWAYS
        ]  # fmt: skip
    return []


def run_scenario(
    cfg: Config,
    name: str,
    duration_s: float | None = None,
    progress: bool = False,
    observer_for: ObserverFor | None = None,
) -> dict[str, Any]:
    runs = scenario_runs(cfg, name, duration_s)
    if runs:
        results = [
            asyncio.run(
                run_walk(
                    c,
                    walk_s=walk_s,
                    name=run_name,
                    progress=progress,
                    observer=None if observer_for is None else observer_for(label, c, run_name),
                )
            )
            for label, c, walk_s, run_name in runs
        ]
        if name == "energy":
            return {"scenario": "energy", "feedback": cfg.control.feedback, "runs": results}
        return results[0]
    if name in ("generalized-trot", "step", "push"):
        from titan_daemon.lockstep.paper_scenarios import SCENARIO_RUNNERS

        if name != "push":
            return SCENARIO_RUNNERS[name](cfg, duration_s, progress, observer_for)
        if observer_for is not None:
            raise ValueError("scenario 'push' cannot be recorded (--mcap): it is many runs")
        return SCENARIO_RUNNERS[name](cfg, duration_s, progress=progress)
    raise ValueError(f"unknown scenario {name!r}; one of {', '.join(SCENARIOS)}")


def _summary(r: dict[str, Any]) -> str:
    if "runs" in r:
        return "\n".join(_summary(x) for x in r["runs"])
    keys = (
        "sim_time_s",
        "wall_time_s",
        "distance_m",
        "mean_speed_mps",
        "phi1_rms_deg",
        "phi1_max_deg",
        "zmp_to_diagonal_rms_m",
        "swing_contacts",
        "fell",
        "energy_j",
        "specific_resistance",
        "realtime_factor",
    )
    lines = [f"{r['scenario']} (sway {r.get('sway')}, feedback {r['feedback']})"]
    for k in keys:
        v = r.get(k)
        lines.append(f"  {k:24s} {v:.4g}" if isinstance(v, float) else f"  {k:24s} {v}")
    return "\n".join(lines)


def _cmd(args: argparse.Namespace) -> int:
    from titan_daemon.config.args import config_from_args

    cfg = config_from_args(args)
    if args.feedback is not None:
        cfg = dataclasses.replace(
            cfg, control=dataclasses.replace(cfg.control, feedback=args.feedback)
        )
    if args.duration is not None and args.duration <= 0:
        print("titan-daemon scenario: --duration must be > 0", file=sys.stderr)
        return 2
    progress = not args.json and sys.stderr.isatty()
    if args.mcap is not None:
        from titan_daemon.lockstep.record import record_scenario
        from titan_daemon.recording.writer import RecorderError

        try:  # a bad path or an unrecordable scenario fails before the run
            result = record_scenario(cfg, args.name, args.mcap, args.duration, progress)
        except (RecorderError, ValueError) as e:
            print(f"titan-daemon scenario: --mcap: {e}", file=sys.stderr)
            return 2
    else:
        result = run_scenario(cfg, args.name, args.duration, progress=progress)
    if args.json:
        print(json.dumps(result))
    else:
        print(_summary(result))
    return 0


def register(sub: Any) -> None:
    from titan_daemon.config.args import add_config_args

    p = sub.add_parser(
        "scenario",
        help="closed-loop run against the simulator in lockstep sim time",
        description="Run a scenario through the whole CAN path against the MuJoCo plant in "
        "lockstep sim time and print its figures. Scenarios: stand (enable, stand up, hold "
        "5 s), flat-trot (walk on flat ground, default 20 s, then stop), energy (flat-trot "
        "with each body trajectory: the analogue of the paper's Table II), generalized-trot "
        "(duty factor 0.65, cycle 3 s: Fig. 20, 21), step (an unknown leaning step under "
        "the right feet, cycle 10 s, 0.02 m/s: Fig. 23, 24), push (two-leg support released "
        "from a tilt about the diagonal, every feedback method: Fig. 15-19; --duration is "
        "the observation time there).",
    )
    p.add_argument("name", choices=SCENARIOS)
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="walking time in sim seconds (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--feedback",
        choices=("none", "a", "b", "c", "d", "bc"),
        default=None,
        help="attitude feedback (default: control.feedback)",
    )
    p.add_argument(
        "--mcap",
        default=None,
        metavar="FILE",
        help="record the run for Foxglove (the daemon's topics, log time = sim time); "
        "energy writes one file per run, FILE's stem + '-<sway>.mcap'",
    )
    add_config_args(p)
    p.set_defaults(func=_cmd)
