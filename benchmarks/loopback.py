"""A free TCP port on 127.0.0.1 for the benchmarks' Zenoh endpoints (one copy for all of them).

The port is free when asked and bound by the benchmark's first session a moment later; a
benchmark is run alone, so the race the tests avoid with port 0 does not matter here.
"""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that no socket holds now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
