"""Zenoh: configs and exposure checks, the telemetry publisher and command server, the
``monitor`` and ``cmd`` clients."""
