"""The APF control law of the paper (eq. control_law), as design.md section 2 corrects it.

    u_i = - sum_j phi(||q_ij||_s) q_ij / sqrt(1 + eps |q_ij|^2)   (true sigma-norm gradient)
          + sum_n phi_b(d_in) A_n / |A_n|                         (pushes inward; phi_b <= 0)
          - K (p_i - v_hat)

phi <= 0, so the pair term pushes i away from j. Pairs with ``|q_ij| >= r*`` have
``||q_ij||_s >= d_hat`` and contribute exactly 0, so the pair sum runs over a cell list in
O(N): from :data:`SMALL_N` vehicles on, a compiled one (protocols.control.apf_kernel, numba,
imported on first use), else all pairs densely; ``method="cells"`` keeps the numpy cell list
of protocols.control.neighbours (also the kernel's fallback on layouts too sparse for its
table). :func:`acceleration_for` (one vehicle, what an executor flies) runs on Python floats
for the few neighbours an executor has. ``gradient="printed"`` replaces the unit-less
gradient by the paper's printed ``q_hat = q / (sqrt(1 + eps |q|^2) - 1)``; it is kept only to
show that with it the energy balance dH/dt = -K sum |dv|^2 fails (tests/protocols/test_energy.py).
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from typing import Literal, cast

import numpy as np
import numpy.typing as npt

from protocols.control.neighbours import build_cell_list
from protocols.control.potentials import Gradient, pair_weight, wall_acceleration
from protocols.document.link import FloatArray, Link

SMALL_N = 32
"""Below this many vehicles all pairs are evaluated densely with numpy (the small fleets of
the demo and the monitor then never import numba); from it on the compiled kernel."""

Method = Literal["auto", "kernel", "cells", "all"]
_METHODS = ("auto", "kernel", "cells", "all")


def _kernel_max_cells(n: int) -> float:
    """Largest cell table the kernel may allocate for n vehicles (4 bytes a cell); a tube
    at link densities needs ~2 cells a vehicle, sparse layouts get their x slabs ranked."""
    return 8.0 * n + 4096.0


def _states(q_m: npt.ArrayLike, p_mps: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    q = np.asarray(q_m, dtype=np.float64)
    p = np.asarray(p_mps, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or p.shape != q.shape:
        raise ValueError(f"q and p must both have shape (N, 3), got {q.shape} and {p.shape}")
    return q, p


def pair_acceleration(
    q_m: npt.ArrayLike, link: Link, *, gradient: Gradient = "true", method: Method = "auto"
) -> FloatArray:
    """Pair term ``-sum_j phi(||q_ij||_s) grad||q_ij||_s`` of the law, shape (N, 3), m/s^2.

    ``method``: ``"kernel"`` (protocols.control.apf_kernel: compiled, O(N)), ``"cells"``
    (protocols.control.neighbours: numpy, O(N); cKDTree pairs below its KDTREE_BELOW
    vehicles, a cell list above), ``"all"`` (every pair, O(N^2) memory) or ``"auto"`` (all
    pairs below :data:`SMALL_N` vehicles, else ``"kernel"``, or ``"cells"`` without numba).
    """
    q = np.asarray(q_m, dtype=np.float64)
    chosen = _choose(method, q.shape[0])
    if chosen == "all":
        return _pair_all(q, link, gradient)
    if chosen == "kernel":
        u = _kernel(q, q, link, gradient, with_rest=False)
        if u is not None:
            return u
    return _pair_cells(q, link, gradient)


def kernel_available() -> bool:
    """Whether the compiled kernel can run: numba is in the ``sim`` and ``ground`` extras, not
    in the aircraft's install (an executor evaluates the law for one vehicle, on floats)."""
    return importlib.util.find_spec("numba") is not None


def _choose(method: str, n: int) -> Method:
    if method == "auto":
        if n < SMALL_N:
            return "all"
        return "kernel" if kernel_available() else "cells"
    if method == "kernel" and not kernel_available():
        raise ValueError("method='kernel' needs numba: pip install 'skylane[sim]'")
    if method in ("kernel", "cells", "all"):
        return cast(Method, method)
    raise ValueError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")


