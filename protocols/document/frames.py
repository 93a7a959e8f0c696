"""Link frames and the geodesy between them (WGS-84 through pymap3d, vectorised).

A link frame is the local tangent (ENU) frame at ``link.origin`` turned so that x points along
the link: x at ``link.yaw_deg`` clockwise from true north, y 90 degrees counter-clockwise from
x (to the left), z up. Because ENU -> ECEF is a rotation plus a translation, a point's
coordinates in one link frame are an exact affine function of its coordinates in another
(:func:`link_to_link_affine`); that is what lets junction sets be intersected with one LP.

All functions take arrays of N points or vectors and return arrays; a single point of shape
(3,) is treated as N = 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pymap3d

from protocols.document.link import FloatArray, Link

__all__ = [
    "enu_from_link_rotation",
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


def _as_rows(values: Any) -> FloatArray:
    arr = np.atleast_2d(np.asarray(values, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected an array of shape (N, 3), got {np.shape(values)}")
    return arr


def enu_from_link_rotation(link: Link) -> FloatArray:
    """Rotation R with ``enu = R @ q_link`` at the link origin; columns are x, y, z in ENU.

    x is at yaw clockwise from north: (sin yaw, cos yaw, 0) in (east, north, up); y is 90
    degrees counter-clockwise from x: (-cos yaw, sin yaw, 0); z is up.
    """
    yaw = np.radians(link.yaw_deg)
    s, c = np.sin(yaw), np.cos(yaw)
    rot: FloatArray = np.array([[s, -c, 0.0], [c, s, 0.0], [0.0, 0.0, 1.0]])
    return rot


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
    lat, lon, alt = (
        np.atleast_1d(a).astype(np.float64)
        for a in np.broadcast_arrays(
            np.asarray(lat_deg, dtype=np.float64),
            np.asarray(lon_deg, dtype=np.float64),
            np.asarray(alt_m, dtype=np.float64),
        )
    )
    o = link.origin
    e, n, u = pymap3d.geodetic2enu(
        lat.ravel(), lon.ravel(), alt.ravel(), o.lat_deg, o.lon_deg, o.alt_m
    )
    enu = np.column_stack([np.asarray(e), np.asarray(n), np.asarray(u)]).astype(np.float64)
    q: FloatArray = enu @ enu_from_link_rotation(link)
    return q


def link_to_geodetic(q_m: Any, link: Link) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Link-frame positions (N, 3) in metres to (lat_deg, lon_deg, alt_m) arrays of shape (N,)."""
    enu = _as_rows(q_m) @ enu_from_link_rotation(link).T
    o = link.origin
    lat, lon, alt = pymap3d.enu2geodetic(
        enu[:, 0], enu[:, 1], enu[:, 2], o.lat_deg, o.lon_deg, o.alt_m
    )
    return (
        np.asarray(lat, dtype=np.float64),
        np.asarray(lon, dtype=np.float64),
        np.asarray(alt, dtype=np.float64),
    )


def _enu_at_to_origin(v_enu: FloatArray, link: Link, lat_deg: Any, lon_deg: Any) -> FloatArray:
    """Turn vectors given in the local ENU at (lat, lon) into the ENU at the link origin."""
    lat = np.broadcast_to(np.asarray(lat_deg, dtype=np.float64), (v_enu.shape[0],))
    lon = np.broadcast_to(np.asarray(lon_deg, dtype=np.float64), (v_enu.shape[0],))
    u, v, w = pymap3d.enu2uvw(v_enu[:, 0], v_enu[:, 1], v_enu[:, 2], lat, lon)
    o = link.origin
    e, n, up = pymap3d.uvw2enu(np.asarray(u), np.asarray(v), np.asarray(w), o.lat_deg, o.lon_deg)
    return np.column_stack([e, n, up]).astype(np.float64)


