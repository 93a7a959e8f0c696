"""Built-in kinematic SITL: vehicle models, autopilot emulation, sensors and a MAVLink server.

:mod:`sitl.config` says what a run is made of, :mod:`sitl.core` is the lockstep core (no
sockets), :mod:`sitl.serve_io` serves it in real time over UDP (and in a thread); the other
``*_io`` modules are its edges (MAVLink frames, telemetry, UDP sockets, tlogs), ``models``,
``swarm``, ``sensors`` and ``clock`` the physics and time, and :mod:`sitl.firmware` the
emulation of each autopilot firmware.
"""
