"""All pairs of vehicles closer than a cutoff, in O(N) time and memory (a sorted cell list).

Why not scipy's cKDTree: building the tree and ``query_pairs`` cost more than the whole
force evaluation at the densities of a link (a few neighbours within r* per vehicle); a cell
list sorted by integer keys, walked with dense table lookups block by block, finds the same
pairs in less time and keeps every temporary in cache (benchmarks/apf.py measures both;
below KDTREE_BELOW vehicles cKDTree wins and is used).

The method (design.md section 2's r* is the cutoff, so pairs beyond it contribute exactly 0):

- columns of side ``h = r_cut`` in x and y, and ``z_bins`` finer bins of height ``h / z_bins``
  in z; a vehicle's key is (column, z bin); vehicles are sorted by key (ties by index, so the
  order is the same whatever sort numpy picks);
- each vehicle looks forward in its own column and into 4 of its 8 neighbour columns (a
  half-stencil, so each pair is found once); in each it reads one contiguous run of sorted
  vehicles from a dense table ``start[key]``. The run is cut to the z window
  ``|dz| <= sqrt(r_cut^2 - d_xy^2)``, d_xy the vehicle's distance to that column, and
  skipped when ``d_xy >= r_cut``: 5 runs per vehicle, about 3.7x the pairs as candidates
  (6.9 candidates for 1.9 pairs per vehicle at a mean spacing of r*);
- a run is expanded slot by slot (the k-th vehicle of every run longer than k), which is
  cheaper than ``np.repeat`` over so many short runs;
- runs and candidates are computed block by block (~14k candidates at a time, so every
  temporary stays in cache), and only pairs with ``|q_i - q_j| < r_cut`` are kept.

Cells are a hair (1e-9) larger than the cutoff, so that rounding in the cell index can never
put two vehicles closer than the cutoff two cells apart (a test on lattices at multiples of
r/2 caught exactly that). Sparse layouts (vehicles spread over a grid much larger than N
cells) first compress empty x (then y) slabs away, which keeps neighbouring slabs neighbours;
if the table would still be too large, the pair search falls back to
``scipy.spatial.cKDTree`` (same pairs, slower).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from protocols.document.link import FloatArray

IntArray = npt.NDArray[np.intp]

_TO_COLUMNS = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
"""Squared distance of a vehicle to its half-stencil's neighbour columns from (1-fx)^2,
(1-fy)^2 and fy^2: (0,+1) -> (1-fy)^2, (+1,-1) -> (1-fx)^2 + fy^2, (+1,0) -> (1-fx)^2,
(+1,+1) -> (1-fx)^2 + (1-fy)^2."""

Z_BINS = 2
"""z bins per column height; 2 measured best at link densities (benchmarks/apf.py)."""

KDTREE_BELOW = 400
"""Below this many vehicles cKDTree's pair search is cheaper than building the cell list
(whose cost at small N is numpy's per-call overhead; measured crossover ~450 vehicles)."""

BLOCK_CANDIDATES = 14000
"""Candidate pairs expanded at once: large enough to amortise numpy's per-call cost, small
enough that every temporary stays in the core's cache (measured at link densities: blocks
of 1500-3000 vehicles, 10k-20k candidates, cost least per vehicle)."""


_T = TypeVar("_T", bound=np.generic)


def _gather(values: npt.NDArray[_T], index: IntArray) -> npt.NDArray[_T]:
    """``values[index]`` without the bounds check (mode "clip"), for indices that the cell
    list made itself and that are in range by construction (measured ~15 % cheaper; the
    "raise" mode also buffers every ``out=``)."""
    return np.take(values, index, mode="clip")


@dataclass(frozen=True)
class PairBlock:
    """Pairs ``(i, j)`` with ``|q_i - q_j| < r_cut``, each unordered pair once.

    Indices are positions in the cell list's sorted order (``CellList.order`` maps them back
    to the caller's vehicles). ``dx, dy, dz`` are the components of ``q_i - q_j`` (m) and
    ``r2`` its squared length (m^2). Every ``i`` lies in ``[lo, hi)`` and every ``j`` in
    ``[lo, top)``, so results can be accumulated into that window only.
    """

    i: IntArray
    j: IntArray
    dx: FloatArray
    dy: FloatArray
    dz: FloatArray
    r2: FloatArray
    lo: int
    hi: int
    top: int


@dataclass(frozen=True)
class CellList:
    """Vehicles sorted into cells of a cutoff ``r_cut_m``; iterate pairs with :meth:`blocks`.

    ``order[k]`` is the caller's index of the k-th sorted vehicle; ``xyz`` (3, N) holds the
    sorted coordinates (rows ``xs, ys, zs``). The remaining fields describe the grid
    (``start[key]`` is the first sorted vehicle of cell ``key``); on the cKDTree fallback
    ``pairs`` holds every pair.
    """

    r_cut_m: float
    order: IntArray
    xyz: FloatArray  # (3, N) sorted coordinates
    keys: IntArray  # (N,) sorted cell keys
    start: IntArray  # (ncell + 1,) first sorted vehicle of each cell
    origin_m: FloatArray  # (3,) grid origin: x, y of column 0 and z of bin 0
    scale: (
        FloatArray  # (3,) 1/r_cut, 1/r_cut, z_bins/r_cut: cells per metre (same floats as the keys)
    )
    ny: int
    nz: int
    z_bins: int
    block_candidates: int
    pairs: IntArray | None = None  # (2, P) when the grid was refused (cKDTree fallback)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.order.shape[0])

    @property
    def xs(self) -> FloatArray:
        """Sorted x, m."""
        out: FloatArray = self.xyz[0]
        return out

    @property
    def ys(self) -> FloatArray:
        """Sorted y, m."""
        out: FloatArray = self.xyz[1]
        return out

    @property
    def zs(self) -> FloatArray:
        """Sorted z, m."""
        out: FloatArray = self.xyz[2]
        return out

    def blocks(self) -> Iterator[PairBlock]:
        """Yield the pairs closer than ``r_cut_m`` block by block (deterministic order)."""
        if self.pairs is not None:  # kdtree fallback: one block holding every pair
            if self.pairs.size:
                yield self._finish(self.pairs[0], self.pairs[1], 0, self.n)
            return
        n, a = self.n, 0
        width = min(n, 2048)
        while a < n:
            b = min(n, a + width)
            blk, candidates = self._block(a, b)
            if blk is not None:
                yield blk
            # aim the next block at ~block_candidates candidate pairs (all kept in cache)
            per_vehicle = max(candidates / (b - a), 1e-3)
            width = int(min(max(self.block_candidates / per_vehicle, 256.0), 16384.0))
            a = b

    def _runs(self, a: int, b: int) -> tuple[IntArray, IntArray]:
        """First sorted index and length (5, b - a) of each vehicle's 5 candidate runs.

        Works in key space: a vehicle sits at ``key + fraction of its z bin``, a column
        offset is a fixed key offset, and a z window of half-height w (in bins) covers the
        keys ``floor(pos + offset - w) .. floor(pos + offset + w)``.
        """
        s = self.z_bins
        nb = b - a
        # the same float operations as the keys were made with, so floors agree exactly
        f = self.xyz[:, a:b] - self.origin_m[:, None]
        f *= self.scale[:, None]
        f -= np.floor(f)  # position inside the cell: x, y in units of r_cut, z in bins
        pos = f[2] + self.keys[a:b]  # key-space position: key + fraction of the z bin
        rc = 1.0 + 1e-7  # windows a hair wide (units of r_cut); the exact cut is on |q_ij|
        # squared distance (units of r_cut^2) to the columns (0,+1), (+1,-1), (+1,0), (+1,+1):
        # rows of _TO_COLUMNS @ [(1 - fx)^2, (1 - fy)^2, fy^2]
        g = np.empty((3, nb))
        np.subtract(1.0, f[:2], out=g[:2])
        g[2] = f[1]
        g *= g
        t = _TO_COLUMNS @ g
        np.subtract(rc * rc, t, out=t)
        w = np.sqrt(np.abs(t))
        np.copysign(w, t, out=w)  # negative: column out of reach, its run comes out empty
        w *= s  # half-height of the z window in bins
        ny, nz = self.ny, self.nz
        offset = np.array([1.0, ny - 1.0, ny, ny + 1.0])[:, None] * nz
        at = pos + offset
        lo = np.empty((5, nb), dtype=np.intp)
        hi = np.empty((5, nb), dtype=np.intp)
        lo[1:] = at - w  # floor: key positions are > 0
        at += w
        hi[1:] = at
        hi[0] = pos + rc * s  # own column: up to r_cut above, vehicles after this one only
        hi += 1
        np.take(self.start, lo[1:], out=lo[1:], mode="clip")
        np.take(self.start, hi, out=hi, mode="clip")
        lo[0] = np.arange(a + 1, b + 1, dtype=np.intp)
        hi -= lo
        np.maximum(hi, 0, out=hi)
        return lo, hi

    def _block(self, a: int, b: int) -> tuple[PairBlock | None, int]:
        lo, cnt = self._runs(a, b)
        lo_f, cnt_f = lo.ravel(), cnt.ravel()
        vehicle = np.tile(np.arange(a, b, dtype=np.intp), 5)
        # expand the runs slot by slot: the k-th vehicle of every run at least k + 1 long
        # (cheaper than np.repeat over 5 short runs per vehicle)
        live = np.flatnonzero(cnt_f > 0)
        left = _gather(cnt_f, live)
        total = int(left.sum())
        if total == 0:
            return None, 0
        j = np.empty(total, dtype=np.intp)
        i = np.empty(total, dtype=np.intp)
        np.take(lo_f, live, out=j[: live.size], mode="clip")
        np.take(vehicle, live, out=i[: live.size], mode="clip")
        at, k = live.size, 1
        while at < total:
            more = np.flatnonzero(left > k)
            live, left = _gather(live, more), _gather(left, more)
            end = at + live.size
            np.take(lo_f, live, out=j[at:end], mode="clip")
            j[at:end] += k
            np.take(vehicle, live, out=i[at:end], mode="clip")
            at, k = end, k + 1
        dx = _gather(self.xs, i)
        dx -= _gather(self.xs, j)
        dy = _gather(self.ys, i)
        dy -= _gather(self.ys, j)
        dz = _gather(self.zs, i)
        dz -= _gather(self.zs, j)
        r2 = dx * dx
        r2 += dy * dy
        r2 += dz * dz
        keep = np.flatnonzero(r2 < self.r_cut_m * self.r_cut_m)
        if keep.size == 0:
            return None, total
        jk = _gather(j, keep)
        blk = PairBlock(
            i=_gather(i, keep),
            j=jk,
            dx=_gather(dx, keep),
            dy=_gather(dy, keep),
            dz=_gather(dz, keep),
            r2=_gather(r2, keep),
            lo=a,
            hi=b,
            top=int(jk.max()) + 1,
        )
        return blk, total

    def _finish(self, i: IntArray, j: IntArray, lo: int, hi: int) -> PairBlock:
        dx = self.xs[i] - self.xs[j]
        dy = self.ys[i] - self.ys[j]
        dz = self.zs[i] - self.zs[j]
        r2 = dx * dx + dy * dy + dz * dz
        keep = np.flatnonzero(r2 < self.r_cut_m * self.r_cut_m)
        return PairBlock(
            i[keep], j[keep], dx[keep], dy[keep], dz[keep], r2[keep], lo, hi, max(hi, 1)
        )


def _compress_axis(idx: IntArray) -> tuple[IntArray, int]:
    """Ranks of occupied slabs, consecutive slabs kept adjacent and gaps kept as gaps."""
    occupied, inverse = np.unique(idx, return_inverse=True)
    step = np.where(np.diff(occupied) == 1, 1, 2)
    rank = np.concatenate(([0], np.cumsum(step))).astype(np.intp)
    return rank[inverse.reshape(-1)], int(rank[-1]) + 1


def build_cell_list(
    q_m: npt.ArrayLike,
    r_cut_m: float,
    *,
    z_bins: int = Z_BINS,
    block_candidates: int = BLOCK_CANDIDATES,
    max_cells: int | None = None,
    kdtree_below: int = KDTREE_BELOW,
) -> CellList:
    """Sort vehicles into a cell list for pair searches within ``r_cut_m``.

    Parameters
    ----------
    q_m : array_like, shape (N, 3)
        Positions, m (finite).
    r_cut_m : float
        Cutoff distance, m (> 0). Pairs with ``|q_i - q_j| < r_cut_m`` are found.
    z_bins : int
        z bins per cell height (>= 1).
    block_candidates : int
        Candidate pairs per block (a target).
    max_cells : int, optional
        Largest dense table allowed before compressing empty slabs or falling back to
        cKDTree (default ``4 * z_bins * N + 4096``).
    kdtree_below : int
        Use cKDTree's pair search (same pairs) for fewer vehicles than this.

    Returns
    -------
    CellList
    """
    q = np.asarray(q_m, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError("positions must be finite")
    if not r_cut_m > 0.0:
        raise ValueError(f"cutoff must be > 0, got {r_cut_m}")
    n = q.shape[0]
    s = int(z_bins)
    r_cut = float(r_cut_m)
    # cells a hair larger than the cutoff: rounding in (q - origin) * scale can then never
    # put two vehicles closer than r_cut two cells apart
    h = r_cut * (1.0 + 1e-9)
    hz = h / s
    if 2 <= n < kdtree_below:
        return _kdtree_cell_list(q, r_cut, s)
    qt = np.ascontiguousarray(q.T)
    if n < 2:
        ident = np.arange(n, dtype=np.intp)
        none = np.zeros((2, 0), dtype=np.intp)
        zero = np.zeros(3)
        return CellList(r_cut, ident, qt, ident, ident, zero, zero, 1, 1, s, 1, none)
    # grid origin: column 0 at the lowest x, row 1 at the lowest y (room for the row below),
    # z bin s + 1 at the lowest z (room for windows reaching r_cut below it)
    origin = qt.min(axis=1) - np.array([0.0, h, (s + 1) * hz])
    scale = np.array([1.0 / h, 1.0 / h, 1.0 / hz])
    cell = (qt - origin[:, None]) * scale[:, None]
    idx = cell.astype(np.intp)  # floor: the arguments are >= 0
    ix, iy, iz = idx[0], idx[1], idx[2]
    limit = max_cells if max_cells is not None else 4 * s * n + 4096
    nx, ny, nz = int(ix.max()) + 2, int(iy.max()) + 2, int(iz.max()) + s + 3
    if nx * ny * nz > limit:
        ix, nx = _compress_axis(ix)
        nx += 1
    if nx * ny * nz > limit:
        iy, ny = _compress_axis(iy)
        iy += 1
        ny += 2
    if nx * ny * nz > limit:
        return _kdtree_cell_list(q, r_cut, s)
    key = ix * ny
    key += iy
    key *= nz
    key += iz
    # ties broken by index, so the order does not depend on the sort algorithm numpy picks:
    # a stable radix sort while keys fit 16 bits (3x faster), else unique composite keys
    order: IntArray
    if nx * ny * nz <= 65536:
        order = np.argsort(key.astype(np.uint16), kind="stable")
    else:
        order = np.argsort(key * n + np.arange(n, dtype=np.intp))
    xyz = np.take(qt, order, axis=1, mode="clip")
    ncell = nx * ny * nz
    ks = _gather(key, order)
    start = np.zeros(ncell + 1, dtype=np.intp)
    np.cumsum(np.bincount(ks, minlength=ncell), out=start[1:])
    return CellList(r_cut, order, xyz, ks, start, origin, scale, ny, nz, s, block_candidates)


def _kdtree_cell_list(q: FloatArray, r_cut_m: float, z_bins: int) -> CellList:
    # a hair wider than the cutoff (cKDTree rounds its distances its own way); exact cut later
    pairs = cKDTree(q).query_pairs(r_cut_m * (1.0 + 1e-9), output_type="ndarray").astype(np.intp)
    n = q.shape[0]
    ident = np.arange(n, dtype=np.intp)
    qt = np.ascontiguousarray(q.T)
    zero = np.zeros(3)
    return CellList(
        r_cut_m, ident, qt, ident, ident, zero, zero, 1, 1, z_bins, 1,
        pairs.T.copy(),
    )  # fmt: skip


def pairs_within(
    q_m: npt.ArrayLike, r_cut_m: float
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """Every pair closer than ``r_cut_m``, in the caller's indices.

    Returns
    -------
    i, j : ndarray of int, shape (P,)
        Vehicle indices, each unordered pair once (``i != j``, no order implied).
    dq_m : ndarray, shape (P, 3)
        ``q_i - q_j``, m.
    r2_m2 : ndarray, shape (P,)
        ``|q_i - q_j|^2``, m^2.
    """
    cells = build_cell_list(q_m, r_cut_m)
    blocks = list(cells.blocks())
    if not blocks:
        z_i: IntArray = np.zeros(0, dtype=np.intp)
        return z_i, z_i.copy(), np.zeros((0, 3)), np.zeros(0)
    i = cells.order[np.concatenate([b.i for b in blocks])]
    j = cells.order[np.concatenate([b.j for b in blocks])]
    dq = np.column_stack(
        [np.concatenate([getattr(b, c) for b in blocks]) for c in ("dx", "dy", "dz")]
    )
    r2 = np.concatenate([b.r2 for b in blocks])
    return i, j, dq, r2
