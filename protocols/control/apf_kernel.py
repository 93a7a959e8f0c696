"""The APF law (design.md section 2) compiled with numba: one O(N) pass over a cell list.

Imported lazily by protocols.control.apf on the first call that needs it, so that a command
which never evaluates the law on many vehicles never imports numba. The law is the one of
protocols.control.apf (same cutoff r*, same pair weight, walls and damping); only the order
of the sums differs, so results agree with ``acceleration_all_pairs`` to rounding (the tests
hold them to 1e-12 m/s^2 against a plain numpy reference).

The method:

- cubic cells of side ``h`` a hair larger than the cutoff (so that rounding in the cell
  index can never put two vehicles closer than the cutoff two cells apart), a counting sort
  by cell key ``(ix * ny + iy) * nz + iz`` (O(N + cells)), the table padded by one empty
  row in y and layer in z on each side so that no neighbour lookup leaves it;
- each pair once (Newton's third law): a vehicle meets the later vehicles of its own cell
  and the cell above it (one run of the sorted order) and the three cells ``z - 1 .. z + 1``
  of the columns ``(0, +1)``, ``(+1, -1)``, ``(+1, 0)``, ``(+1, +1)`` (one run each); the
  candidates closer than the cutoff are kept without a branch, then the pair term (sqrt,
  expm1, one division) runs on those only;
- walls and damping in the caller's order, adding the pair term through the sort's ranks.
- when the dense table would exceed ``max_cells``, occupied x slabs are ranked with numpy
  (:func:`_ranked_slabs`; numpy's sort here keeps numba's compile time short) and the kernel
  runs on those; if the table is still too large it says so and the caller uses the numpy
  cell list of protocols.control.neighbours instead.

Purity: no I/O and no clock of ours. numba caches the compiled code (``cache=True``) in
``__pycache__`` beside this file, or where ``NUMBA_CACHE_DIR`` says, or in the user's cache
directory when the package is installed read-only; if no cache location is writable at all
the kernel is compiled without a cache (it then compiles on the first call of each process).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import numba
import numpy as np
import numpy.typing as npt

from protocols.document.link import FloatArray, Link

_F = TypeVar("_F", bound=Callable[..., Any])
IntArray = npt.NDArray[np.int64]

DONE, REFUSED, NOT_FINITE = 0, 1, 2
"""What the kernel returns: u filled; its cell table too large; a NaN or infinite state."""

CELL_MARGIN = 1e-9
"""Cells are ``(1 + CELL_MARGIN)`` times the cutoff (plus a few ulps of the coordinates)."""


def _compiled(fn: _F) -> _F:
    """``numba.njit`` with an on-disk cache where one can be written, without one otherwise."""
    options: dict[str, Any] = {"nogil": True, "boundscheck": False, "error_model": "numpy"}
    try:
        out: _F = numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        out = numba.njit(cache=False, **options)(fn)
    return out


@_compiled
def _law(
    q: FloatArray,
    p: FloatArray,
    r_cut: float,
    eps: float,
    d_hat: float,
    printed: bool,
    unit: FloatArray,
    offsets: FloatArray,
    d_hat_b: float,
    k_per_s: float,
    v_hat: FloatArray,
    with_rest: bool,
    slab: IntArray,
    nx_slabs: int,
    max_cells: float,
    u: FloatArray,
) -> int:
    """Fill ``u`` (N, 3) with the law (``with_rest``) or its pair term only; return
    :data:`DONE`, or :data:`REFUSED` (table too large) or :data:`NOT_FINITE` (u not filled).

    ``unit`` (m, 3) and ``offsets`` (m,) are the walls' unit outward normals and offsets.
    ``slab`` (N,) with ``nx_slabs``: x slab indices in ``0 .. nx_slabs - 2`` (ranked by
    :func:`_ranked_slabs`), or empty: the kernel makes the dense ones.
    """
    n = q.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    big = 0.0
    for k in range(3):
        lo[k] = q[0, k]
        hi[k] = q[0, k]
    finite = 0.0
    for i in range(n):
        for k in range(3):
            v = q[i, k]
            lo[k] = min(lo[k], v)
            hi[k] = max(hi[k], v)
            big = max(big, abs(v))
            finite += (v - v) + (p[i, k] - p[i, k])  # NaN from any NaN or infinity
    if finite != 0.0:
        return NOT_FINITE
    # ~8 ulps of the largest coordinate on top of the relative margin: rounding in
    # (v - origin) * inv_h then never moves a vehicle by a whole cell's worth
    h = r_cut * (1.0 + CELL_MARGIN) + 2e-15 * big
    inv_h = 1.0 / h
    ox, oy, oz = lo[0], lo[1] - h, lo[2] - h  # room for the row and the layer below
    # and for those above the highest cell (>= 1: the cell indices below are clamped to 1)
    ny = max(int((hi[1] - oy) * inv_h), 1) + 2
    nz = max(int((hi[2] - oz) * inv_h), 1) + 2
    span_x = (hi[0] - ox) * inv_h + 2.0
    if slab.size == n:  # x slabs ranked by the caller (a sparse layout)
        cx = slab
        nx = nx_slabs
    elif span_x * ny * nz <= max_cells:
        cx = np.empty(n, dtype=np.int64)
        for i in range(n):
            cx[i] = int((q[i, 0] - ox) * inv_h)  # floor: the arguments are >= 0
        nx = int(span_x)
    else:
        return REFUSED
    if float(nx) * ny * nz > max_cells:
        return REFUSED
    nyz = ny * nz
    ncell = nx * nyz
    key = np.empty(n, dtype=np.int32)  # int32 (cells <= max_cells): less memory traffic
    start = np.zeros(ncell + 1, dtype=np.int32)  # int32: half the table's cache footprint
    for i in range(n):
        iy = max(int((q[i, 1] - oy) * inv_h), 1)  # the same floats as ny and nz were made of
        iz = max(int((q[i, 2] - oz) * inv_h), 1)
        c = cx[i] * nyz + iy * nz + iz
        key[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]  # start[c]: first sorted vehicle of cell c
    fill = start[:-1].copy()
    walls = unit.shape[0]
    qs = np.empty((n, 3))  # sorted positions, interleaved: one cache line per candidate
    keys = np.empty(n, dtype=np.int32)
    rank = np.empty(n, dtype=np.int32)  # rank[i]: sorted place of the caller's vehicle i
    for i in range(n):  # stable: ties keep the caller's order
        c = key[i]
        a = fill[c]
        fill[c] = a + 1
        rank[i] = a
        qs[a, 0] = q[i, 0]
        qs[a, 1] = q[i, 1]
        qs[a, 2] = q[i, 2]
        keys[a] = c
        ux = 0.0
        uy = 0.0
        uz = 0.0
        if with_rest:
            for wall in range(walls):
                x = offsets[wall] - d_hat_b
                x -= q[i, 0] * unit[wall, 0] + q[i, 1] * unit[wall, 1] + q[i, 2] * unit[wall, 2]
                if x < 0.0:  # phi_b(d_in) = tanh(min(d_in - d_hat_b, 0)), pushing inward
                    e = math.expm1(2.0 * x)
                    t = e / (e + 2.0)  # tanh(x) for x < 0, as in the pair term
                    ux += t * unit[wall, 0]
                    uy += t * unit[wall, 1]
                    uz += t * unit[wall, 2]
            ux -= k_per_s * (p[i, 0] - v_hat[0])
            uy -= k_per_s * (p[i, 1] - v_hat[1])
            uz -= k_per_s * (p[i, 2] - v_hat[2])
        u[i, 0] = ux
        u[i, 1] = uy
        u[i, 2] = uz
    acc = np.zeros((n, 3))  # the pair term, sorted order
    offs = np.array([0, nz, nyz - nz, nyz, nyz + nz])
    near = np.empty(n, dtype=np.int32)  # one vehicle's partners closer than r_cut
    rc2 = r_cut * r_cut
    inv_eps = 1.0 / eps
    for a in range(n):
        xi, yi, zi = qs[a, 0], qs[a, 1], qs[a, 2]
        c = keys[a]
        fx = 0.0
        fy_ = 0.0
        fz = 0.0
        k = 0
        for run in range(5):
            if run == 0:  # own column: the later vehicles of this cell, then the cell above
                b0 = a + 1
                b1 = start[c + 2]
            else:  # cells z - 1 .. z + 1 of the columns (0, +1), (+1, -1), (+1, 0), (+1, +1)
                base = c + offs[run]
                b0 = start[base - 1]
                b1 = start[base + 2]
            # keep the close ones without a branch per candidate (fewer, longer runs and
            # no per-vehicle window trimming measured fastest: mispredicted branches, not
            # distance checks, are what a candidate costs)
            for b in range(b0, b1):
                dx = xi - qs[b, 0]
                dy = yi - qs[b, 1]
                dz = zi - qs[b, 2]
                near[k] = b
                k += 1 if dx * dx + dy * dy + dz * dz < rc2 else 0
        for m in range(k):  # the pair term of each close pair
            b = near[m]
            dx = xi - qs[b, 0]
            dy = yi - qs[b, 1]
            dz = zi - qs[b, 2]
            s = math.sqrt(1.0 + eps * (dx * dx + dy * dy + dz * dz))
            # sigma-norm (s - 1) / eps: its cancellation at small r costs < 1e-15 m, and phi'
            # <= 1 keeps that below 1e-15 m/s^2; one division per pair instead of three
            t = (s - 1.0) * inv_eps - d_hat
            if t >= 0.0:
                continue
            e = math.expm1(2.0 * t)  # phi = tanh(t) = e / (e + 2): a few ulps, cheaper than tanh
            if printed:  # w = phi / (s - 1), 0 for coincident vehicles; s - 1 without
                r2 = dx * dx + dy * dy + dz * dz  # cancellation: w grows like 1 / r^2
                den = eps * r2 / (s + 1.0)
                w = e / ((e + 2.0) * den) if den > 0.0 else 0.0
            else:
                w = e / ((e + 2.0) * s)
            # force on a is -w q_ab, on b +w q_ab
            fx -= w * dx
            fy_ -= w * dy
            fz -= w * dz
            acc[b, 0] += w * dx
            acc[b, 1] += w * dy
            acc[b, 2] += w * dz
        acc[a, 0] += fx
        acc[a, 1] += fy_
        acc[a, 2] += fz
    for i in range(n):
        a = rank[i]
        u[i, 0] += acc[a, 0]
        u[i, 1] += acc[a, 1]
        u[i, 2] += acc[a, 2]
    return DONE


_NO_SLABS = np.zeros(0, dtype=np.int64)


def law(
    q: FloatArray,
    p: FloatArray,
    link: Link,
    *,
    printed: bool,
    with_rest: bool,
    max_cells: float,
) -> FloatArray | None:
    """The law for states (N, 3) (C-contiguous float64); None if the cell table was refused
    even with ranked x slabs, or a state is NaN or infinite.

    ``with_rest=False`` gives the pair term only (``p`` is then not read).
    """
    unit = np.ascontiguousarray(link.wall_unit_normals, dtype=np.float64)
    offsets = np.ascontiguousarray(link.wall_offsets_m, dtype=np.float64)
    v_hat = np.ascontiguousarray(link.v_hat_mps, dtype=np.float64)
    u = np.empty(q.shape)
    n = q.shape[0]
    if n == 0:
        return u
    args = (
        q, p, float(link.r_star_m), float(link.eps), float(link.d_hat_m), bool(printed),
        unit, offsets, float(link.d_hat_b_m), float(link.K_per_s), v_hat, bool(with_rest),
    )  # fmt: skip
    done = _law(*args, _NO_SLABS, 0, float(max_cells), u)
    if done == REFUSED:
        slab, nx = _ranked_slabs(q[:, 0], float(link.r_star_m))
        done = _law(*args, slab, nx, float(max_cells), u)
    return u if done == DONE else None


def _ranked_slabs(x_m: FloatArray, r_cut_m: float) -> tuple[IntArray, int]:
    """x slab of each vehicle, occupied slabs ranked: consecutive ones stay adjacent, a gap
    becomes one empty slab (the capacity study lays independent groups far apart along x).
    Slabs are a hair wider than the cutoff plus ~8 ulps of the coordinates, as the kernel's."""
    x0 = float(x_m.min())
    h = r_cut_m * (1.0 + CELL_MARGIN) + 2e-15 * float(np.abs(x_m).max())
    idx = np.floor((x_m - x0) / h)
    occupied, inverse = np.unique(idx, return_inverse=True)
    step = np.where(np.diff(occupied) == 1.0, 1, 2)
    rank = np.concatenate(([0], np.cumsum(step))).astype(np.int64)
    out: IntArray = rank[inverse.reshape(-1)]
    return out, int(rank[-1]) + 2
