"""The one conftest of the suite. Helpers are modules of the package ``tests.support``
(imported as ``tests.support.<name>``); the SocketCAN fixtures are its plugin
:mod:`tests.support.vcan`.

Layout: ``unit/`` (pure functions, no sockets, no processes), ``integration/`` (drivers,
simulator, service and tools over python-can's virtual bus, Zenoh on loopback and child
processes), ``closed_loop/`` (lockstep scenarios), ``vcan/`` (real SocketCAN links, marker
``vcan``, run by scripts/test-vcan), ``bench/`` (scripts, not collected).
"""

pytest_plugins = ["tests.support.vcan"]
