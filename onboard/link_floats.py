"""A link's constants on Python floats, and one vehicle's link-frame geometry computed on them.

An executor step concerns one vehicle: three numbers for its position, three for its
velocity. numpy costs about a microsecond per call whatever the size, so the step's dozens of
3-vector conversions and face tests spent most of its time there (``benchmarks/executor.py``).
Here the same conversions run on floats: :func:`of` derives a link's frame rotation, wall
planes and faces once per :class:`~protocols.document.link.Link` object (a Link is frozen;
memoised by identity, held weakly: a protocol version dropped by every executor of the process
is not kept alive here), *with the numpy functions of* ``protocols`` *themselves*, so
the constants are those of the references bit for bit; the per-step products and sums are
done here, in a fixed order, where numpy hands 3x3 products to BLAS (whose kernels, chosen
per CPU, fuse multiply-adds). The results equal the references to rounding (a few ulps:
``tests/onboard/test_link_floats.py`` holds them to 1e-12), which the float32 fields of the
MAVLink setpoints do not carry.

References: :meth:`protocols.document.frames.LinkFrame.point` and ``ned_rotation``,
:func:`protocols.control.potentials.wall_distances_m`, :func:`protocols.document.geometry
.inside_tube` and ``in_junction``, the exit test of :mod:`onboard.executor`.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

from protocols.control.potentials import wall_planes
from protocols.document.frames import (
    LinkFrame,
    _ecef_point,  # the one geodetic -> ECEF formula on floats (frames.py's own)
    _ned_columns,
    link_to_link_affine,
)
from protocols.document.geometry import set_A_halfspaces, tube_halfspaces
from protocols.document.link import Link

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


@dataclass(frozen=True)
class LinkFloats:
    """One link's constants as floats (rows of matrices as tuples), derived by :func:`of`."""

    link_ref: weakref.ref[Link]
    link_from_ecef: Mat3
    origin_ecef_m: Vec3
    wall_normals: tuple[Vec3, ...]  # unit outward normals (potentials.wall_planes)
    wall_offsets_m: tuple[float, ...]  # their offsets b_n / |A_n|
    tube: tuple[tuple[Vec3, float], ...]  # (A row, b) of walls, entrance, exit
    set_a: tuple[tuple[Vec3, float], ...]  # (A row, b) of the set A
    exit_faces: tuple[tuple[Vec3, float], ...]  # (A row, b) of the exit
    v_hat_mps: Vec3
    speed_hat_mps: float
    yaw_deg: float

    @property
    def link(self) -> Link:
        """The link these constants are of (alive while its caller holds it)."""
        link = self.link_ref()
        assert link is not None, "a LinkFloats outlived its link"
        return link


#: entries at most before the cache starts afresh: one per Link object met (a process of a
#: hundred executors on an 8-link network holds 800), a dead link's entry is its floats only
CACHE_SIZE = 4096
_CACHE: dict[int, LinkFloats] = {}
_PAIRS: dict[tuple[int, int], tuple[weakref.ref[Link], weakref.ref[Link], Mat3 | None, Vec3]] = {}


def _rows(a: object) -> tuple[Vec3, ...]:
    return tuple((float(x), float(y), float(z)) for x, y, z in a.tolist())  # type: ignore[attr-defined]


def _faces(a: object, b: object) -> tuple[tuple[Vec3, float], ...]:
    return tuple(zip(_rows(a), (float(v) for v in b.tolist()), strict=True))  # type: ignore[attr-defined]


def of(link: Link) -> LinkFloats:
    """The float constants of ``link`` (computed once per Link object)."""
    hit = _CACHE.get(id(link))
    if hit is not None and hit.link_ref() is link:
        return hit
    if len(_CACHE) >= CACHE_SIZE:
        _CACHE.clear()
    frame = LinkFrame.of(link)
    unit, offsets = wall_planes(link)
    lf = LinkFloats(
        link_ref=weakref.ref(link),
        link_from_ecef=_rows(frame.link_from_ecef),  # type: ignore[arg-type]
        origin_ecef_m=tuple(frame.origin_ecef_m.tolist()),
        wall_normals=_rows(unit),
        wall_offsets_m=tuple(offsets.tolist()),
        tube=_faces(*tube_halfspaces(link)),
        set_a=_faces(*set_A_halfspaces(link)),
        exit_faces=_faces(link.exit.A, link.exit.b_m),
        v_hat_mps=tuple(link.v_hat_mps.tolist()),
        speed_hat_mps=link.speed_hat_mps,
        yaw_deg=float(link.yaw_deg),
    )
    _CACHE[id(link)] = lf
    return lf


