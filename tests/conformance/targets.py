"""Start one autopilot, real or emulated, with a conformance client attached.

``real`` targets are the binaries of ../shared/firmware, started through tests/real's kits
(:mod:`tests.real.px4_kit`, :mod:`tests.real.ardupilot_kit`); ``emulated`` targets are the
built-in SITL (:class:`sitl.serve_io.BackgroundSitl`) with the same home. Each is a context
manager yielding a connected :class:`tests.conformance.client_io.Client`; leaving it stops
everything it started (process groups killed, sockets closed).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from tests.conformance.client_io import Client
from tests.conformance.transcript import Transcript
from tests.real import ardupilot_kit, px4_kit

HOME = (40.4237, -86.9212, 200.0)  # lat, lon deg, alt m AMSL (heading 0)
# simulated speed: PX4 SIH at speed factor 10 realises ~9.6x using half a core (firmware
# README); ArduPilot runs exactly at its speed-up up to ~20x. Lower them on a loaded host.
PX4_SPEED = float(os.environ.get("SKYLANE_PX4_SPEED", "10"))
#: the full suite measures rates: at 10x a loaded host cost the real PX4 25 % of its
#: streams (SYSTEM_TIME 0.33 Hz of 1, measured), at 5x less
SUITE_PX4_SPEED = float(os.environ.get("SKYLANE_CONFORMANCE_PX4_SPEED", "5"))
ARDUPILOT_SPEED = float(os.environ.get("SKYLANE_CONFORMANCE_AP_SPEED", "10"))
EMULATED_SPEED = 10.0  # the default test's; the suite runs each emulation at its real's speed
#: the real PX4 boots in ~4 s of wall time, ArduPilot in ~1 s; a loaded host is slower
CONNECT_TIMEOUT_S = 90.0
PX4_MODELS = {"px4-multicopter": "sihsim_quadx", "px4-fixedwing": "sihsim_airplane"}
AP_VEHICLES = {"arducopter": "copter", "arduplane": "plane"}
#: set by record_boot.py: every client reports each change of state to it
ON_CHANGE: Callable[[float, str], None] | None = None


def _client(transcript: Transcript, flavour: str, port: int = 0) -> Client:
    c = Client(transcript, flavour, port)
    c.on_change = ON_CHANGE
    return c


def suite_speed(flavour: str) -> float:
    """The speed-up of ``flavour`` in the suite, real and emulated alike (a client streaming
    setpoints at a wall-clock rate then sees the same gaps in autopilot time)."""
    return SUITE_PX4_SPEED if flavour in PX4_MODELS else ARDUPILOT_SPEED


@contextlib.contextmanager
def emulated(
    flavour: str, transcript: Transcript, params: dict[str, float] | None = None
) -> Iterator[Client]:
    """The built-in SITL emulating ``flavour``, its first frame received."""
    with _client(transcript, flavour) as client:
        config = SitlConfig(
            Geodesy(*HOME),
            (VehicleSpec(FLAVOURS[flavour], 1, params=dict(params or {})),),
            autopilot=AutopilotConfig(),
        )
        url = f"udpout://127.0.0.1:{client.port}"
        with BackgroundSitl(config, url, suite_speed(flavour)):
            client.connect(CONNECT_TIMEOUT_S)
            yield client


@contextlib.contextmanager
def real(
    flavour: str,
    transcript: Transcript,
    firmware: Path,
    workdir: Path,
    params: dict[str, float] | None = None,
) -> Iterator[Client]:
    """The real firmware that ``flavour`` emulates, started in ``workdir``."""
    if flavour in PX4_MODELS:
        # PX4's API link sends to the fixed port 14540 + instance: bind it before start
        with px4_kit.port_lock(), _client(transcript, flavour, px4_kit.API_PORT_BASE) as client:
            proc = px4_kit.start_px4(
                firmware, workdir, 0, PX4_MODELS[flavour], HOME,
                speed_factor=SUITE_PX4_SPEED, params=params,
            )  # fmt: skip
            try:
                client.connect(CONNECT_TIMEOUT_S)
                yield client
            finally:
                px4_kit.kill_group(proc.proc)
        return
    with _client(transcript, flavour) as client:
        ap = ardupilot_kit.ArduPilot(
            firmware, AP_VEHICLES[flavour], workdir, 0, (*HOME, 0.0),
            speedup=ARDUPILOT_SPEED, serial0_port=client.port,
        )  # fmt: skip
        try:
            ap.start()
            if params:
                client.connect(CONNECT_TIMEOUT_S)
                for name, value in params.items():
                    client.param_set(f"setup {name}", name, value)
                transcript.params.clear()
            client.connect(CONNECT_TIMEOUT_S)
            yield client
        finally:
            ap.stop()


@contextlib.contextmanager
def target(
    kind: str,
    flavour: str,
    transcript: Transcript,
    firmware: Path | None,
    workdir: Path,
    params: dict[str, float] | None = None,
) -> Iterator[Client]:
    """``kind`` "real" or "emulated"."""
    if kind == "emulated":
        with emulated(flavour, transcript, params) as c:
            yield c
    else:
        assert firmware is not None
        with real(flavour, transcript, firmware, workdir, params) as c:
            yield c


@contextlib.contextmanager
def sending_to(
    kind: str, flavour: str, port: int, firmware: Path | None, workdir: Path
) -> Iterator[str]:
    """An autopilot sending to 127.0.0.1:``port`` (a client such as MAVSDK or MAVProxy binds
    it); yields the client's URL. The real PX4 sends to its fixed API port only (14540):
    ``port`` is ignored there and the URL names 14540."""
    if kind == "emulated":
        config = SitlConfig(Geodesy(*HOME), (VehicleSpec(FLAVOURS[flavour], 1),))
        with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", suite_speed(flavour)):
            yield f"udpin://127.0.0.1:{port}"
        return
    assert firmware is not None
    if flavour in PX4_MODELS:
        with px4_kit.port_lock():
            proc = px4_kit.start_px4(firmware, workdir, 0, PX4_MODELS[flavour], HOME,
                                     speed_factor=SUITE_PX4_SPEED)  # fmt: skip
            try:
                yield f"udpin://127.0.0.1:{px4_kit.API_PORT_BASE}"
            finally:
                px4_kit.kill_group(proc.proc)
        return
    ap = ardupilot_kit.ArduPilot(firmware, AP_VEHICLES[flavour], workdir, 0, (*HOME, 0.0),
                                 speedup=ARDUPILOT_SPEED, serial0_port=port)  # fmt: skip
    try:
        ap.start()
        yield f"udpin://127.0.0.1:{port}"
    finally:
        ap.stop()
