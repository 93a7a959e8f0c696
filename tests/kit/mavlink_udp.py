"""The receive loop every test-side MAVLink client shares: messages off a UDP socket."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink


def udp_messages(
    sock: socket.socket, stop: threading.Event
) -> Iterator[tuple[Any, tuple[str, int]]]:
    """Each MAVLink message arriving on ``sock`` with its sender's address, until ``stop``.

    ``sock`` needs a timeout so that ``stop`` is seen; a datagram that does not parse
    (garbage on a test socket) is skipped, as a ground station does.
    """
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(65536)
        except (TimeoutError, OSError):
            continue
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            continue
        for m in msgs:
            yield m, addr
