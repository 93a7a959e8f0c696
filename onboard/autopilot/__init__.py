"""The executor's autopilot side: flight modes, typed MAVLink commands, per-autopilot adapters,
the pure telemetry decoder and the MAVLink edge."""