def _kernel(
    q: FloatArray, p: FloatArray, link: Link, gradient: Gradient, *, with_rest: bool
) -> FloatArray | None:
    """The compiled law (or its pair term); None where its cell table was refused or a state
    is not finite (the numpy paths then say what is wrong, or propagate NaN, as before)."""
    if gradient not in ("true", "printed"):
        raise ValueError(f"gradient must be 'true' or 'printed', got {gradient!r}")
    from protocols.control import apf_kernel  # numba: imported only where the kernel runs

    return apf_kernel.law(
        np.ascontiguousarray(q),
        np.ascontiguousarray(p),
        link,
        printed=gradient == "printed",
        with_rest=with_rest,
        max_cells=_kernel_max_cells(q.shape[0]),
    )


def _pair_cells(q: FloatArray, link: Link, gradient: Gradient) -> FloatArray:
    """The pair term over the numpy cell list of protocols.control.neighbours."""
    n = q.shape[0]
    cells = build_cell_list(q, link.r_star_m)
    acc = np.zeros((3, n))
    for blk in cells.blocks():
        w = pair_weight(blk.r2, link, gradient)
        i, j = blk.i - blk.lo, blk.j - blk.lo
        width = blk.top - blk.lo
        window = acc[:, blk.lo : blk.top]
        for k, dk in enumerate((blk.dx, blk.dy, blk.dz)):
            f = w * dk  # force on i is -f, on j +f (each pair found once)
            window[k] += np.bincount(j, weights=f, minlength=width)
            window[k] -= np.bincount(i, weights=f, minlength=width)
    u = np.empty((n, 3))
    columns = u.T  # fill u's columns through its transpose: the cheapest unsort measured
    for k in range(3):
        columns[k][cells.order] = acc[k]
    return u


def _pair_all(q: FloatArray, link: Link, gradient: Gradient) -> FloatArray:
    d = q[:, None, :] - q[None, :, :]
    r2 = np.einsum("ijk,ijk->ij", d, d)
    w = pair_weight(r2, link, gradient)
    np.fill_diagonal(w, 0.0)
    out: FloatArray = -np.einsum("ij,ijk->ik", w, d)
    return out


def acceleration(
    q_m: npt.ArrayLike,
    p_mps: npt.ArrayLike,
    link: Link,
    *,
    gradient: Gradient = "true",
    method: Method = "auto",
) -> FloatArray:
    """The law's acceleration command for every vehicle in the link frame.

    Parameters
    ----------
    q_m : array_like, shape (N, 3)
        Positions in the link frame, m.
    p_mps : array_like, shape (N, 3)
        Velocities in the link frame, m/s.
    link : Link
        The link's protocol (d_hat, eps, walls, d_hat_b, K, v_hat).
    gradient : {"true", "printed"}
        Pair-term direction: the sigma-norm's gradient (default) or the paper's printed
        ``q_hat`` (only to show that it breaks the energy balance).

    method : {"auto", "kernel", "cells", "all"}
        How the pair term is evaluated (see :func:`pair_acceleration`); ``"kernel"`` (the
        default from :data:`SMALL_N` vehicles on) evaluates the whole law compiled.

    Returns
    -------
    ndarray, shape (N, 3)
        u_i, m/s^2. Cost O(N) (cell list at cutoff r*).
    """
    q, p = _states(q_m, p_mps)
    chosen = _choose(method, q.shape[0])
    if chosen == "kernel":
        u = _kernel(q, p, link, gradient, with_rest=True)
        if u is not None:
            return u
        chosen = "cells"  # the table was refused: the numpy cell list compresses or falls back
    return _law(pair_acceleration(q, link, gradient=gradient, method=chosen), q, p, link)


def acceleration_all_pairs(
    q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link, *, gradient: Gradient = "true"
) -> FloatArray:
    """Reference evaluation of :func:`acceleration` over every pair (O(N^2) time and memory)."""
    q, p = _states(q_m, p_mps)
    return _law(_pair_all(q, link, gradient), q, p, link)


