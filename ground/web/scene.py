"""The web map's scene: what does not move, drawn once (the network's geometry, in metres).

Pure (numpy, scipy). The plan view is in *local metres*: east, north and up about
the network origin (the first link's origin), a rigid image of ECEF like every link frame,
so the map from a link frame to it is an exact rotation plus offset (``enu_from_link``,
``origin_enu_m``). Per link the scene holds

* ``tube`` / ``set_a``: the footprints (convex hull of the polytope's vertices, projected
  onto east-north) of the closed tube and of the set 𝒜 (walls moved in by d_hat_b);
* ``entrance`` / ``exit``: the footprint of each face (the polytope's vertices on it);
* ``side`` (x, z) and ``section`` (y, z): the tube and 𝒜 in the link's own frame, the side
  view projected on x-z, the cross-section cut at mid-length;
* the protocol's numbers the page shows (d_min, v bounds, c*, version, signing key).

Junctions (𝒜1 ∩ 𝒜2 of each ``next`` pair) are footprints too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from protocols import Link, Network
from protocols.document.frames import geodetic_to_ecef, link_to_geodetic
from protocols.document.geometry import junction_halfspaces, set_A_halfspaces, tube_halfspaces
from protocols.document.link import FloatArray, Origin

SCENE_SCHEMA = "skylane.web.scene/1"
#: polytopes are cut to a box this big (m) so that an open-ended one still has vertices
BOX_M = 50_000.0
_ON_FACE_M = 1e-6


def network_origin(network: Network) -> Origin:
    """The origin of the plan view: the first link's origin."""
    return next(iter(network.links.values())).origin


def _enu_from_ecef(origin: Origin) -> tuple[FloatArray, FloatArray]:
    """(R, x0) with ``enu = R @ (ecef - x0)`` at ``origin`` (an exact rotation)."""
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sl, cl, sp, cp = math.sin(lon), math.cos(lon), math.sin(lat), math.cos(lat)
    rot = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
    x0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m).reshape(3)
    return rot, x0


def geodetic_to_local(lat_deg: Any, lon_deg: Any, alt_m: Any, origin: Origin) -> FloatArray:
    """Geodetic positions to local east-north-up metres about ``origin``, shape (N, 3)."""
    rot, x0 = _enu_from_ecef(origin)
    ecef = np.asarray(geodetic_to_ecef(lat_deg, lon_deg, alt_m), dtype=np.float64).reshape(-1, 3)
    local: FloatArray = (ecef - x0) @ rot.T
    return local