def own_state(
    lf: LinkFloats, lat_deg: float, lon_deg: float, alt_m: float, vel_ned_mps: Vec3
) -> tuple[Vec3, Vec3, Mat3]:
    """Own position q (m) and velocity p (m/s) in the link frame, and R with ``p = v_ned R``
    (rows of R: the NED axes in the link frame), as ``LinkFrame.point`` and ``ned_rotation``."""
    x, y, z = _ecef_point(lat_deg, lon_deg, alt_m)
    x0, y0, z0 = lf.origin_ecef_m
    dx, dy, dz = x - x0, y - y0, z - z0
    (a, b, c), (d, e, f), (g, h, i) = lf.link_from_ecef
    q = (a * dx + b * dy + c * dz, d * dx + e * dy + f * dz, g * dx + h * dy + i * dz)
    # ecef_from_ned (columns north, east, down); rot = (link_from_ecef @ ecef_from_ned).T
    (n0, n1, n2), (n3, n4, n5), (n6, n7, n8) = _ned_columns(
        math.radians(lat_deg), math.radians(lon_deg), math
    )
    rot = (
        (a * n0 + b * n3 + c * n6, d * n0 + e * n3 + f * n6, g * n0 + h * n3 + i * n6),
        (a * n1 + b * n4 + c * n7, d * n1 + e * n4 + f * n7, g * n1 + h * n4 + i * n7),
        (a * n2 + b * n5 + c * n8, d * n2 + e * n5 + f * n8, g * n2 + h * n5 + i * n8),
    )
    vn, ve, vd = vel_ned_mps
    p = vec_mat(rot, (vn, ve, vd))
    return q, p, rot


def vec_mat(rot: Mat3, v: Vec3) -> Vec3:
    """``v @ rot`` (a NED vector into the link frame with :func:`own_state`'s R)."""
    (a, b, c), (d, e, f), (g, h, i) = rot
    x, y, z = v
    return (x * a + y * d + z * g, x * b + y * e + z * h, x * c + y * f + z * i)


def mat_vec(rot: Mat3, v: Vec3) -> Vec3:
    """``rot @ v`` (a link-frame vector into NED: ``v @ rot.T``)."""
    (a, b, c), (d, e, f), (g, h, i) = rot
    x, y, z = v
    return (a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z)


def wall_distances(lf: LinkFloats, q: Vec3) -> tuple[float, ...]:
    """Signed distance to every wall, positive inside (``wall_distances_m``), m."""
    x, y, z = q
    return tuple(
        off - (nx * x + ny * y + nz * z)
        for (nx, ny, nz), off in zip(lf.wall_normals, lf.wall_offsets_m, strict=True)
    )


def _inside(faces: tuple[tuple[Vec3, float], ...], q: Vec3) -> bool:
    x, y, z = q
    return all(ax * x + ay * y + az * z <= b for (ax, ay, az), b in faces)


def inside_tube(lf: LinkFloats, q: Vec3) -> bool:
    """Whether q (link frame, m) is in the closed tube (``geometry.inside_tube``)."""
    return _inside(lf.tube, q)


def past_exit(lf: LinkFloats, q: Vec3) -> bool:
    """Beyond the exit face (A_exit q > b_exit for some row)."""
    x, y, z = q
    return any(ax * x + ay * y + az * z - b > 0.0 for (ax, ay, az), b in lf.exit_faces)


def in_junction(lf1: LinkFloats, lf2: LinkFloats, q: Vec3) -> bool:
    """Whether q, in the first link's frame, is in A1 ∩ A2 (``geometry.in_junction``)."""
    if not _inside(lf1.set_a, q):
        return False
    rot, t = _affine(lf1.link, lf2.link)
    if rot is not None:
        r = mat_vec(rot, q)
        q = (r[0] + t[0], r[1] + t[1], r[2] + t[2])
    return _inside(lf2.set_a, q)


def _affine(src: Link, dst: Link) -> tuple[Mat3 | None, Vec3]:
    """``frames.link_to_link``'s map as floats (None: the same frame, q is copied)."""
    key = (id(src), id(dst))
    hit = _PAIRS.get(key)
    if hit is not None and hit[0]() is src and hit[1]() is dst:
        return hit[2], hit[3]
    if len(_PAIRS) >= CACHE_SIZE:
        _PAIRS.clear()
    rot: Mat3 | None = None
    t: Vec3 = (0.0, 0.0, 0.0)
    if not (src.origin == dst.origin and src.yaw_deg == dst.yaw_deg):
        r, tv = link_to_link_affine(src, dst)
        rot, t = _rows(r), tuple(tv.tolist())  # type: ignore[assignment]
    _PAIRS[key] = (weakref.ref(src), weakref.ref(dst), rot, t)
    return rot, t


def heading_deg(lf: LinkFloats, theta_rad: float) -> float:
    """Compass heading of a link-frame course angle, (yaw - theta) mod 360 (``heading_deg``)."""
    return (lf.yaw_deg - math.degrees(theta_rad)) % 360.0
