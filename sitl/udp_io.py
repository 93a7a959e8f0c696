"""UDP endpoints of the SITL: one asyncio datagram socket per vehicle.

``udpout://HOST:PORT``: vehicle i (0-based) binds an ephemeral port and sends to HOST:PORT+i,
answering whoever writes to it on the same socket (PX4 SITL's convention: MAVSDK listening
on ``udpin://0.0.0.0:14540`` hears vehicle 1). ``udpin://HOST:PORT``: vehicle i binds
HOST:PORT+i and sends to the address that last sent it a datagram (nothing before that).

Fault injection (``skylane sitl --loss/--jitter-ms/...``, the demo's ``--loss``): with a
:class:`protocols.wire.faults.FaultConfig`, every datagram in either direction goes through a
seeded :class:`protocols.wire.faults.FaultModel` of its own (vehicle i's stream keys ``(i, 0)``
from the vehicle, ``(i, 1)`` to it), which drops, delays (``loop.call_later``), duplicates
and reorders it. Delays are in simulated time: ``time_scale`` simulated seconds pass per
wall second, so a 50 ms jitter is 50 simulated ms at any speed-up. A vehicle learns its
``udpin`` peer only from datagrams that get through.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
from collections.abc import Callable
from typing import Any

from protocols.wire.endpoints import Endpoint, EndpointError
from protocols.wire.faults import FaultConfig, FaultCounters, FaultModel, total

log = logging.getLogger(__name__)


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


#: datagrams taken in per readiness callback at most (the rest wait for the next one)
DRAIN_MAX = 256


class _Protocol(asyncio.DatagramProtocol):
    """One vehicle's socket. asyncio reads one datagram per loop iteration; a SITL loop
    busy ticking many vehicles then falls behind their executors' commands, so each
    datagram received also drains what else is queued, up to :data:`DRAIN_MAX` (as the
    executor's link does, onboard/autopilot/mavlink_io.py)."""

    def __init__(self, link: UdpLink, sock: socket.socket) -> None:
        self.link = link
        self.sock = sock

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._take(data, addr)
        for _ in range(DRAIN_MAX - 1):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.error_received(exc)
                return
            self._take(data, addr)

    def _take(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.link.fault_in is not None:
            self.link.through(self.link.fault_in, (data, addr), self.deliver)
        else:
            self.deliver((data, addr))

    def deliver(self, item: tuple[bytes, tuple[str, int]]) -> None:
        data, addr = item
        if self.link.transport is None:  # closed while the datagram was delayed
            return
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
        faults: FaultConfig | None = None,
        time_scale: float = 1.0,
    ) -> None:
        self.index = index
        self.mode = mode
        self.peer = peer
        self.on_data = on_data
        self.transport: asyncio.DatagramTransport | None = None
        self.local: tuple[str, int] | None = None
        self.fault_out: FaultModel[Any] | None = None
        self.fault_in: FaultModel[Any] | None = None
        if faults is not None and faults.active:
            self.fault_out = FaultModel(faults, (index, 0))
            self.fault_in = FaultModel(faults, (index, 1))
        self.time_scale = time_scale

    def send(self, data: bytes) -> None:
        if self.fault_out is not None:
            self.through(self.fault_out, data, self._sendto)
        else:
            self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        if self.transport is not None and self.peer is not None and not self.transport.is_closing():
            self.transport.sendto(data, self.peer)

    # ------------------------------------------------------------------ fault injection
    def _sim_now_s(self) -> float:
        return asyncio.get_running_loop().time() * self.time_scale

    def through(self, model: FaultModel[Any], item: Any, deliver: Callable[[Any], None]) -> None:
        """Pass ``item`` through ``model`` and deliver what comes out when it is due."""
        now = self._sim_now_s()
        self._schedule(model.admit(now, item), now, deliver)
        if model.holding:  # a reordered datagram waits for its successor, but not for ever
            asyncio.get_running_loop().call_later(
                model.config.hold_max_ms * 1e-3 / self.time_scale, self._release, model, deliver
            )

    def _release(self, model: FaultModel[Any], deliver: Callable[[Any], None]) -> None:
        now = self._sim_now_s()
        self._schedule(model.release(now), now, deliver)

    def _schedule(
        self, deliveries: list[tuple[float, Any]], now: float, deliver: Callable[[Any], None]
    ) -> None:
        loop = asyncio.get_running_loop()
        for at, item in deliveries:
            if at <= now:
                deliver(item)
            else:
                loop.call_later((at - now) / self.time_scale, deliver, item)

    def fault_counters(self) -> tuple[FaultCounters, FaultCounters] | None:
        """(from the vehicle, to the vehicle) counters, or None without fault injection."""
        if self.fault_out is None or self.fault_in is None:
            return None
        return self.fault_out.counters, self.fault_in.counters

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


def _factory(link: UdpLink, sock: socket.socket) -> Callable[[], _Protocol]:
    return lambda: _Protocol(link, sock)


def _bound(local: tuple[str, int]) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind(local)
    except OSError:
        sock.close()
        raise
    return sock


async def open_links(
    endpoint: Endpoint,
    n: int,
    on_data: Callable[[int, bytes], None],
    *,
    faults: FaultConfig | None = None,
    time_scale: float = 1.0,
) -> list[UdpLink]:
    """Open the n sockets of ``endpoint`` (all or none; raises EndpointError).

    ``faults`` (optional) injects faults in both directions of every socket, with delays in
    simulated time at ``time_scale`` simulated seconds per wall second (see the module
    docstring)."""
    loop = asyncio.get_running_loop()
    address = resolve(endpoint.host)
    loopback = ipaddress.IPv4Address(address).is_loopback
    links: list[UdpLink] = []
    try:
        for i in range(n):
            port = endpoint.port_of(i)
            if endpoint.mode == "udpout":
                link = UdpLink(
                    index=i,
                    mode="udpout",
                    peer=(address, port),
                    on_data=on_data,
                    faults=faults,
                    time_scale=time_scale,
                )
                local = ("127.0.0.1" if loopback else "0.0.0.0", 0)
            else:
                link = UdpLink(
                    index=i,
                    mode="udpin",
                    peer=None,
                    on_data=on_data,
                    faults=faults,
                    time_scale=time_scale,
                )
                local = (address, port)
            try:
                sock = _bound(local)
                transport, _ = await loop.create_datagram_endpoint(_factory(link, sock), sock=sock)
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


def fault_report(links: list[UdpLink]) -> dict[str, dict[str, float]] | None:
    """Fault counters over all links: ``from_vehicles`` (telemetry), ``to_vehicles``
    (commands); None without fault injection."""
    pairs = [c for c in (link.fault_counters() for link in links) if c is not None]
    if not pairs:
        return None
    return {
        "from_vehicles": total([out for out, _ in pairs]).to_document(),
        "to_vehicles": total([inn for _, inn in pairs]).to_document(),
    }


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
