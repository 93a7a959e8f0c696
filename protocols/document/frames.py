"""Link frames and the geodesy between them: one :class:`LinkFrame` per link (WGS-84, exact).

A link frame is the local tangent (ENU) frame at ``link.origin`` turned so that x points along
the link: x at ``link.yaw_deg`` clockwise from true north, y 90 degrees counter-clockwise from
x (to the left), z up. Geodetic -> ECEF is exact and vectorises; ECEF -> link frame is then
one 3x3 rotation plus an offset (design.md section 9), so :class:`LinkFrame` holds just that
rotation and the origin's ECEF position, and every conversion is a product with them. Because
both frames of two links are rigid images of ECEF, a point's coordinates in one link frame are
an exact affine function of its coordinates in another (:func:`link_to_link_affine`); that is
what lets junction sets be intersected with one LP.

The functions below the class (``geodetic_to_link``, ``ned_to_link_vectors``, ...) are the
same conversions for callers that hold a :class:`~protocols.document.link.Link`; each is a
thin wrapper of :meth:`LinkFrame.of`. All take arrays of N points or vectors and return
arrays; a single point of shape (3,) is treated as N = 1.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d

from protocols.document.link import FloatArray, Link, Origin

__all__ = [
    "LinkFrame",
    "enu_from_link_rotation",
    "geodetic_to_ecef",
    "geodetic_to_link",
    "heading_deg_from_theta",
    "link_to_geodetic",
    "link_to_link",
    "link_to_link_affine",
    "link_to_link_vectors",
    "link_to_ned_vectors",
    "ned_to_link_vectors",
    "theta_from_heading_deg",
]

# WGS-84, as pymap3d's default ellipsoid
WGS84_A_M = 6378137.0
WGS84_B_M = 6356752.31424518
_B2_A2 = (WGS84_B_M / WGS84_A_M) ** 2


def _as_rows(values: Any) -> FloatArray:
    arr = np.atleast_2d(np.asarray(values, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected an array of shape (N, 3), got {np.shape(values)}")
    return arr


def _columns(*values: Any) -> list[FloatArray]:
    """Arrays broadcast together and flattened to shape (N,)."""
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in values))
    return [np.atleast_1d(a).astype(np.float64).ravel() for a in arrays]


def geodetic_to_ecef(lat_deg: Any, lon_deg: Any, alt_m: Any) -> FloatArray:
    """Geodetic positions (WGS-84, m above the ellipsoid) in ECEF, shape (N, 3), m (exact)."""
    lat, lon, alt = _columns(lat_deg, lon_deg, alt_m)
    x, y, z = pymap3d.geodetic2ecef(lat, lon, alt)
    return np.column_stack([x, y, z]).astype(np.float64)


def _ecef_point(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """:func:`geodetic_to_ecef` of one point on floats (no arrays: a step's own position)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    cos_lat, sin_lat = math.cos(lat), math.sin(lat)
    n = WGS84_A_M**2 / math.hypot(WGS84_A_M * cos_lat, WGS84_B_M * sin_lat)
    return (
        (n + alt_m) * cos_lat * math.cos(lon),
        (n + alt_m) * cos_lat * math.sin(lon),
        (n * _B2_A2 + alt_m) * sin_lat,
    )


def _ecef_from_ned(lat_deg: Any, lon_deg: Any) -> FloatArray:
    """Rotations (N, 3, 3) whose columns are north, east and down at (lat, lon) in ECEF."""
    lat, lon = _columns(lat_deg, lon_deg)
    rows = _ned_columns(np.radians(lat), np.radians(lon), np)
    stacked = np.array(np.broadcast_arrays(*(x for row in rows for x in row)), dtype=np.float64)
    out: FloatArray = np.moveaxis(stacked.reshape(3, 3, -1), -1, 0)
    return out


def _ned_columns(lat_rad: Any, lon_rad: Any, m: Any) -> tuple[tuple[Any, Any, Any], ...]:
    """The rows of the matrix whose columns are north, east and down at (lat, lon) in ECEF;
    ``m`` is ``math`` for one point (a step's own position: no array overhead) or ``numpy``
    for many."""
    sp, cp, sl, cl = m.sin(lat_rad), m.cos(lat_rad), m.sin(lon_rad), m.cos(lon_rad)
    return (
        (-sp * cl, -sl, -cp * cl),
        (-sp * sl, cl, -cp * sl),
        (cp, 0.0 * sp, -sp),
    )


def enu_from_link_rotation(link: Link) -> FloatArray:
    """Rotation R with ``enu = R @ q_link`` at the link origin; columns are x, y, z in ENU.

    x is at yaw clockwise from north: (sin yaw, cos yaw, 0) in (east, north, up); y is 90
    degrees counter-clockwise from x: (-cos yaw, sin yaw, 0); z is up.
    """
    return _enu_from_link(link.yaw_deg)


def _enu_from_link(yaw_deg: float) -> FloatArray:
    yaw = math.radians(yaw_deg)
    s, c = math.sin(yaw), math.cos(yaw)
    rot: FloatArray = np.array([[s, -c, 0.0], [c, s, 0.0], [0.0, 0.0, 1.0]])
    return rot


@dataclass(frozen=True, eq=False)
class LinkFrame:
    """One link's frame: ``q_link = link_from_ecef @ (x_ecef - origin_ecef_m)``, exactly.

    Build with :meth:`of`. Positions are metres, vectors any unit; NED vectors are measured
    in the local north-east-down frame where they are given (``lat_deg``, ``lon_deg``), or at
    the link origin when no position is given.

    Attributes
    ----------
    origin : Origin
        The link origin (WGS-84).
    yaw_deg : float
        The link x-axis, degrees clockwise from true north.
    origin_ecef_m : ndarray, shape (3,)
        The origin in ECEF, m.
    link_from_ecef : ndarray, shape (3, 3)
        ECEF -> link frame rotation (rows: the link axes in ECEF).
    enu_from_link : ndarray, shape (3, 3)
        Link frame -> ENU at the origin (:func:`enu_from_link_rotation`).
    """

    origin: Origin
    yaw_deg: float
    origin_ecef_m: FloatArray
    link_from_ecef: FloatArray
    enu_from_link: FloatArray

    @staticmethod
    def of(link: Link) -> LinkFrame:
        """The frame of ``link`` (memoised on its origin and yaw: same values, same frame)."""
        return _frame(link.origin, float(link.yaw_deg))

    # -- positions

    def to_link(self, lat_deg: Any, lon_deg: Any, alt_m: Any) -> FloatArray:
        """Geodetic positions (broadcast together) in the link frame, shape (N, 3), m."""
        ecef = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        q: FloatArray = (ecef - self.origin_ecef_m) @ self.link_from_ecef.T
        return q

    def point(self, lat_deg: float, lon_deg: float, alt_m: float) -> FloatArray:
        """One geodetic position in the link frame, shape (3,), m (:meth:`to_link` on floats,
        for the executor's own position at every step)."""
        x, y, z = _ecef_point(lat_deg, lon_deg, alt_m)
        x0, y0, z0 = self.origin_ecef_m
        q: FloatArray = self.link_from_ecef @ np.array((x - x0, y - y0, z - z0))
        return q

    def to_ecef(self, q_m: Any) -> FloatArray:
        """Link-frame positions (N, 3) in ECEF, shape (N, 3), m."""
        ecef: FloatArray = _as_rows(q_m) @ self.link_from_ecef + self.origin_ecef_m
        return ecef

    def to_geodetic(self, q_m: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Link-frame positions (N, 3), m, to (lat_deg, lon_deg, alt_m) arrays of shape (N,)."""
        ecef = self.to_ecef(q_m)
        lat, lon, alt = pymap3d.ecef2geodetic(ecef[:, 0], ecef[:, 1], ecef[:, 2])
        return (
            np.asarray(lat, dtype=np.float64).reshape(-1),
            np.asarray(lon, dtype=np.float64).reshape(-1),
            np.asarray(alt, dtype=np.float64).reshape(-1),
        )

    # -- vectors

    def ned_rotation(self, lat_deg: float, lon_deg: float) -> FloatArray:
        """R (3, 3) with ``v_link = v_ned @ R`` for NED measured at (lat, lon), and
        ``v_ned = v_link @ R.T``."""
        ecef_from_ned = np.array(_ned_columns(math.radians(lat_deg), math.radians(lon_deg), math))
        rot: FloatArray = (self.link_from_ecef @ ecef_from_ned).T
        return rot

    def ned_to_link(self, v_ned: Any, *, lat_deg: Any = None, lon_deg: Any = None) -> FloatArray:
        """NED vectors (N, 3) in the link frame, (N, 3); at (lat, lon) if given, else at the
        origin (the NED frame turns by about 1.6e-4 rad per km)."""
        v = _as_rows(v_ned)
        if lat_deg is None or lon_deg is None:
            enu = np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])
            at_origin: FloatArray = enu @ self.enu_from_link
            return at_origin
        rot = self.link_from_ecef @ _ecef_from_ned(lat_deg, lon_deg)  # (N or 1, 3, 3)
        out: FloatArray = np.einsum("nij,nj->ni", np.broadcast_to(rot, (len(v), 3, 3)), v)
        return out

    def link_to_ned(self, v_link: Any, *, lat_deg: Any = None, lon_deg: Any = None) -> FloatArray:
        """Inverse of :meth:`ned_to_link`: link-frame vectors (N, 3) to NED (N, 3)."""
        v = _as_rows(v_link)
        if lat_deg is None or lon_deg is None:
            enu = v @ self.enu_from_link.T
            return np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]]).astype(np.float64)
        rot = self.link_from_ecef @ _ecef_from_ned(lat_deg, lon_deg)
        out: FloatArray = np.einsum("nji,nj->ni", np.broadcast_to(rot, (len(v), 3, 3)), v)
        return out

    # -- frame to frame, headings

    def affine_to(self, other: LinkFrame) -> tuple[FloatArray, FloatArray]:
        """(R, t) with ``q_other = R @ q_self + t`` (exact: both are rigid images of ECEF)."""
        rot: FloatArray = other.link_from_ecef @ self.link_from_ecef.T
        t: FloatArray = other.link_from_ecef @ (self.origin_ecef_m - other.origin_ecef_m)
        return rot, t

    def heading_deg(self, theta_rad: Any) -> Any:
        """Compass heading (deg, clockwise from north, in [0, 360)) of a link-frame course
        angle ``theta_rad`` (counter-clockwise from the x-axis): (yaw - theta) mod 360."""
        heading = np.mod(self.yaw_deg - np.degrees(np.asarray(theta_rad, dtype=np.float64)), 360.0)
        return float(heading) if np.ndim(heading) == 0 else heading

    def theta_rad(self, heading_deg: Any) -> Any:
        """Link-frame course angle (rad, counter-clockwise from x, in [-pi, pi)) of a heading."""
        delta = np.radians(self.yaw_deg - np.asarray(heading_deg, dtype=np.float64))
        theta = np.mod(delta + np.pi, 2.0 * np.pi) - np.pi
        return float(theta) if np.ndim(theta) == 0 else theta


@functools.lru_cache(maxsize=4096)
def _frame(origin: Origin, yaw_deg: float) -> LinkFrame:
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sl, cl, sp, cp = math.sin(lon0), math.cos(lon0), math.sin(lat0), math.cos(lat0)
    enu_from_ecef = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
    enu_from_link = _enu_from_link(yaw_deg)
    link_from_ecef = enu_from_link.T @ enu_from_ecef
    origin_ecef = np.array(_ecef_point(origin.lat_deg, origin.lon_deg, origin.alt_m))
    for arr in (enu_from_link, link_from_ecef, origin_ecef):
        arr.setflags(write=False)
    return LinkFrame(
        origin=origin,
        yaw_deg=yaw_deg,
        origin_ecef_m=origin_ecef,
        link_from_ecef=link_from_ecef,
        enu_from_link=enu_from_link,
    )


# ----------------------------------------------------------------------------- link API


def geodetic_to_link(lat_deg: Any, lon_deg: Any, alt_m: Any, link: Link) -> FloatArray:
    """Geodetic positions (WGS-84, altitude above the ellipsoid) in the link frame.

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        Latitude and longitude in degrees (broadcast together).
    alt_m : array_like
        Height above the WGS-84 ellipsoid in metres.
    link : Link
        The frame.

    Returns
    -------
    ndarray, shape (N, 3)
        Positions in metres in the link frame.
    """
    return LinkFrame.of(link).to_link(lat_deg, lon_deg, alt_m)


def link_to_geodetic(q_m: Any, link: Link) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Link-frame positions (N, 3) in metres to (lat_deg, lon_deg, alt_m) arrays of shape (N,)."""
    return LinkFrame.of(link).to_geodetic(q_m)


def ned_to_link_vectors(
    v_ned: Any, link: Link, *, lat_deg: Any = None, lon_deg: Any = None
) -> FloatArray:
    """Vectors (velocities, accelerations) from NED to the link frame.

    Parameters
    ----------
    v_ned : array_like, shape (N, 3)
        North, east, down components (e.g. m/s).
    link : Link
        The frame.
    lat_deg, lon_deg : array_like, optional
        Where the vectors are measured. The NED frame turns with position (about 1.6e-4 rad
        per km); give the vehicle's position for an exact conversion, or omit it to use the
        NED frame at the link origin.

    Returns
    -------
    ndarray, shape (N, 3)
        The same vectors in link-frame components.
    """
    return LinkFrame.of(link).ned_to_link(v_ned, lat_deg=lat_deg, lon_deg=lon_deg)


def link_to_ned_vectors(
    v_link: Any, link: Link, *, lat_deg: Any = None, lon_deg: Any = None
) -> FloatArray:
    """Inverse of :func:`ned_to_link_vectors`: link-frame vectors (N, 3) to NED (N, 3)."""
    return LinkFrame.of(link).link_to_ned(v_link, lat_deg=lat_deg, lon_deg=lon_deg)


def _same_frame(a: Link, b: Link) -> bool:
    return a.origin == b.origin and a.yaw_deg == b.yaw_deg


def link_to_link_affine(src: Link, dst: Link) -> tuple[FloatArray, FloatArray]:
    """The map ``q_dst = R @ q_src + t`` between two link frames (a rotation R and a
    translation t in metres; exact, both frames being rigid images of ECEF)."""
    return LinkFrame.of(src).affine_to(LinkFrame.of(dst))


def link_to_link(q_src_m: Any, src: Link, dst: Link) -> FloatArray:
    """Positions (N, 3) in the frame of ``src`` to the frame of ``dst`` (exact, through ECEF)."""
    q = _as_rows(q_src_m)
    if _same_frame(src, dst):
        return q.copy()
    rot, t = link_to_link_affine(src, dst)
    out: FloatArray = q @ rot.T + t
    return out


def link_to_link_vectors(v_src: Any, src: Link, dst: Link) -> FloatArray:
    """Vectors (N, 3) in the frame of ``src`` to the frame of ``dst`` (rotation only)."""
    v = _as_rows(v_src)
    if _same_frame(src, dst):
        return v.copy()
    rot, _ = link_to_link_affine(src, dst)
    out: FloatArray = v @ rot.T
    return out


def heading_deg_from_theta(theta_rad: Any, link: Link) -> Any:
    """Compass heading (deg, clockwise from north, in [0, 360)) of a link-frame course angle.

    ``theta_rad`` is counter-clockwise from the link x-axis: heading = (yaw - theta) mod 360.
    """
    return LinkFrame.of(link).heading_deg(theta_rad)


def theta_from_heading_deg(heading_deg: Any, link: Link) -> Any:
    """Link-frame course angle (rad, counter-clockwise from x, in [-pi, pi)) of a heading."""
    return LinkFrame.of(link).theta_rad(heading_deg)
