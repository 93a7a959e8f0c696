"""A MAVLink UDP relay between an autopilot and one client process, counting what it carries.

Both sides send to the relay (``udpout://127.0.0.1:PORT``): :class:`Relay` binds two
sockets on port 0, so no port is picked and then bound by someone else. Frames from the
autopilot side go to whoever last sent to the client side and back; the relay parses both
directions and counts each message type, and the COMMAND_ACKs by (command, result), so that
a test or a benchmark can wait on "the autopilot accepted N guided commands" without
reading the processes' logs. ``with Relay() as r`` starts its thread and stops it.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections import Counter
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

#: ArduPlane's GUIDED commands (skylane's ArduPlane adapter sends these as COMMAND_INT)
GUIDED_CHANGES = frozenset(
    {
        mavlink.MAV_CMD_GUIDED_CHANGE_SPEED,
        mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
        mavlink.MAV_CMD_GUIDED_CHANGE_HEADING,
    }
)


class Relay:
    """``autopilot_port``: where the autopilot sends; ``client_port``: where the client
    sends. ``from_autopilot`` / ``from_client`` count message types; ``acks`` counts
    (command, result) of the autopilot's COMMAND_ACKs; ``first_s`` is when the client's
    first datagram arrived (monotonic)."""

    def __init__(self) -> None:
        self._ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self._ap, self._cl):
            s.bind(("127.0.0.1", 0))
        self.autopilot_port = int(self._ap.getsockname()[1])
        self.client_port = int(self._cl.getsockname()[1])
        self.from_autopilot: Counter[str] = Counter()
        self.from_client: Counter[str] = Counter()
        self.acks: Counter[tuple[int, int]] = Counter()
        self.first_s: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)

    def __enter__(self) -> Relay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._ap.close()
        self._cl.close()

    def accepted(self, commands: frozenset[int] = GUIDED_CHANGES) -> int:
        """COMMAND_ACKs with MAV_RESULT_ACCEPTED of ``commands`` relayed so far."""
        with self._lock:
            return sum(n for (c, r), n in self.acks.items() if c in commands and r == 0)

    def count(self, side: str, msg_type: str) -> int:
        """How many ``msg_type`` came from ``side`` ("autopilot" or "client")."""
        with self._lock:
            counts = self.from_autopilot if side == "autopilot" else self.from_client
            return counts[msg_type]

    def _run(self) -> None:
        ap_addr: tuple[str, int] | None = None
        cl_addr: tuple[str, int] | None = None
        parsers = {id(self._ap): mavlink.MAVLink(None), id(self._cl): mavlink.MAVLink(None)}
        for p in parsers.values():
            p.robust_parsing = True
        while not self._stop.is_set():
            ready, _, _ = select.select([self._ap, self._cl], [], [], 0.1)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except OSError:
                    continue
                if sock is self._ap:
                    ap_addr, out, dest = addr, self._cl, cl_addr
                else:
                    cl_addr, out, dest = addr, self._ap, ap_addr
                    if self.first_s is None:
                        self.first_s = time.monotonic()
                if dest is not None:
                    with contextlib.suppress(OSError):  # the other side is gone: count on
                        out.sendto(data, dest)
                self._tally(sock is self._ap, parsers[id(sock)], data)

    def _tally(self, from_autopilot: bool, parser: Any, data: bytes) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # a frame pymavlink cannot decode: relayed, not counted
            return
        with self._lock:
            counts = self.from_autopilot if from_autopilot else self.from_client
            for m in msgs:
                counts[m.get_type()] += 1
                if from_autopilot and m.get_type() == "COMMAND_ACK":
                    self.acks[(int(m.command), int(m.result))] += 1
