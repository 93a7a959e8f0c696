"""MAVLink endpoint URLs (MAVSDK's form), parsed by one function with one set of rules.

``udpin://HOST:PORT`` listens (``udpin://:PORT`` and ``udpin://0.0.0.0:PORT`` on every
interface), ``udpout://HOST:PORT`` sends to HOST:PORT (a host is required),
``serial:///dev/DEVICE[:BAUD]`` opens a serial port (57600 baud unless given). IPv6 hosts go
in brackets. Used by ``skylane onboard --mavlink`` (one autopilot) and ``skylane sitl
--mavlink`` (N vehicles on PORT .. PORT+N-1). Pure: parsing only, no socket.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from protocols.errors import UserError

DEFAULT_BAUD = 57600
FORMS = "udpin://HOST:PORT, udpout://HOST:PORT or serial:///dev/DEVICE:BAUD"
_UDP = re.compile(r"^(udpin|udpout)://(\[[^\]]*\]|[^:/\[\]]*):(\d+)$")
_SERIAL = re.compile(r"^serial://(/[^:]+)(?::(\d+))?$")


class EndpointError(UserError, ValueError):
    """An endpoint (MAVLink URL or Zenoh locator) that cannot be parsed or used."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed MAVLink endpoint.

    Attributes
    ----------
    kind : str
        ``"udpin"``, ``"udpout"`` or ``"serial"``.
    host, port : str, int
        UDP host (``0.0.0.0`` for a ``udpin`` on every interface) and port; unused for serial.
    device, baud : str, int
        Serial device path and baud rate; unused for UDP.
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def mode(self) -> str:
        """The UDP direction (``udpin`` or ``udpout``); the kind for serial."""
        return self.kind

    def port_of(self, index: int) -> int:
        """The port of vehicle ``index`` (0-based) when one URL serves several vehicles."""
        return self.port + index

    def url_of(self, index: int) -> str:
        """The URL of vehicle ``index`` of a multi-vehicle endpoint."""
        return f"{self.kind}://{self.host}:{self.port_of(index)}"

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def parse_endpoint(
    url: str, *, vehicles: int = 1, allow_serial: bool = True, option: str = "--mavlink"
) -> Endpoint:
    """Parse a MAVLink endpoint URL; ``vehicles`` ports from PORT on must all be valid.

    Parameters
    ----------
    url : str
        The URL as the user gave it.
    vehicles : int
        How many consecutive ports the endpoint serves (the SITL: one per vehicle).
    allow_serial : bool
        Whether ``serial://`` is accepted (the SITL serves UDP only).
    option : str
        The option name used in error messages.

    Raises
    ------
    EndpointError
        Naming the URL and what is wrong with it.
    """
    forms = FORMS if allow_serial else "udpin://HOST:PORT or udpout://HOST:PORT"
    m = _UDP.match(url)
    if m:
        kind, host = m.group(1), m.group(2).strip("[]")
        port = int(m.group(3))
        if kind == "udpin" and not host:
            host = "0.0.0.0"
        if kind == "udpout" and host in ("", "0.0.0.0", "::"):
            raise EndpointError(f"{option} {url!r}: udpout needs a host to send to")
        last = port + vehicles - 1
        if not 0 < port <= 65535 or last > 65535:
            span = f"port {port}" if vehicles == 1 else f"ports {port}..{last}"
            raise EndpointError(f"{option} {url!r}: {span} not in 1..65535")
        return Endpoint(kind, host=host, port=port)
    m = _SERIAL.match(url)
    if m and allow_serial:
        baud = int(m.group(2) or DEFAULT_BAUD)
        if baud <= 0:
            raise EndpointError(f"{option} {url!r}: baud rate must be positive")
        return Endpoint("serial", device=m.group(1), baud=baud)
    raise EndpointError(f"{option} {url!r} is not {forms}")
