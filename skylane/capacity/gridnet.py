"""A generated grid network: parallel corridors of straight links joined by gentle switch links.

``rows`` corridors run east, ``spacing_m`` apart (north of each other); each is a chain of
``cols`` straight links of ``segment_m`` between grid nodes, every link reaching
``overlap_m`` past both its nodes so that consecutive links share a stretch of their sets A
(the junction A1 ∩ A2 of the paper). At every inner node a switch link leaves corridor r and
reaches corridor r + 1 one node later, at ``atan(spacing / segment)`` (8.5 deg by default:
|v_hat1 - v_hat2| = 1.5 m/s, so the junction transition needs no ramp). All links fly the
paper's Table 1 protocol at ``speed_mps``. The document goes through protocols.parse_network
(every link, every next reference and every junction validated).

Link ids: ``R{r}C{c}`` (corridor r, segment c) and ``X{r}C{c}`` (switch from R{r}C{c-1}'s
end to R{r+1}C{c+1}).
"""

from __future__ import annotations

import math
from typing import Any

import pymap3d

from protocols import parse_network
from protocols.document.link import Network

ORIGIN = (40.4237, -86.9212, 200.0)


def _link_doc(
    name: str,
    link_id: str,
    east_m: float,
    north_m: float,
    yaw_deg: float,
    length_m: float,
    speed_mps: float,
    nxt: list[str],
    network: str,
) -> dict[str, Any]:
    lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, 0.0, *ORIGIN)
    return {
        "schema": "skylane.link/1",
        "network": network,
        "link": link_id,
        "version": 1,
        "valid_from_unix_s": 0,
        "valid_until_unix_s": 4102444800,
        "origin": {"lat_deg": float(lat), "lon_deg": float(lon), "alt_m": float(alt)},
        "axes": {"yaw_deg": yaw_deg},
        "walls": {"A": [[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], "b_m": [40, 40, 40, 40]},
        "entrance": {"A": [[-1, 0, 0]], "b_m": [0]},
        "exit": {"A": [[1, 0, 0]], "b_m": [round(length_m, 3)]},
        "v_hat_mps": [speed_mps, 0, 0],
        "v_max_mps": speed_mps + 15.0,
        "v_min_mps": max(speed_mps - 5.0, 1.0),
        "d_min_m": 1.5,
        "d_hat_m": 10,
        "d_b_min_m": 0,
        "d_hat_b_m": 20,
        "K_per_s": 0.1,
        "eps": 0.9,
        "entry_period_s": 10,
        "entries_per_period": 16,
        "next": nxt,
    }


def grid_document(
    rows: int = 4,
    cols: int = 10,
    *,
    segment_m: float = 1000.0,
    spacing_m: float = 150.0,
    overlap_m: float = 60.0,
    speed_mps: float = 10.0,
    name: str = "grid",
) -> dict[str, Any]:
    """The network document (``skylane.network/1``) of the grid; see the module docstring."""
    if rows < 2 or cols < 3:
        raise ValueError("need rows >= 2 and cols >= 3")
    links = []
    theta = math.atan2(spacing_m, segment_m)
    diag = math.hypot(segment_m, spacing_m)
    for r in range(rows):
        for c in range(cols):
            nxt = [f"R{r}C{c + 1}"] if c + 1 < cols else []
            if r + 1 < rows and 1 <= c + 1 <= cols - 2:
                nxt.append(f"X{r}C{c + 1}")
            links.append(
                _link_doc(
                    name,
                    f"R{r}C{c}",
                    c * segment_m - overlap_m,
                    r * spacing_m,
                    90.0,
                    segment_m + 2 * overlap_m,
                    speed_mps,
                    nxt,
                    name,
                )
            )
    for r in range(rows - 1):
        for c in range(1, cols - 1):
            e0 = c * segment_m - overlap_m * math.cos(theta)
            n0 = r * spacing_m - overlap_m * math.sin(theta)
            links.append(
                _link_doc(
                    name,
                    f"X{r}C{c}",
                    e0,
                    n0,
                    90.0 - math.degrees(theta),
                    diag + 2 * overlap_m,
                    speed_mps,
                    [f"R{r + 1}C{c + 1}"],
                    name,
                )
            )
    return {"schema": "skylane.network/1", "network": name, "links": links}


def grid_network(rows: int = 4, cols: int = 10, **kw: Any) -> Network:
    """:func:`grid_document` parsed and validated by protocols.parse_network."""
    return parse_network(grid_document(rows, cols, **kw), source=f"grid {rows}x{cols}")


def link_count(rows: int, cols: int) -> int:
    """Links of a rows x cols grid: straight segments plus switches."""
    return rows * cols + (rows - 1) * (cols - 2)


__all__ = ["grid_document", "grid_network", "link_count"]
