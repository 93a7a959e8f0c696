"""Lockstep closed loop for the onboard tests: N SITL vehicles, each with its own executor.

No sockets: the SITL core (``sitl.core.Sitl``) hands its datagrams to the executor's
``MavlinkLink.feed`` and the executor's frames go to ``Sitl.receive``; both run on the SITL's
simulated clock, so these closed-loop flights are deterministic and fast. The same runner code
(``onboard.runner.Runner.tick``) as in production makes every decision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from onboard.config import RunnerConfig
from onboard.runner import Runner
from onboard.types import ProtocolOffer
from protocols import parse_link
from protocols.document.frames import geodetic_to_link, link_to_geodetic, ned_to_link_vectors
from protocols.document.link import Link
from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.sensors import SensorConfig
from skylane.lockstep import MEMORY_ENDPOINT, LockstepHarness

T0 = 1_765_600_000.0
BELOW_M = 100.0  # SITL home (its ground) this far below the link origin
STEP_S = 0.05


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
                    flavour=fl,
                    sysid=k + 1,
                    pos_enu_m=(float(e), float(n), float(u)),
                    vel_enu_mps=(ve, vn, 0.0),
                    heading_deg=heading,
                    on_ground=False,
                    adsb=adsb,
                    obstacles=obstacles,
                    params=dict(params or {}),
                )
            )
        cfg = SitlConfig(
            home=home,
            vehicles=tuple(specs),
            autopilot=AutopilotConfig(prearm_delay_s=0.0),
            start_unix_s=T0,
        )
        self.harness = LockstepHarness(lambda sink: Sitl(cfg, sink=sink), T0)
        self.sitl = self.harness.sitl
        for k in range(len(specs)):
            self.harness.attach(k)
        self.harness.meet_all(STEP_S)
        self.runners: list[Runner] = []
        for k in range(len(specs)):
            rc = RunnerConfig(
                mavlink=MEMORY_ENDPOINT,
                vehicle=f"v{k + 1}",
                network=first.network,
                route=route,
                zenoh=False,
            )
            runner = self.harness.runner(k, rc)
            runner.pending_offers = [ProtocolOffer(self.now(), "test", d) for d in link_docs]
            self.runners.append(runner)

    def now(self) -> float:
        return self.harness.now()

    def mute(self, index: int, muted: bool = True) -> None:
        """Stop (or resume) delivering vehicle ``index``'s telemetry to its executor."""
        if muted:
            self.harness.muted.add(index)
        else:
            self.harness.muted.discard(index)

    def run(self, seconds: float, record: bool = True) -> list[dict[str, Any]]:
        rows = []
        for _ in range(round(seconds / STEP_S)):
            self.sitl.advance(STEP_S)
            self.harness.exchange()
            for r in self.runners:
                r.tick()
            self.harness.exchange()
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