def link_to_local(link: Link, origin: Origin) -> tuple[FloatArray, FloatArray]:
    """(R, t) with ``local = R @ q_link + t`` (exact: both frames are rigid images of ECEF)."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    lat, lon, alt = link_to_geodetic(pts, link)
    local = geodetic_to_local(lat, lon, alt, origin)
    t = local[0]
    rot = (local[1:] - t).T
    u, _, vt = np.linalg.svd(rot)  # the nearest rotation (geodesy rounds at ~1e-9)
    rot_exact: FloatArray = u @ vt
    return rot_exact, t


def _interior_point(A: FloatArray, b: FloatArray) -> FloatArray | None:
    """The Chebyshev centre of ``{q : A q <= b}``, or None when it has no interior."""
    dim = A.shape[1]
    c = np.zeros(dim + 1)
    c[-1] = -1.0
    res = linprog(
        c,
        A_ub=np.column_stack([A, np.linalg.norm(A, axis=1)]),
        b_ub=b,
        bounds=[(None, None)] * dim + [(0.0, BOX_M)],
        method="highs",
    )
    if res.status != 0 or res.x[-1] <= 1e-9:
        return None
    point: FloatArray = res.x[:dim]
    return point


def polytope_vertices(A: Any, b: Any) -> FloatArray:
    """Vertices of ``{q : A q <= b}`` cut to the box |q_i| <= BOX_M; (0, dim) when empty."""
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    dim = A.shape[1]
    box = np.vstack([np.eye(dim), -np.eye(dim)])
    A = np.vstack([A, box])
    b = np.concatenate([b, np.full(2 * dim, BOX_M)])
    inner = _interior_point(A, b)
    if inner is None:
        return np.zeros((0, dim))
    try:
        hs = HalfspaceIntersection(np.column_stack([A, -b]), inner)
    except QhullError:
        return np.zeros((0, dim))
    pts: FloatArray = np.unique(np.round(hs.intersections, 6), axis=0)
    return pts


def hull_2d(points: FloatArray) -> list[list[float]]:
    """The convex hull of 2-D points, counter-clockwise, rounded to cm; [] if degenerate."""
    if len(points) < 3:
        return [[round(float(x), 2), round(float(y), 2)] for x, y in points]
    try:
        hull = ConvexHull(points)
    except QhullError:  # collinear: a segment (a face seen edge-on)
        order = np.lexsort((points[:, 1], points[:, 0]))
        ends = points[[order[0], order[-1]]]
        return [[round(float(x), 2), round(float(y), 2)] for x, y in ends]
    return [[round(float(x), 2), round(float(y), 2)] for x, y in points[hull.vertices]]


def _footprint(q_link: FloatArray, rot: FloatArray, t: FloatArray) -> list[list[float]]:
    if not len(q_link):
        return []
    local = q_link @ rot.T + t
    return hull_2d(local[:, :2])


def _on_faces(vertices: FloatArray, faces_A: FloatArray, faces_b: FloatArray) -> FloatArray:
    if not len(vertices):
        return vertices
    slack = faces_b[None, :] - vertices @ faces_A.T
    on: FloatArray = vertices[np.any(np.abs(slack) <= _ON_FACE_M * 1e3, axis=1)]
    return on


def _section(A: FloatArray, b: FloatArray, x_m: float) -> list[list[float]]:
    """The (y, z) polygon of ``{q : A q <= b}`` at ``q_x = x_m``."""
    verts = polytope_vertices(A[:, 1:], b - A[:, 0] * x_m)
    return hull_2d(verts)


def link_scene(link: Link, origin: Origin, *, c_star: float, key_id: str | None) -> dict[str, Any]:
    """One link's part of the scene (see the module docstring)."""
    rot, t = link_to_local(link, origin)
    tube_A, tube_b = tube_halfspaces(link)
    a_A, a_b = set_A_halfspaces(link)
    tube = polytope_vertices(tube_A, tube_b)
    set_a = polytope_vertices(a_A, a_b)
    x_mid = float(np.mean(tube[:, 0])) if len(tube) else 0.0
    return {
        "id": link.link_id,
        "version": link.version,
        "key_id": key_id,
        "next": list(link.next_links),
        "yaw_deg": link.yaw_deg,
        "enu_from_link": np.round(rot, 9).tolist(),
        "origin_enu_m": np.round(t, 4).tolist(),
        "tube": _footprint(tube, rot, t),
        "set_a": _footprint(set_a, rot, t),
        "entrance": _footprint(_on_faces(tube, link.entrance.A, link.entrance.b_m), rot, t),
        "exit": _footprint(_on_faces(tube, link.exit.A, link.exit.b_m), rot, t),
        "side": {
            "tube": hull_2d(tube[:, [0, 2]]) if len(tube) else [],
            "set_a": hull_2d(set_a[:, [0, 2]]) if len(set_a) else [],
        },
        "section": {
            "x_m": round(x_mid, 2),
            "tube": _section(tube_A, tube_b, x_mid),
            "set_a": _section(a_A, a_b, x_mid),
        },
        "d_min_m": link.d_min_m,
        "v_min_mps": link.v_min_mps,
        "v_max_mps": link.v_max_mps,
        "v_hat_mps": [float(v) for v in link.v_hat_mps],
        "c_star": c_star if math.isfinite(c_star) else None,
    }


def junction_scene(up: Link, down: Link, origin: Origin) -> dict[str, Any]:
    """The footprint of 𝒜_up ∩ 𝒜_down (in the plan view)."""
    A, b = junction_halfspaces(up, down)
    rot, t = link_to_local(up, origin)
    return {"from": up.link_id, "to": down.link_id, "area": _footprint(polytope_vertices(A, b),
                                                                       rot, t)}  # fmt: skip


def build_scene(
    network: Network,
    *,
    c_star: Mapping[str, float],
    key_id: str | None = None,
    mode: str = "live",
    tiles: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The scene document (``skylane.web.scene/1``) the page draws under the aircraft.

    Parameters
    ----------
    network : Network
    c_star : mapping link id -> c*
    key_id : str, optional
        The key that signs the protocols (None: unsigned).
    mode : str
        ``"live"`` (frames pushed as they come) or ``"replay"`` (a recording).
    tiles : str, optional
        A base-map tile URL template (``{z}/{x}/{y}``); none is fetched without one.
    """
    origin = network_origin(network)
    links = network.links
    junctions: Sequence[tuple[str, str]] = [
        (a, b) for a, b in network.junctions if a in links and b in links
    ]
    return {
        "schema": SCENE_SCHEMA,
        "network": network.name,
        "mode": mode,
        "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m},
        "links": [
            link_scene(link, origin, c_star=c_star.get(lid, math.nan), key_id=key_id)
            for lid, link in links.items()
        ],
        "junctions": [junction_scene(links[a], links[b], origin) for a, b in junctions],
        "tiles": tiles,
        **(extra or {}),
    }