def _enu_origin_to_at(v_enu: FloatArray, link: Link, lat_deg: Any, lon_deg: Any) -> FloatArray:
    lat = np.broadcast_to(np.asarray(lat_deg, dtype=np.float64), (v_enu.shape[0],))
    lon = np.broadcast_to(np.asarray(lon_deg, dtype=np.float64), (v_enu.shape[0],))
    o = link.origin
    u, v, w = pymap3d.enu2uvw(v_enu[:, 0], v_enu[:, 1], v_enu[:, 2], o.lat_deg, o.lon_deg)
    e, n, up = pymap3d.uvw2enu(np.asarray(u), np.asarray(v), np.asarray(w), lat, lon)
    return np.column_stack([e, n, up]).astype(np.float64)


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
    v = _as_rows(v_ned)
    enu = np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])
    if lat_deg is not None and lon_deg is not None:
        enu = _enu_at_to_origin(enu, link, lat_deg, lon_deg)
    out: FloatArray = enu @ enu_from_link_rotation(link)
    return out


def link_to_ned_vectors(
    v_link: Any, link: Link, *, lat_deg: Any = None, lon_deg: Any = None
) -> FloatArray:
    """Inverse of :func:`ned_to_link_vectors`: link-frame vectors (N, 3) to NED (N, 3)."""
    enu = _as_rows(v_link) @ enu_from_link_rotation(link).T
    if lat_deg is not None and lon_deg is not None:
        enu = _enu_origin_to_at(enu, link, lat_deg, lon_deg)
    return np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]]).astype(np.float64)


def _same_frame(a: Link, b: Link) -> bool:
    return a.origin == b.origin and a.yaw_deg == b.yaw_deg


def link_to_link(q_src_m: Any, src: Link, dst: Link) -> FloatArray:
    """Positions (N, 3) in the frame of ``src`` to the frame of ``dst`` (exact, through ECEF)."""
    q = _as_rows(q_src_m)
    if _same_frame(src, dst):
        return q.copy()
    enu = q @ enu_from_link_rotation(src).T
    so, do = src.origin, dst.origin
    x, y, z = pymap3d.enu2ecef(enu[:, 0], enu[:, 1], enu[:, 2], so.lat_deg, so.lon_deg, so.alt_m)
    e, n, u = pymap3d.ecef2enu(x, y, z, do.lat_deg, do.lon_deg, do.alt_m)
    enu_dst = np.column_stack([e, n, u]).astype(np.float64)
    out: FloatArray = enu_dst @ enu_from_link_rotation(dst)
    return out


def link_to_link_vectors(v_src: Any, src: Link, dst: Link) -> FloatArray:
    """Vectors (N, 3) in the frame of ``src`` to the frame of ``dst`` (rotation only)."""
    v = _as_rows(v_src)
    if _same_frame(src, dst):
        return v.copy()
    enu = v @ enu_from_link_rotation(src).T
    so, do = src.origin, dst.origin
    u, w, z = pymap3d.enu2uvw(enu[:, 0], enu[:, 1], enu[:, 2], so.lat_deg, so.lon_deg)
    e, n, up = pymap3d.uvw2enu(u, w, z, do.lat_deg, do.lon_deg)
    out: FloatArray = np.column_stack([e, n, up]).astype(np.float64) @ enu_from_link_rotation(dst)
    return out


def link_to_link_affine(src: Link, dst: Link) -> tuple[FloatArray, FloatArray]:
    """The map ``q_dst = R @ q_src + t`` between two link frames.

    Both frames are rigid images of ECEF, so the map is exactly affine (a rotation R and a
    translation t in metres); it is recovered from the images of the origin and the axes.
    """
    probe = np.vstack([np.zeros(3), 1000.0 * np.eye(3)])
    image = link_to_link(probe, src, dst)
    t = image[0]
    rot: FloatArray = ((image[1:] - t) / 1000.0).T
    return rot, t


def heading_deg_from_theta(theta_rad: Any, link: Link) -> Any:
    """Compass heading (deg, clockwise from north, in [0, 360)) of a link-frame course angle.

    ``theta_rad`` is counter-clockwise from the link x-axis: heading = (yaw - theta) mod 360.
    """
    heading = np.mod(link.yaw_deg - np.degrees(np.asarray(theta_rad, dtype=np.float64)), 360.0)
    return float(heading) if np.ndim(heading) == 0 else heading


def theta_from_heading_deg(heading_deg: Any, link: Link) -> Any:
    """Link-frame course angle (rad, counter-clockwise from x, in [-pi, pi)) of a heading."""
    delta = np.radians(link.yaw_deg - np.asarray(heading_deg, dtype=np.float64))
    theta = np.mod(delta + np.pi, 2.0 * np.pi) - np.pi
    return float(theta) if np.ndim(theta) == 0 else theta
