"""Virtual CAN bus, MuJoCo plant and emulated joint/sensor nodes standing in for TITAN-VIII.

* :class:`sim_bus.robot.SimRobot`: the robot at the CAN wire, in lockstep
  (``advance(dt)``) or real time (``run_realtime``), with fault injection.
* :class:`sim_bus.plant.Plant`: the MuJoCo model (``models/titan8.xml``), terrain,
  disturbances and the true state (:class:`sim_bus.plant.PlantTruth`).
* :mod:`sim_bus.nodes`: the emulated MIT joint controllers and sensors.
* :mod:`sim_bus.faults`: what can go wrong on the wire.
* ``titan-sim`` (:mod:`sim_bus.cli`): the simulator as its own process, and ``bench``.

Import the submodules; this package module stays light (no MuJoCo import).
"""


class StopRequest:
    """A stop flag for signal handlers (``signal.signal(SIGTERM, stop.set)``), polled with
    :meth:`is_set` like a :class:`threading.Event`.

    Why not an Event: ``Event.set`` takes a lock, and a second signal arriving while the
    first handler holds it runs the handler again in the same thread, which then waits for
    that lock forever. It happens: a child with ``PR_SET_PDEATHSIG`` (the ``run --sim``
    simulator) gets the signal once for every thread of its dying parent, and was found
    deadlocked that way after the daemon was SIGKILLed. Setting an attribute takes none.
    """

    __slots__ = ("_set",)

    def __init__(self) -> None:
        self._set = False

    def set(self, *_signal_args: object) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set
