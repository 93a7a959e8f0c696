"""The web map's frame: one JSON document of everything that moves, built from the ground.

Pure: the monitor's :class:`~ground.monitor.Snapshot`, every vehicle's last state and the
upcoming admission slots in; a ``skylane.web.frame/1`` dict out. The server pushes one frame
at a bounded rate (never one message per vehicle state), the demo records them for
``skylane replay``. Aircraft are rows of :data:`AIRCRAFT_COLUMNS` (columns, not one object
per aircraft: a thousand of them parse and draw in a few milliseconds); positions are local
east-north-up metres about the scene's origin (:mod:`ground.web.scene`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from protocols.document.link import Origin
from protocols.wire.state import VehicleState

from ..alerts import Alert
from ..monitor import Snapshot
from .scene import geodetic_to_local

FRAME_SCHEMA = "skylane.web.frame/1"
AIRCRAFT_COLUMNS = (
    "id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "state", "mode", "link",
    "speed_mps", "nn_m", "age_s", "stale", "authorised", "inside",
)  # fmt: skip
#: alerts a frame carries (newest first); the page keeps its own longer list
FRAME_ALERTS = 20


def _num(x: float, digits: int = 2) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


def alert_row(a: Alert) -> dict[str, Any]:
    return {
        "kind": a.kind,
        "vehicle": a.vehicle,
        "link": a.link,
        "t_unix_s": round(a.t_unix_s, 3),
        "reason": a.reason,
        "other": a.other,
    }


def build_frame(
    snapshot: Snapshot,
    states: Mapping[str, VehicleState],
    origin: Origin,
    *,
    c_star: Mapping[str, float],
    entries: Mapping[str, Sequence[tuple[float, tuple[str, ...]]]] | None = None,
    key_id: str | None = None,
    seq: int = 0,
) -> dict[str, Any]:
    """One frame (``skylane.web.frame/1``) of the ground's picture at ``snapshot.t_unix_s``.

    Parameters
    ----------
    snapshot : Snapshot
        The monitor's view (links, vehicles with executor state, age and staleness, alerts).
    states : mapping vehicle -> VehicleState
        Each vehicle's last state (position, velocity, mode).
    origin : Origin
        The scene's origin (local metres are about it).
    c_star : mapping link id -> c*
    entries : mapping link id -> [(slot time, vehicles)], optional
        Granted entries not yet past (:meth:`ground.station.GroundStation.upcoming_entries`).
    key_id : str, optional
        The key that signs the protocols.
    seq : int
        The frame's number.
    """
    now = snapshot.t_unix_s
    views = [v for v in snapshot.vehicles if v.vehicle in states]
    rows: list[list[Any]] = []
    waiting: dict[str, int] = {}
    if views:
        st = [states[v.vehicle] for v in views]
        pos = geodetic_to_local(
            np.array([s.lat_deg for s in st]),
            np.array([s.lon_deg for s in st]),
            np.array([s.alt_m for s in st]),
            origin,
        )
        vel_ned = np.array([s.vel_ned_mps for s in st], dtype=np.float64).reshape(-1, 3)
        nn = np.full(len(views), math.inf)
        if len(views) >= 2:
            dist, _ = cKDTree(pos).query(pos, k=2)
            nn = dist[:, 1]
        for k, (v, s) in enumerate(zip(views, st, strict=True)):
            rows.append(
                [
                    v.vehicle,
                    round(float(pos[k, 0]), 2),
                    round(float(pos[k, 1]), 2),
                    round(float(pos[k, 2]), 2),
                    round(float(vel_ned[k, 1]), 2),  # east
                    round(float(vel_ned[k, 0]), 2),  # north
                    round(float(-vel_ned[k, 2]), 2),  # up
                    v.executor_state,
                    s.mode,
                    v.link or v.claimed_link,
                    round(v.speed_mps, 2),
                    _num(float(nn[k])),
                    round(v.age_s, 2),
                    v.stale,
                    v.authorised,
                    bool(v.link),  # inside the link the monitor judges it in
                ]
            )
            if v.executor_state == "WAITING" and v.claimed_link and not v.stale:
                waiting[v.claimed_link] = waiting.get(v.claimed_link, 0) + 1
    links = []
    for m in snapshot.links:
        upcoming = list((entries or {}).get(m.link, ()))
        links.append(
            {
                "id": m.link,
                "version": m.version,
                "key_id": key_id,
                "count": len(m.vehicles),
                "h": _num(m.hamiltonian, 4),
                "c_star": _num(c_star.get(m.link, math.nan), 4),
                "min_separation_m": _num(m.min_separation_m),
                "queue": sum(len(v) for _, v in upcoming) + waiting.get(m.link, 0),
                "waiting": waiting.get(m.link, 0),
                "next_slot_unix_s": round(upcoming[0][0], 2) if upcoming else None,
                "next_slot_vehicles": list(upcoming[0][1]) if upcoming else [],
            }
        )
    return {
        "schema": FRAME_SCHEMA,
        "seq": seq,
        "t_unix_s": round(now, 3),
        "aircraft_columns": list(AIRCRAFT_COLUMNS),
        "aircraft": rows,
        "links": links,
        "alerts": [alert_row(a) for a in reversed(snapshot.recent_alerts[-FRAME_ALERTS:])],
    }
