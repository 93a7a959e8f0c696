"""The SITL in real time over UDP: the lockstep core served with a speed-up, and in a thread.

:func:`serve` runs a :class:`sitl.core.Sitl` in real time x ``speedup`` over one UDP socket
per vehicle (:mod:`sitl.udp_io`) inside one asyncio TaskGroup. :func:`udp_attached` (socket
set-up and tear-down) and :class:`Pacer` (real-time stepping) are the parts a loop of its
own (the demo's, held back to its slowest process) can reuse. :class:`BackgroundSitl` runs
:func:`serve` in a thread with its own event loop (tests, notebooks, scripts).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

from protocols.wire.endpoints import Endpoint, parse_endpoint
from sitl.clock import RealtimeClock
from sitl.config import SitlConfig
from sitl.core import Sitl
from sitl.udp_io import UdpLink, fault_report, open_links

log = logging.getLogger(__name__)

MAX_TICKS_PER_WAKE = 50  # behind by more: simulated time slips instead of bursting


@dataclass
class ServeStats:
    """What a real-time run did: simulated and wall seconds, ticks, fault counters."""

    sim_s: float = 0.0
    wall_s: float = 0.0
    ticks: int = 0
    faults: dict[str, dict[str, float]] | None = None  # sitl.udp_io.fault_report at the end

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.nan


@contextlib.asynccontextmanager
async def udp_attached(
    sitl: Sitl, endpoint: Endpoint, speedup: float, stats: ServeStats
) -> AsyncIterator[list[UdpLink]]:
    """Open one socket per vehicle of ``sitl`` on ``endpoint`` and make them its sink.

    Raises ``protocols.wire.endpoints.EndpointError`` on an endpoint it cannot use. On the
    way out it records the fault counters in ``stats.faults`` and closes the sockets and the
    tlogs. Injected delays are in simulated time at ``speedup`` (see :mod:`sitl.udp_io`).
    """
    links = await open_links(
        endpoint, sitl.n, sitl.receive, faults=sitl.config.faults, time_scale=speedup
    )
    sitl.sink = lambda i, data: links[i].send(data)
    try:
        yield links
    finally:
        stats.faults = fault_report(links)
        for link in links:
            link.close()
        sitl.close()


async def serve(
    sitl: Sitl,
    endpoint: Endpoint,
    speedup: float,
    stop: asyncio.Event,
    on_ready: Callable[[list[str]], None] | None = None,
) -> ServeStats:
    """Run ``sitl`` in real time x ``speedup`` over UDP until ``stop`` is set.

    Opens one socket per vehicle (raises ``protocols.wire.endpoints.EndpointError`` on an
    endpoint it cannot use), calls ``on_ready`` with one line per vehicle, and closes
    everything (and the tlogs) on the way out.
    """
    stats = ServeStats()
    async with udp_attached(sitl, endpoint, speedup, stats) as links:
        if on_ready is not None:
            names = [
                f"vehicle {link.sysid} ({ap.flavour.name})"
                for link, ap in zip(sitl.links, sitl.autopilots, strict=True)
            ]
            on_ready([f"{names[i]}: {links[i].describe()}" for i in range(sitl.n)])
        async with asyncio.TaskGroup() as tg:
            tg.create_task(_realtime_loop(sitl, speedup, stop, stats))
    if stats.faults is not None:
        log.info("fault injection (%s): %s", sitl.config.faults, stats.faults)
    return stats


class Pacer:
    """Real time x ``speedup`` for a :class:`Sitl`: the simulated time due now, the wait after.

    Behind by more than ``MAX_TICKS_PER_WAKE`` ticks (a slow machine, a paused process),
    simulated time slips instead of bursting to catch up.
    """

    def __init__(self, sitl: Sitl, speedup: float) -> None:
        self.sitl = sitl
        self.speedup = speedup
        self.clock = RealtimeClock(speedup, start_s=sitl.time_s)

    def target_s(self) -> float:
        """The simulated time (s) the core should have reached now."""
        tick = self.sitl.config.tick_s
        target = self.clock.now_s()
        if target - self.sitl.time_s > MAX_TICKS_PER_WAKE * tick:
            self.clock = RealtimeClock(self.speedup, start_s=self.sitl.time_s)
            target = self.sitl.time_s + tick
        return target

    async def wait_next_tick(self, stop: asyncio.Event) -> None:
        """Sleep until the next tick is due in wall time (or ``stop`` is set); yield at least."""
        delay = self.clock.wall_delay_s(self.sitl.time_s + self.sitl.config.tick_s)
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=delay)
        else:
            await asyncio.sleep(0)


async def _realtime_loop(
    sitl: Sitl, speedup: float, stop: asyncio.Event, stats: ServeStats
) -> None:
    pacer = Pacer(sitl, speedup)
    wall0, sim0 = time.monotonic(), sitl.time_s
    while not stop.is_set():
        for _ in range(min(sitl.stepper.due(pacer.target_s()), MAX_TICKS_PER_WAKE)):
            sitl.tick()
            stats.ticks += 1
        await pacer.wait_next_tick(stop)
    stats.sim_s = sitl.time_s - sim0
    stats.wall_s = time.monotonic() - wall0


class BackgroundSitl:
    """Runs :func:`serve` in a thread with its own event loop (tests, notebooks, scripts).

    A context manager: ``with BackgroundSitl(config, "udpout://127.0.0.1:PORT", 10) as s:``
    starts the server and waits until its sockets are open (``s.lines`` holds the endpoint
    lines); leaving the block stops it, joins the thread and closes sockets and tlogs.
    The Sitl belongs to the server thread: talk to it over MAVLink only.
    """

    def __init__(
        self,
        config: SitlConfig,
        mavlink_url: str,
        speedup: float = 1.0,
        tlog_dir: Path | None = None,
    ) -> None:
        self.sitl = Sitl(config, tlog_dir=tlog_dir)
        self.endpoint = parse_endpoint(mavlink_url, vehicles=self.sitl.n, allow_serial=False)
        self.speedup = speedup
        self.lines: list[str] = []
        self.stats: ServeStats | None = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="sitl-server", daemon=True)

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()

            def ready(lines: list[str]) -> None:
                self.lines = lines
                self._ready.set()

            self.stats = await serve(self.sitl, self.endpoint, self.speedup, self._stop, ready)

        try:
            asyncio.run(main())
        except BaseException as exc:
            self.error = exc
        finally:
            self._ready.set()

    def __enter__(self) -> BackgroundSitl:
        self._thread.start()
        self._ready.wait(timeout=30.0)
        if self.error is not None:
            self._thread.join()
            raise self.error
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(stop.set)
        self._thread.join(timeout=30.0)
