"""Fixtures for the onboard tests: the paper's link as a document, and telemetry helpers."""

from __future__ import annotations

import asyncio
import contextlib
import copy
import json
import socket
from collections.abc import AsyncIterator, Callable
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


@pytest.fixture
def ground_config() -> Callable[[int], Any]:
    """A function: the Zenoh config of a test ground, a peer listening on tcp/127.0.0.1:PORT
    (``with zenoh.open(ground_config(port)) as ground``)."""
    from onboard.zenoh_io import session_config
    from protocols.wire.zenoh_config import ZenohSettings

    def config(port: int) -> Any:
        return session_config(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))

    return config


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

    def place(
        self, link: Link, q_m: tuple[float, float, float], vel_ned_mps: tuple[float, float, float]
    ) -> None:
        """Put the autopilot's position at ``q_m`` in ``link``'s frame, moving at
        ``vel_ned_mps`` (what :meth:`pump` sends as GLOBAL_POSITION_INT)."""
        from protocols.document.frames import link_to_geodetic

        lat, lon, alt = link_to_geodetic([q_m], link)
        self.position = (float(lat[0]), float(lon[0]), float(alt[0]), vel_ned_mps)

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


@contextlib.asynccontextmanager
async def _fly_beside(
    fake: FakeAutopilot,
    cfg: Any,
    *,
    period_s: Callable[[], float] = lambda: 0.05,
    position: Callable[[], bool] = lambda: True,
) -> AsyncIterator[Any]:
    """``skylane onboard`` (``onboard.startup.start``, then ``Runner.run``) beside ``fake``,
    which is pumped every ``period_s()`` s (sending a position while ``position()``); yields
    the running runner, and stops it (and the pump) on exit."""
    from onboard.startup import start
    from protocols.wire.endpoints import parse_endpoint

    fake.connect_to(parse_endpoint(cfg.mavlink).port)
    stop = asyncio.Event()

    async def pump() -> None:
        while not stop.is_set():
            fake.pump(position=position())
            await asyncio.sleep(period_s())

    async with contextlib.AsyncExitStack() as stack:
        pumping = asyncio.create_task(pump())
        runner = await start(cfg, stack)
        running = asyncio.create_task(runner.run(stop))
        try:
            yield runner
        finally:
            stop.set()
            await running
            await pumping


@pytest.fixture
def fly_beside() -> Callable[..., contextlib.AbstractAsyncContextManager[Any]]:
    """``async with fly_beside(fake, cfg) as runner``: the executor flying beside a
    :class:`FakeAutopilot` (:func:`_fly_beside`)."""
    return _fly_beside


def _arduplane_sitl(doc: dict[str, Any], key: bytes | None = None, *, flying: bool = True) -> Any:
    """A SITL config of one ArduPlane in ``doc``'s link at q = (50, 10, 0) m, flying east at
    13 m/s (or on the ground below it), its home 100 m below the link origin; ``key``: its
    MAVLink signing key."""
    import numpy as np

    from protocols.document.frames import link_to_geodetic
    from sitl.config import SitlConfig, VehicleSpec
    from sitl.firmware.autopilot import AutopilotConfig
    from sitl.firmware.flavours import FLAVOURS
    from sitl.mavlink_io import Geodesy

    link = parse_link(doc)
    home = Geodesy(link.origin.lat_deg, link.origin.lon_deg, link.origin.alt_m - 100.0)
    lat, lon, alt = link_to_geodetic(np.array([[50.0, 10.0, 0.0]]), link)
    e, n, u = home.to_enu(lat[0], lon[0], alt[0])
    spec = VehicleSpec(
        flavour=FLAVOURS["arduplane"],
        sysid=1,
        pos_enu_m=(float(e), float(n), float(u) if flying else 0.0),
        vel_enu_mps=(13.0, 0.0, 0.0) if flying else (0.0, 0.0, 0.0),
        heading_deg=90.0,
        on_ground=not flying,
    )
    return SitlConfig(
        home=home,
        vehicles=(spec,),
        autopilot=AutopilotConfig(prearm_delay_s=0.0),
        mavlink_key=key,
    )


@pytest.fixture
def arduplane_sitl() -> Callable[..., Any]:
    """``arduplane_sitl(doc, key=None, flying=True)``: :func:`_arduplane_sitl`."""
    return _arduplane_sitl
