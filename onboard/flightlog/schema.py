"""The flight-log format ``skylane.flightlog/1``: its name, its record kinds and their fields.

One JSON object per line. Every record has ``kind`` and ``t`` (the executor's clock, Unix
seconds); the first record of every file is a ``header`` that also carries ``schema``. The
fields of each kind are documented in docs/flight-logs.md; :data:`REQUIRED` is what a reader
may rely on (a writer may add fields; a reader ignores the ones it does not know).
"""

from __future__ import annotations

SCHEMA = "skylane.flightlog/1"
SCHEMA_PREFIX = "skylane.flightlog/"

#: kind -> the fields every record of that kind has (besides ``kind`` and ``t``)
REQUIRED: dict[str, tuple[str, ...]] = {
    "header": ("schema", "flight", "part", "vehicle", "network"),
    "autopilot": ("autopilot", "endpoint"),
    "protocol": ("link", "version", "source", "key_id", "v_hat_mps"),
    "protocol_refused": ("source", "key_id", "reason"),
    "route": ("route",),
    "phase": ("from", "to", "link", "reason"),
    "failsafe": ("failsafe", "reason", "action", "link", "by"),
    "alert": ("alert", "reason", "link"),
    "neighbours": ("count", "ids"),
    "sample": ("phase", "link", "vel_ned_mps", "q_m", "p_mps", "u_ned_mps2", "setpoint"),
    "command": ("name", "command"),
    "ack": ("name", "command", "result", "accepted"),
    "commands": ("period_s", "sent", "acks"),
    "stop": ("reason", "phase"),
}

#: the phases in which the link's protocol is flown (speed and course errors against v_hat)
PROTOCOL_PHASES = ("FOLLOWING", "TRANSITION")