def acceleration_for(
    q_m: npt.ArrayLike,
    p_mps: npt.ArrayLike,
    q_neighbours_m: npt.ArrayLike,
    link: Link,
    *,
    gradient: Gradient = "true",
) -> FloatArray:
    """The law for one vehicle given its neighbours' positions (what an executor flies).

    Parameters
    ----------
    q_m, p_mps : array_like, shape (3,)
        Own position (m) and velocity (m/s) in the link frame.
    q_neighbours_m : array_like, shape (k, 3)
        Positions of the other vehicles it senses, m (any k >= 0; those at or beyond r*
        contribute 0; an entry equal to ``q_m`` contributes 0). Given all three as tuples of
        floats (an executor's step) and up to :data:`FEW_NEIGHBOURS`, no array is made on
        the way in: the same float evaluation, the same u.
    link : Link

    Returns
    -------
    ndarray, shape (3,)
        u, m/s^2.
    """
    if (
        isinstance(q_m, tuple)
        and isinstance(p_mps, tuple)
        and isinstance(q_neighbours_m, tuple)
        and len(q_neighbours_m) <= FEW_NEIGHBOURS
        and len(q_m) == len(p_mps) == 3
    ):  # an executor's step: floats in, no array to make (each costs about a microsecond)
        return _one_vehicle(q_m, p_mps, q_neighbours_m, link, gradient)
    q = np.asarray(q_m, dtype=np.float64).reshape(3)
    p = np.asarray(p_mps, dtype=np.float64).reshape(3)
    nb = np.asarray(q_neighbours_m, dtype=np.float64).reshape(-1, 3)
    if nb.shape[0] <= FEW_NEIGHBOURS:
        return _one_vehicle(q.tolist(), p.tolist(), nb.tolist(), link, gradient)
    d = q - nb
    w = pair_weight(np.einsum("ik,ik->i", d, d), link, gradient)
    return _law(-(w @ d), q, p, link)


FEW_NEIGHBOURS = 16
"""Up to this many neighbours :func:`acceleration_for` runs on Python floats: numpy's per-call
cost is most of an executor step there (measured 44 us per call with 4 neighbours, ~4x the
float version)."""


def _one_vehicle(
    q: Sequence[float],
    p: Sequence[float],
    nb: Sequence[Sequence[float]],
    link: Link,
    gradient: Gradient,
) -> FloatArray:
    """The law of :func:`acceleration_for` on Python floats (NaN propagates as in numpy)."""
    if gradient not in ("true", "printed"):
        raise ValueError(f"gradient must be 'true' or 'printed', got {gradient!r}")
    printed = gradient == "printed"
    eps, d_hat = link.eps, link.d_hat_m
    qx, qy, qz = (float(v) for v in q)
    ux = uy = uz = 0.0
    for x, y, z in nb:
        dx, dy, dz = qx - x, qy - y, qz - z
        r2 = dx * dx + dy * dy + dz * dz
        s = math.sqrt(1.0 + eps * r2)
        sigma = r2 / (s + 1.0)  # the sigma-norm without cancellation (as pair_weight)
        if sigma >= d_hat:
            continue  # phi = 0 at and beyond r* (a NaN goes on, and makes u NaN)
        phi = math.tanh(sigma - d_hat)
        den = eps * sigma if printed else s
        w = phi / den if den > 0.0 or den != den else 0.0
        ux -= w * dx
        uy -= w * dy
        uz -= w * dz
    # the walls' unit normals and offsets as Link.wall_unit_normals / wall_offsets_m give
    # them, bit for bit (np.linalg.norm over a row sums left to right), without their arrays
    for (ax, ay, az), b_m in zip(link.walls.A.tolist(), link.walls.b_m.tolist(), strict=True):
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        nx, ny, nz = ax / norm, ay / norm, az / norm
        x = b_m / norm - (qx * nx + qy * ny + qz * nz) - link.d_hat_b_m  # d_in - d_hat_b
        if x < 0.0 or x != x:
            t = math.tanh(x)
            ux += t * nx
            uy += t * ny
            uz += t * nz
    vx, vy, vz = link.v_hat_mps.tolist()
    px, py, pz = (float(v) for v in p)
    k = link.K_per_s
    return np.array([ux - k * (px - vx), uy - k * (py - vy), uz - k * (pz - vz)])


def _law(pair_u: FloatArray, q: FloatArray, p: FloatArray, link: Link) -> FloatArray:
    """u = the pair term ``pair_u`` + the walls' push - K (p - v_hat), m/s^2 (design.md 2)."""
    u: FloatArray = pair_u + wall_acceleration(q, link)
    u -= link.K_per_s * (p - link.v_hat_mps)
    return u
