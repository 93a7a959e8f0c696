"""Helpers of the ground tests (a module, since tests/ has no packages)."""

from __future__ import annotations

import copy
import json
import socket
from pathlib import Path
from typing import Any

import numpy as np

from protocols import Link, parse_link
from protocols.document.frames import link_to_geodetic, link_to_ned_vectors
from protocols.wire.state import VehicleState

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def paper_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((EXAMPLES / "paper-link.json").read_text())
    return doc


def link_from(doc: dict[str, Any], **changes: Any) -> Link:
    d = copy.deepcopy(doc)
    d.update(changes)
    return parse_link(d, "test")


def state_of(
    link: Link,
    vehicle: str,
    q_m: Any,
    p_mps: Any,
    t_unix_s: float,
    seq: int,
    *,
    claim: str | None = None,
    executor_state: str = "FOLLOWING",
) -> VehicleState:
    """The state a vehicle at link-frame (q, p) publishes, through the real geodesy."""
    q = np.asarray(q_m, dtype=np.float64).reshape(1, 3)
    p = np.asarray(p_mps, dtype=np.float64).reshape(1, 3)
    lat, lon, alt = link_to_geodetic(q, link)
    vel = link_to_ned_vectors(p, link, lat_deg=lat, lon_deg=lon)[0]
    claimed = link.link_id if claim is None else claim
    return VehicleState(
        vehicle=vehicle,
        network=link.network,
        link=claimed,
        state=executor_state,
        mode="GUIDED",
        t_unix_s=t_unix_s,
        lat_deg=float(lat[0]),
        lon_deg=float(lon[0]),
        alt_m=float(alt[0]),
        vel_ned_mps=(float(vel[0]), float(vel[1]), float(vel[2])),
        q_link_m=tuple(float(x) for x in q[0]) if claimed else None,  # type: ignore[arg-type]
        p_link_mps=tuple(float(x) for x in p[0]) if claimed else None,  # type: ignore[arg-type]
        seq=seq,
    )


class FakeClock:
    def __init__(self, t: float = 1_800_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port
