"""Lockstep closed loop for the onboard tests: N SITL vehicles, each with its own executor.

No sockets: the SITL core (``sitl.server.Sitl``) hands its datagrams to the executor's
``MavlinkLink.feed`` and the executor's frames go to ``Sitl.receive``; both run on the SITL's
simulated clock, so these closed-loop flights are deterministic and fast. The same runner code
(``onboard.runner.Runner.tick``) as in production makes every decision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from onboard.autopilot.adapters import stream_requests
from onboard.autopilot.mavlink_io import MavlinkLink, parse_endpoint
from onboard.runner import Runner, RunnerConfig, build_runner, envelope_param_names
from onboard.types import ProtocolOffer
from protocols import parse_link
from protocols.document.frames import geodetic_to_link, link_to_geodetic, ned_to_link_vectors
from protocols.document.link import Link
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.sensors import SensorConfig
from sitl.server import Sitl, SitlConfig, VehicleSpec

T0 = 1_765_600_000.0
BELOW_M = 100.0  # SITL home (its ground) this far below the link origin
STEP_S = 0.05


class _Pipe:
    """Stands in for the executor's UDP transport: frames queue up for the SITL."""

    def __init__(self) -> None:
        self.out: list[bytes] = []

    def sendto(self, data: bytes, addr: Any = None) -> None:
        self.out.append(bytes(data))

    def close(self) -> None:
        pass


class Lockstep:
    """N SITL vehicles, each with its own executor (Runner), stepped together."""

    def __init__(
        self,
        link_docs: Sequence[dict[str, Any]],
        flavour: str,
        starts: Sequence[tuple[tuple[float, float, float], float]],
        route: tuple[str, ...],
        *,
        sensing: str = "none",
        params: Mapping[str, float] | None = None,
    ) -> None:
        self.links = {d["link"]: parse_link(d) for d in link_docs}
        first = self.links[route[0]]
        o = first.origin
        home = Geodesy(o.lat_deg, o.lon_deg, o.alt_m - BELOW_M)
        fl = FLAVOURS[flavour]
        on = SensorConfig(rate_hz=5.0, range_m=500.0)
        off = SensorConfig(enabled=False)
        adsb = on if sensing == "adsb" else off
        obstacles = on if sensing == "obstacles" else off
        specs = []
        for k, (q, speed) in enumerate(starts):
            lat, lon, alt = link_to_geodetic(np.array([q], dtype=float), first)
            e, n, u = home.to_enu(lat[0], lon[0], alt[0])
            heading = first.yaw_deg
            ve, vn = (
                speed * math.sin(math.radians(heading)),
                speed * math.cos(math.radians(heading)),
            )
            specs.append(
                VehicleSpec(
                    fl,
                    k + 1,
                    (float(e), float(n), float(u)),
                    (ve, vn, 0.0),
                    heading_deg=heading,
                    on_ground=False,
                    adsb=adsb,
                    obstacles=obstacles,
                    params=dict(params or {}),
                )
            )
        cfg = SitlConfig(
            home, tuple(specs), autopilot=AutopilotConfig(prearm_delay_s=0.0), start_unix_s=T0
        )
        self.inbox: list[list[bytes]] = [[] for _ in specs]
        self.sitl = Sitl(cfg, sink=lambda i, data: self.inbox[i].append(data))
        self.pipes = [_Pipe() for _ in specs]
        self.deliver_telemetry = [True] * len(specs)
        clock = self.now
        configs, mavs = [], []
        for k, pipe in enumerate(self.pipes):
            rc = RunnerConfig(
                mavlink="udpin://127.0.0.1:1",
                vehicle=f"v{k + 1}",
                network=first.network,
                route=route,
                zenoh=False,
            )
            mav = MavlinkLink(parse_endpoint(rc.mavlink), clock=clock)
            mav._transport = pipe  # type: ignore[assignment]
            mav.peer = ("sitl", k)
            configs.append(rc)
            mavs.append(mav)
        self._meet(mavs)
        self.runners: list[Runner] = []
        for rc, mav in zip(configs, mavs, strict=True):
            runner = build_runner(rc, mav, None, clock=clock)
            runner.pending_offers = [ProtocolOffer(clock(), "test", d) for d in link_docs]
            self.runners.append(runner)

    def now(self) -> float:
        return T0 + self.sitl.time_s

    def _exchange(self) -> None:
        for k, pipe in enumerate(self.pipes):
            out, pipe.out = pipe.out, []
            for data in out:
                self.sitl.receive(k, data)
        for k, inbox in enumerate(self.inbox):
            frames, self.inbox[k] = inbox, []
            if self.deliver_telemetry[k]:
                for data in frames:
                    self.runners[k].mav.feed(data, datagram=True)

    def _meet(self, mavs: list[MavlinkLink]) -> None:
        """What ``start`` does, for every vehicle at once on simulated time: HEARTBEAT,
        stream requests, the envelope parameters."""

        def exchange() -> None:
            for k in range(len(mavs)):
                for data in self.pipes[k].out:
                    self.sitl.receive(k, data)
                self.pipes[k].out = []
            self.sitl.advance(STEP_S)
            for k, mav in enumerate(mavs):
                frames, self.inbox[k] = self.inbox[k], []
                for data in frames:
                    mav.feed(data, datagram=True)

        for _ in range(100):
            for mav in mavs:
                mav.send_heartbeat()
            exchange()
            if all(m.store.status is not None for m in mavs):
                break
        for mav in mavs:
            assert mav.store.status is not None and mav.store.status.kind is not None
            for req in stream_requests():
                mav.send_command(req)
            for name in envelope_param_names(mav.store.status.kind):
                mav.request_param(name)
        for _ in range(4):
            exchange()

    def run(self, seconds: float, record: bool = True) -> list[dict[str, Any]]:
        rows = []
        for _ in range(round(seconds / STEP_S)):
            self.sitl.advance(STEP_S)
            self._exchange()
            for r in self.runners:
                r.tick()
            self._exchange()
            if record:
                rows.append(self.snapshot())
        return rows

    def snapshot(self) -> dict[str, Any]:
        sw = self.sitl.swarm
        return {
            "t": self.sitl.time_s,
            "pos_enu": np.array(sw.pos_enu_m),
            "vel_enu": np.array(sw.vel_enu_mps),
            "phase": [r.state.phase for r in self.runners],
            "link": [r.state.link_id for r in self.runners],
        }

    def in_link(self, rows: list[dict[str, Any]], link: Link) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (T, N, 3) in ``link``'s frame (via geodesy, as onboard)."""
        geo = self.sitl.geo
        qs, ps = [], []
        for row in rows:
            lat, lon, alt = geo.to_geodetic(*row["pos_enu"].T)
            qs.append(geodetic_to_link(lat, lon, alt, link))
            v = row["vel_enu"]
            ps.append(ned_to_link_vectors(np.column_stack([v[:, 1], v[:, 0], -v[:, 2]]), link))
        return np.array(qs), np.array(ps)
