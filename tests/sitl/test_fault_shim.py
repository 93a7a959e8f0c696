"""The SITL's fault shim (sitl.udp_io) over loopback UDP: what a client measures.

A BackgroundSitl with a seeded FaultConfig; a pymavlink client on 127.0.0.1 counts the
GLOBAL_POSITION_INT it receives (by time_boot_ms, 40 ms apart in simulated time) and the
COMMAND_ACKs of commands it sends. Every wait is a poll with a deadline.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
import itertools

from pymavlink import mavutil

from protocols.wire.faults import FaultConfig
from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

HOME = Geodesy(40.4144, -86.9290, 180.0)
SPEEDUP = 5.0
INTERVAL_S = 0.04  # a multiple of the SITL's 20 ms tick: positions exactly 40 ms apart
LOSS = 0.2
# positions recorded and commands sent: enough for the 5-sigma bounds below to tell 20 %
# loss from none (a lost command costs its 0.2 s timeout: 120 of them took 8.6 s)
POSITIONS = 500
COMMANDS = 60
pytestmark = pytest.mark.timeout(120)


def _bound(n: int, p: float, sigmas: float = 5.0) -> float:
    return sigmas * math.sqrt(n * p * (1 - p))


@pytest.fixture
def lossy() -> Iterator[tuple[Any, BackgroundSitl]]:
    port = free_udp_port_base(1)
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    faults = FaultConfig(loss=LOSS, jitter_ms=100.0, duplicate=0.05, reorder=0.05, seed=4)
    config = SitlConfig(
        HOME,
        (VehicleSpec(FLAVOURS["arduplane"], 1),),
        autopilot=AutopilotConfig(prearm_delay_s=0.0),
        faults=faults,
    )
    server = BackgroundSitl(config, f"udpout://127.0.0.1:{port}", SPEEDUP)
    with server:
        try:
            yield conn, server
        finally:
            conn.close()
    assert server.error is None  # the SITL served to the end


def _command_acked(conn: Any, command: int, *params: float, timeout_s: float = 1.0) -> bool:
    p = [*params] + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if m is not None and m.command == command:
            return True
    return False


def test_loss_duplicates_and_reordering_seen_by_a_client(
    lossy: tuple[Any, BackgroundSitl],
) -> None:
    conn, server = lossy
    assert conn.wait_heartbeat(timeout=20) is not None  # heartbeats get through (mostly)
    # the stream request itself may be lost: ask until it is acknowledged
    deadline = time.monotonic() + 20.0
    while not _command_acked(conn, 511, 33, INTERVAL_S * 1e6):
        assert time.monotonic() < deadline, "SET_MESSAGE_INTERVAL never acknowledged"
    # skip what was in flight at the old rate, then record arrival order
    first = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
    assert first is not None
    start_ms = first.time_boot_ms + 1000
    arrivals: list[int] = []
    deadline = time.monotonic() + 60.0
    while len(arrivals) < POSITIONS:
        assert time.monotonic() < deadline, f"only {len(arrivals)} positions within 60 s"
        m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1.0)
        if m is not None and m.time_boot_ms >= start_ms:
            arrivals.append(int(m.time_boot_ms))
    # the last ~0.3 s of simulated time may still be in flight (jitter, held packets)
    end_ms = max(arrivals) - 300
    kept = [t for t in arrivals if t <= end_ms]
    unique = set(kept)
    sent = round((end_ms - start_ms) / (INTERVAL_S * 1e3)) + 1
    # every datagram holds at most one position: a lost datagram is a lost position
    missing = sent - len(unique)
    assert abs(missing - LOSS * sent) <= _bound(sent, LOSS), (missing, sent)
    duplicates = len(kept) - len(unique)
    assert 0 < duplicates <= 0.05 * len(unique) + _bound(len(unique), 0.05)
    inversions = sum(1 for a, b in itertools.pairwise(arrivals) if b < a)
    assert inversions > 0  # reordered on the way

    # commands through the lossy uplink: an ACK needs both directions to deliver
    acked = sum(_command_acked(conn, 520, 1, timeout_s=0.2) for _ in range(COMMANDS))
    p_ok = (1 - LOSS) ** 2
    assert abs(acked - p_ok * COMMANDS) <= _bound(COMMANDS, p_ok)
    server.stop()
    assert server.error is None and server.stats is not None
    faults = server.stats.faults
    assert faults is not None
    down, up = faults["from_vehicles"], faults["to_vehicles"]
    assert down["admitted"] > POSITIONS and up["admitted"] >= COMMANDS
    for c in (down, up):
        assert abs(c["dropped"] - LOSS * c["admitted"]) <= _bound(int(c["admitted"]), LOSS)
        assert c["delay_max_ms"] <= 100.0 + 200.0  # jitter, plus a held packet's wait
