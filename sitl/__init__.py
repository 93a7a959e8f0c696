"""Built-in kinematic SITL: vehicle models, autopilot emulation, sensors and a MAVLink server."""
