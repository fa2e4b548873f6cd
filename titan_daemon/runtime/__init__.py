"""Pure per-tick supervision, shared by the daemon and the lockstep scenarios: the state
machine, ControlCore (safety checks, stand-up / walk / sit sequencing, targets), the
telemetry payloads and the stream schemas. No I/O, no clock reads."""
