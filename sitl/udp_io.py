"""UDP endpoints of the SITL: one asyncio datagram socket per vehicle.

``udpout://HOST:PORT``: vehicle i (0-based) binds an ephemeral port and sends to HOST:PORT+i,
answering whoever writes to it on the same socket (PX4 SITL's convention: MAVSDK listening
on ``udpin://0.0.0.0:14540`` hears vehicle 1). ``udpin://HOST:PORT``: vehicle i binds
HOST:PORT+i and sends to the address that last sent it a datagram (nothing before that).
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
from collections.abc import Callable

from sitl.server import Endpoint, SitlError

log = logging.getLogger(__name__)


class EndpointError(SitlError):
    """An endpoint that cannot be used (unresolvable host, port in use, ...)."""


def resolve(host: str) -> str:
    """The IPv4 address of ``host`` (raises EndpointError)."""
    try:
        ipaddress.IPv4Address(host)
        return host
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise EndpointError(f"--mavlink host {host!r} cannot be resolved: {exc}") from None
    return str(infos[0][4][0])


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link.peer = addr if self.link.mode == "udpin" else self.link.peer
        try:
            self.link.on_data(self.link.index, data)
        except Exception:  # a bug in handling one datagram must not stop the socket
            log.exception("vehicle %d: datagram handling failed", self.link.index + 1)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet: expected with udpout
        log.debug("vehicle %d: %s", self.link.index + 1, exc)


class UdpLink:
    """One vehicle's socket."""

    def __init__(
        self,
        index: int,
        mode: str,
        peer: tuple[str, int] | None,
        on_data: Callable[[int, bytes], None],
    ) -> None:
        self.index = index
        self.mode = mode
        self.peer = peer
        self.on_data = on_data
        self.transport: asyncio.DatagramTransport | None = None
        self.local: tuple[str, int] | None = None

    def send(self, data: bytes) -> None:
        if self.transport is not None and self.peer is not None and not self.transport.is_closing():
            self.transport.sendto(data, self.peer)

    def describe(self) -> str:
        if self.mode == "udpout":
            assert self.peer is not None and self.local is not None
            return f"udpout to {self.peer[0]}:{self.peer[1]} (from {self.local[0]}:{self.local[1]})"
        assert self.local is not None
        return f"udpin on {self.local[0]}:{self.local[1]}"

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None


def _factory(link: UdpLink) -> Callable[[], _Protocol]:
    return lambda: _Protocol(link)


async def open_links(
    endpoint: Endpoint, n: int, on_data: Callable[[int, bytes], None]
) -> list[UdpLink]:
    """Open the n sockets of ``endpoint`` (all or none; raises EndpointError)."""
    loop = asyncio.get_running_loop()
    address = resolve(endpoint.host)
    loopback = ipaddress.IPv4Address(address).is_loopback
    links: list[UdpLink] = []
    try:
        for i in range(n):
            port = endpoint.port_of(i)
            if endpoint.mode == "udpout":
                link = UdpLink(i, "udpout", (address, port), on_data)
                local = ("127.0.0.1" if loopback else "0.0.0.0", 0)
            else:
                link = UdpLink(i, "udpin", None, on_data)
                local = (address, port)
            try:
                transport, _ = await loop.create_datagram_endpoint(
                    _factory(link), local_addr=local, family=socket.AF_INET
                )
            except OSError as exc:
                raise EndpointError(
                    f"--mavlink {endpoint.url_of(i)}: cannot open: {exc.strerror or exc}"
                ) from None
            link.transport = transport
            sockname = transport.get_extra_info("sockname")
            link.local = (str(sockname[0]), int(sockname[1]))
            links.append(link)
    except BaseException:
        for link in links:
            link.close()
        raise
    return links


def free_udp_port_base(n: int, host: str = "127.0.0.1", attempts: int = 50) -> int:
    """A port P such that UDP ports P..P+n-1 on ``host`` are free right now (for tests).

    Another process may take one before it is used; callers open their sockets at once.
    """
    for _ in range(attempts):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind((host, 0))
            base = int(probe.getsockname()[1])
        if base + n > 65535:
            continue
        held = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind((host, base + k))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise EndpointError(f"no {n} consecutive free UDP ports on {host}")
