"""The asyncio shell of ``titan-daemon run``: tasks, loop timing, the simulator child
process, sd_notify."""
