"""Flight logs: what one executor run received and decided, as JSON Lines (docs/flight-logs.md).

``schema`` names the format and its record kinds, ``recorder`` turns each executor step into
records (pure: no clock, no file), ``writer_io`` writes them (rotated, flushed at least once
a second) and the executor's own tlog of its autopilot link, ``reader`` reads the files back
and ``summary`` condenses a flight for ``skylane log``.
"""
