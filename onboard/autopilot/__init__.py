"""The executor's autopilot side: flight modes, typed MAVLink commands, per-autopilot adapters and
the MAVLink edge."""
