"""Fixtures for the onboard tests: the paper's link as a document, and telemetry helpers."""

from __future__ import annotations

import copy
import json
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from protocols import parse_link
from protocols.document.link import Link

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def paper_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((ROOT / "examples" / "paper-link.json").read_text())
    return doc


@pytest.fixture
def make_doc(paper_doc: dict[str, Any]) -> Callable[..., dict[str, Any]]:
    """A copy of the paper's link document with top-level fields replaced."""

    def make(**changes: Any) -> dict[str, Any]:
        doc = copy.deepcopy(paper_doc)
        doc.update(changes)
        return doc

    return make


@pytest.fixture
def make_link(make_doc: Callable[..., dict[str, Any]]) -> Callable[..., Link]:
    def make(**changes: Any) -> Link:
        return parse_link(make_doc(**changes))

    return make


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A function returning a free TCP port on 127.0.0.1."""
    return _free_port


class FakeAutopilot:
    """A minimal MAVLink autopilot on a UDP socket (a test double until the SITL is used).

    It sends HEARTBEAT and GLOBAL_POSITION_INT (from ``position``) when :meth:`pump` runs,
    answers PARAM_REQUEST_READ from ``params`` and every command with ``ack_result``, applies
    DO_SET_MODE to its custom mode, and records every message it receives.
    """

    def __init__(self, *, sysid: int = 1, mav_type: int = 2, autopilot: int = 3,
                 custom_mode: int = 0, params: dict[str, float] | None = None) -> None:  # fmt: skip
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.mavlink = mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav_type, self.autopilot, self.custom_mode = mav_type, autopilot, custom_mode
        self.armed = True
        self.params = params or {}
        self.ack_result = 0
        self.peer: Any = None
        self.received: list[Any] = []
        self.position = (40.4237, -86.9212, 200.0, (0.0, 10.0, 0.0))

    def close(self) -> None:
        self.sock.close()

    def _send(self, msg: Any) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(msg.pack(self.mav)), self.peer)

    def connect_to(self, port: int) -> None:
        self.peer = ("127.0.0.1", port)

    def pump(self, *, position: bool = True) -> None:
        """Read everything pending, answer it, send a HEARTBEAT and a position."""
        m = self.mavlink
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            self.peer = addr
            for msg in self.parser.parse_buffer(data) or []:
                self.received.append(msg)
                self._answer(msg)
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        self._send(
            self.mav.heartbeat_encode(self.mav_type, self.autopilot, base, self.custom_mode, 4)
        )
        if position:
            lat, lon, alt, (vn, ve, vd) = self.position
            self._send(self.mav.global_position_int_encode(
                0, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), 0,
                round(vn * 100), round(ve * 100), round(vd * 100), 65535,
            ))  # fmt: skip

    def _answer(self, msg: Any) -> None:
        name = msg.get_type()
        if name == "PARAM_REQUEST_READ":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if pid in self.params:
                self._send(
                    self.mav.param_value_encode(
                        pid.encode(), self.params[pid], 9, len(self.params), 0
                    )
                )
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command == 176 and self.ack_result == 0:
                self.custom_mode = int(msg.param2) if self.autopilot == 3 else (
                    (int(msg.param2) << 16) | (int(msg.param3) << 24))  # fmt: skip
            self._send(self.mav.command_ack_encode(msg.command, self.ack_result))

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]


@pytest.fixture
def fake_autopilot() -> type[FakeAutopilot]:
    return FakeAutopilot
