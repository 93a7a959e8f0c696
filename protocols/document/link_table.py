"""Many links at once: their frames, tubes and walls stacked in arrays (pure, vectorised).

A :class:`LinkTable` holds, for links 0..L-1 in a given order, what
:class:`~protocols.document.frames.LinkFrame` and :mod:`protocols.document.geometry` hold for
one: the ECEF -> link rotation and the origin in ECEF, the tube's half-spaces (walls,
entrance, exit) and the walls' unit planes, padded to the longest link with rows that hold
everywhere (``0 . q <= +inf``), and the protocol numbers the monitor's checks and the law need
(d_min, v bounds, d_hat, eps, K, v_hat...). Every row of a point array then carries the index
of the link it is taken in, and one numpy call converts or tests all of them: geodetic ->
ECEF once, ECEF -> each row's link frame by its rotation and offset (exact, design.md
section 9).

It also holds an axis-aligned box in ECEF around each tube (one linear programme per link,
with a margin far above rounding), so that :meth:`LinkTable.candidates` finds, for points
that do not say which link they are in, the few links whose tube can hold them (a cKDTree of
the points, one ball query per link box) instead of testing every point in every link.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from protocols.document.frames import LinkFrame, _ecef_from_ned, _frame
from protocols.document.geometry import tube_halfspaces
from protocols.document.link import FloatArray, Link
from protocols.document.lp import linprog

IntArray = np.ndarray[Any, np.dtype[np.intp]]
BoolArray = np.ndarray[Any, np.dtype[np.bool_]]

#: added to every side of a tube's ECEF box: far above the ~1e-8 m of the geodesy's rounding
BOX_MARGIN_M = 1.0


def ecef_velocities(v_ned: Any, lat_deg: Any, lon_deg: Any) -> FloatArray:
    """NED vectors (N, 3) measured at (lat, lon) (N,) as ECEF vectors (N, 3) (exact rotation)."""
    v = np.asarray(v_ned, dtype=np.float64).reshape(-1, 3)
    rot = _ecef_from_ned(lat_deg, lon_deg)  # (N, 3, 3), columns north, east, down
    out: FloatArray = np.einsum("nij,nj->ni", rot, v)
    return out


def tube_box_ecef(link: Link) -> tuple[FloatArray, FloatArray]:
    """(lo, hi), shape (3,) each: the smallest ECEF box holding ``link``'s tube, widened by
    :data:`BOX_MARGIN_M`; (-inf, +inf) where the tube is unbounded, (+inf, -inf) (holds
    nothing) where it is empty. One LP: the six extremes as six independent blocks."""
    return _box(link.origin, float(link.yaw_deg), *_faces_key(link))


def _faces_key(link: Link) -> tuple[tuple[float, ...], tuple[float, ...]]:
    A, b = tube_halfspaces(link)
    return tuple(A.ravel().tolist()), tuple(b.tolist())


@functools.lru_cache(maxsize=4096)
def _box(
    origin: Any, yaw_deg: float, a_flat: tuple[float, ...], b_flat: tuple[float, ...]
) -> tuple[FloatArray, FloatArray]:
    frame = _frame(origin, yaw_deg)
    A = np.array(a_flat, dtype=np.float64).reshape(-1, 3)
    b = np.array(b_flat, dtype=np.float64)
    # ECEF coordinate j of link point q: origin_j + (R^T q)_j = origin_j + R[:, j] . q
    objectives = np.concatenate([frame.link_from_ecef.T, -frame.link_from_ecef.T])  # (6, 3)
    k = len(b)
    big_a = np.zeros((6 * k, 18))
    for blk in range(6):
        big_a[blk * k : (blk + 1) * k, 3 * blk : 3 * blk + 3] = A
    res = linprog(
        objectives.ravel(), A_ub=big_a, b_ub=np.tile(b, 6), bounds=(None, None), method="highs"
    )
    if res.status == 2:  # infeasible: the tube holds no point
        return np.full(3, np.inf), np.full(3, -np.inf)
    if res.status != 0:  # unbounded (or the solver gave up): every point is a candidate
        return np.full(3, -np.inf), np.full(3, np.inf)
    x = np.asarray(res.x, dtype=np.float64).reshape(6, 3)
    extremes = np.einsum("bk,bk->b", objectives, x)  # min of +R[:, j] . q, min of -R[:, j] . q
    lo = frame.origin_ecef_m + extremes[:3] - BOX_MARGIN_M
    hi = frame.origin_ecef_m - extremes[3:] + BOX_MARGIN_M
    return lo, hi


def _padded(blocks: Sequence[tuple[FloatArray, FloatArray]]) -> tuple[FloatArray, FloatArray]:
    """Half-space blocks (A_l (k_l, 3), b_l (k_l,)) stacked to (L, K, 3), (L, K); padding rows
    are ``0 . q <= +inf`` (hold everywhere)."""
    rows = max((len(b) for _, b in blocks), default=0)
    A = np.zeros((len(blocks), rows, 3))
    b = np.full((len(blocks), rows), np.inf)
    for k, (a_l, b_l) in enumerate(blocks):
        A[k, : len(b_l)] = a_l
        b[k, : len(b_l)] = b_l
    return A, b


def _wall_planes(link: Link) -> tuple[FloatArray, FloatArray]:
    """As protocols.control.potentials.wall_planes (document must not import control)."""
    a = link.walls.A
    norms = np.sqrt(np.einsum("nk,nk->n", a, a))
    unit: FloatArray = a / norms[:, None]
    offsets: FloatArray = link.walls.b_m / norms
    return unit, offsets


@dataclass(frozen=True, eq=False)
class LinkTable:
    """Links 0..L-1 (the order given) as stacked arrays; build with :meth:`of`.

    Attributes
    ----------
    links : tuple of Link
    rot : ndarray (L, 3, 3)
        ECEF -> link frame (rows: the link axes in ECEF).
    origin_ecef_m : ndarray (L, 3)
    tube_A, tube_b : ndarray (L, K, 3), (L, K)
        Walls, entrance and exit (``A q <= b``), padded.
    ends_A, ends_b : ndarray (L, E, 3), (L, E)
        Entrance and exit only, padded.
    wall_unit, wall_offset_m : ndarray (L, W, 3), (L, W)
        Unit outward wall normals and ``b / |A|``; padding rows have normal 0, offset +inf.
    box_lo, box_hi : ndarray (L, 3)
        The tubes' ECEF boxes (:func:`tube_box_ecef`).
    d_min_m, v_min_mps, v_max_mps, d_b_min_m, d_hat_m, d_hat_b_m, eps, K_per_s, r_star_m :
        ndarray (L,)
    v_hat_mps : ndarray (L, 3)
    """

    links: tuple[Link, ...]
    rot: FloatArray
    origin_ecef_m: FloatArray
    tube_A: FloatArray
    tube_b: FloatArray
    ends_A: FloatArray
    ends_b: FloatArray
    wall_unit: FloatArray
    wall_offset_m: FloatArray
    box_lo: FloatArray
    box_hi: FloatArray
    d_min_m: FloatArray
    v_min_mps: FloatArray
    v_max_mps: FloatArray
    d_b_min_m: FloatArray
    d_hat_m: FloatArray
    d_hat_b_m: FloatArray
    eps: FloatArray
    K_per_s: FloatArray
    r_star_m: FloatArray
    v_hat_mps: FloatArray

    @staticmethod
    def of(links: Sequence[Link]) -> LinkTable:
        links = tuple(links)
        frames = [LinkFrame.of(lk) for lk in links]
        tube = _padded([tube_halfspaces(lk) for lk in links])
        ends = _padded(
            [
                (
                    np.vstack([lk.entrance.A, lk.exit.A]),
                    np.concatenate([lk.entrance.b_m, lk.exit.b_m]),
                )
                for lk in links
            ]
        )
        walls = _padded([_wall_planes(lk) for lk in links])
        boxes = [tube_box_ecef(lk) for lk in links]

        def column(name: str) -> FloatArray:
            return np.array([float(getattr(lk, name)) for lk in links], dtype=np.float64)

        return LinkTable(
            links=links,
            rot=np.array([f.link_from_ecef for f in frames]).reshape(-1, 3, 3),
            origin_ecef_m=np.array([f.origin_ecef_m for f in frames]).reshape(-1, 3),
            tube_A=tube[0],
            tube_b=tube[1],
            ends_A=ends[0],
            ends_b=ends[1],
            wall_unit=walls[0],
            wall_offset_m=walls[1],
            box_lo=np.array([lo for lo, _ in boxes]).reshape(-1, 3),
            box_hi=np.array([hi for _, hi in boxes]).reshape(-1, 3),
            d_min_m=column("d_min_m"),
            v_min_mps=column("v_min_mps"),
            v_max_mps=column("v_max_mps"),
            d_b_min_m=column("d_b_min_m"),
            d_hat_m=column("d_hat_m"),
            d_hat_b_m=column("d_hat_b_m"),
            eps=column("eps"),
            K_per_s=column("K_per_s"),
            r_star_m=column("r_star_m"),
            v_hat_mps=np.array([lk.v_hat_mps for lk in links], dtype=np.float64).reshape(-1, 3),
        )

    def __len__(self) -> int:
        return len(self.links)

    # -- conversions (row k of the input is taken in link ``link[k]``)

    def to_link(self, ecef_m: FloatArray, link: IntArray) -> FloatArray:
        """ECEF positions (N, 3) in the frames of ``link`` (N,), m."""
        out: FloatArray = np.einsum("nij,nj->ni", self.rot[link], ecef_m - self.origin_ecef_m[link])
        return out

    def vectors_to_link(self, v_ecef: FloatArray, link: IntArray) -> FloatArray:
        """ECEF vectors (N, 3) in the frames of ``link`` (N,) (rotation only)."""
        out: FloatArray = np.einsum("nij,nj->ni", self.rot[link], v_ecef)
        return out

    # -- sets and distances

    def inside_tube(self, q_m: FloatArray, link: IntArray) -> BoolArray:
        """Whether each link-frame position is in its link's closed tube (N,)."""
        inside: BoolArray = np.all(
            np.einsum("nkj,nj->nk", self.tube_A[link], q_m) <= self.tube_b[link], axis=1
        )
        return inside

    def between_ends(self, q_m: FloatArray, link: IntArray) -> BoolArray:
        """Whether each position is on the inner side of its link's entrance and exit (N,)."""
        inside: BoolArray = np.all(
            np.einsum("nkj,nj->nk", self.ends_A[link], q_m) <= self.ends_b[link], axis=1
        )
        return inside

    def wall_distances_m(self, q_m: FloatArray, link: IntArray) -> FloatArray:
        """d_in to each wall of its link (N, W), m, positive inside; +inf in padding columns."""
        out: FloatArray = self.wall_offset_m[link] - np.einsum(
            "nkj,nj->nk", self.wall_unit[link], q_m
        )
        return out

    def candidates(self, ecef_m: FloatArray) -> tuple[IntArray, IntArray]:
        """(point, link) index pairs whose link's ECEF box holds the point, sorted by point
        then link: every link whose tube can hold the point is among them."""
        n = len(ecef_m)
        if n == 0 or not self.links:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty
        lo, hi = self.box_lo, self.box_hi
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        points: list[IntArray] = []
        owners: list[IntArray] = []
        if finite.any():
            tree = cKDTree(ecef_m)
            centre = 0.5 * (lo[finite] + hi[finite])
            radius = 0.5 * np.linalg.norm(hi[finite] - lo[finite], axis=1) + 1e-6
            near = tree.query_ball_point(centre, radius)
            for link_k, hits in zip(np.flatnonzero(finite), near, strict=True):
                points.append(np.asarray(hits, dtype=np.intp))
                owners.append(np.full(len(hits), link_k, dtype=np.intp))
        for link_k in np.flatnonzero(~finite & ~np.any(lo > hi, axis=1)):
            points.append(np.arange(n, dtype=np.intp))
            owners.append(np.full(n, link_k, dtype=np.intp))
        if not points:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty
        pt = np.concatenate(points)
        lk = np.concatenate(owners)
        held = np.all((ecef_m[pt] >= lo[lk]) & (ecef_m[pt] <= hi[lk]), axis=1)
        pt, lk = pt[held], lk[held]
        order = np.lexsort((lk, pt))
        return pt[order], lk[order]


__all__ = [
    "BOX_MARGIN_M",
    "LinkTable",
    "ecef_velocities",
    "tube_box_ecef",
]
