"""Sets of a link as polytopes: the tube, the set 𝒜 and junctions (pure, vectorised).

The tube is walls ∩ entrance ∩ exit, ``{q : A q <= b}``. The set 𝒜 of a link is the part of
the tube at least ``d_hat_b`` from every wall, ``{q : d_in,n(q) >= d_hat_b for all walls}``
with ``d_in,n = (b_n - A_n q) / |A_n|`` (design.md section 2, erratum 2), still bounded by the
entrance and exit. A set is called *empty* when it has no interior: the radius of the largest
ball inside it (its Chebyshev radius, one LP with scipy's HiGHS) is at most ``EMPTY_TOL_M``.
Vehicles need room, so a set that has collapsed to a plane or a line counts as empty.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocols.document.frames import link_to_link, link_to_link_affine
from protocols.document.link import FloatArray, Link
from protocols.document.lp import linprog
from protocols.errors import Problem

__all__ = [
    "EMPTY_TOL_M",
    "PARALLEL_TOL",
    "chebyshev_radius_m",
    "geometry_problems",
    "in_junction",
    "inside_A",
    "inside_tube",
    "junction_halfspaces",
    "junction_is_empty",
    "junction_problems",
    "set_A_halfspaces",
    "set_A_is_empty",
    "tube_halfspaces",
    "tube_is_empty",
]

#: A set whose largest inscribed ball has at most this radius (m) has no room: empty.
EMPTY_TOL_M = 1e-6
#: |A_n . v_hat| <= PARALLEL_TOL |A_n| |v_hat| counts as v_hat parallel to wall n.
PARALLEL_TOL = 1e-9
# Caps the LP radius so unbounded (e.g. infinitely long) sets still give a finite optimum.
_RADIUS_CAP_M = 1e7

BoolArray = np.ndarray[Any, np.dtype[np.bool_]]


def tube_halfspaces(link: Link) -> tuple[FloatArray, FloatArray]:
    """(A, b) of the tube walls ∩ entrance ∩ exit, ``A q <= b``."""
    A = np.vstack([link.walls.A, link.entrance.A, link.exit.A])
    b = np.concatenate([link.walls.b_m, link.entrance.b_m, link.exit.b_m])
    return A, b


def set_A_halfspaces(link: Link) -> tuple[FloatArray, FloatArray]:
    """(A, b) of 𝒜: every wall moved inward by ``d_hat_b``, entrance and exit unchanged."""
    A = np.vstack([link.walls.A, link.entrance.A, link.exit.A])
    b = np.concatenate(
        [
            link.walls.b_m - link.d_hat_b_m * link.walls.norms,
            link.entrance.b_m,
            link.exit.b_m,
        ]
    )
    return A, b


def _inside(q_m: Any, A: FloatArray, b: FloatArray) -> BoolArray:
    q = np.atleast_2d(np.asarray(q_m, dtype=np.float64))
    inside: BoolArray = np.all(q @ A.T <= b, axis=1)
    return inside


def inside_tube(q_m: Any, link: Link) -> BoolArray:
    """Whether each position (N, 3), link frame, m, is in the closed tube; bool (N,)."""
    return _inside(q_m, *tube_halfspaces(link))


def inside_A(q_m: Any, link: Link) -> BoolArray:
    """Whether each position (N, 3), link frame, m, is in the closed set 𝒜; bool (N,)."""
    return _inside(q_m, *set_A_halfspaces(link))


def in_junction(q_m: Any, link1: Link, link2: Link) -> BoolArray:
    """Whether each position (N, 3), given in ``link1``'s frame, is in 𝒜1 ∩ 𝒜2; bool (N,)."""
    q = np.atleast_2d(np.asarray(q_m, dtype=np.float64))
    inside: BoolArray = inside_A(q, link1) & inside_A(link_to_link(q, link1, link2), link2)
    return inside


def junction_halfspaces(link1: Link, link2: Link) -> tuple[FloatArray, FloatArray]:
    """(A, b) of 𝒜1 ∩ 𝒜2 in ``link1``'s frame (𝒜2 carried over by the exact affine map)."""
    A1, b1 = set_A_halfspaces(link1)
    A2, b2 = set_A_halfspaces(link2)
    rot, t = link_to_link_affine(link1, link2)
    # A2 (R q + t) <= b2  <=>  (A2 R) q <= b2 - A2 t
    return np.vstack([A1, A2 @ rot]), np.concatenate([b1, b2 - A2 @ t])


def chebyshev_radius_m(
    A: FloatArray,
    b: FloatArray,
    A_eq: FloatArray | None = None,
    b_eq: FloatArray | None = None,
) -> float:
    """Radius of the largest ball in ``{q : A q <= b, A_eq q = b_eq}``.

    With equality rows the ball lives in their plane (or line): each inequality is measured
    with the part of its normal that lies in that plane. Returns ``-inf`` when the set is
    empty, a negative or zero value when it has no interior, at most 1e7 m when unbounded.
    """
    A = np.asarray(A, dtype=np.float64)
    if A_eq is not None and len(A_eq):
        # Project the normals onto the null space of the equality rows.
        _, s, vt = np.linalg.svd(A_eq)
        rank = int(np.sum(s > 1e-12 * s.max()))
        basis = vt[rank:]
        weights = np.linalg.norm(A @ basis.T, axis=1) if len(basis) else np.zeros(len(A))
    else:
        weights = np.linalg.norm(A, axis=1)
    c = np.zeros(4)
    c[3] = -1.0  # maximise r
    res = linprog(
        c,
        A_ub=np.column_stack([A, weights]),
        b_ub=b,
        A_eq=None if A_eq is None else np.column_stack([A_eq, np.zeros(len(A_eq))]),
        b_eq=b_eq,
        bounds=[(None, None)] * 3 + [(-_RADIUS_CAP_M, _RADIUS_CAP_M)],
        method="highs",
    )
    if res.status == 2:
        return float("-inf")
    if res.status != 0:  # pragma: no cover - HiGHS does not fail on these tiny problems
        raise RuntimeError(f"linprog failed: {res.message}")
    return float(-res.fun)


def tube_is_empty(link: Link) -> bool:
    """True if walls ∩ entrance ∩ exit has no interior."""
    return chebyshev_radius_m(*tube_halfspaces(link)) <= EMPTY_TOL_M


def set_A_is_empty(link: Link) -> bool:
    """True if 𝒜 (the tube at least ``d_hat_b`` from every wall) has no interior."""
    return chebyshev_radius_m(*set_A_halfspaces(link)) <= EMPTY_TOL_M


def junction_is_empty(link1: Link, link2: Link) -> bool:
    """True if 𝒜1 ∩ 𝒜2 has no interior (no room to be in both links at once)."""
    return chebyshev_radius_m(*junction_halfspaces(link1, link2)) <= EMPTY_TOL_M


def _wall_clearance_m(link: Link) -> float:
    """Largest distance to the nearest wall reached anywhere in the tube (one LP)."""
    A, b = tube_halfspaces(link)
    m = len(link.walls.b_m)
    weights = np.concatenate([link.walls.norms, np.zeros(len(b) - m)])
    res = linprog(
        [0.0, 0.0, 0.0, -1.0],
        A_ub=np.column_stack([A, weights]),
        b_ub=b,
        bounds=[(None, None)] * 3 + [(None, _RADIUS_CAP_M)],
        method="highs",
    )
    return float(-res.fun) if res.status == 0 else float("-inf")


def _unbounded_direction(A: FloatArray) -> FloatArray | None:
    """A direction d != 0 with A d <= 0 (a ray the set never leaves), or None if bounded."""
    unit = A / np.linalg.norm(A, axis=1)[:, None]
    # Bounded iff the unit normals span R^3 and 0 is a strictly positive combination of them.
    if np.linalg.matrix_rank(unit) == 3:
        res = linprog(
            np.zeros(len(unit)),
            A_eq=unit.T,
            b_eq=np.zeros(3),
            bounds=[(1.0, None)] * len(unit),
            method="highs",
        )
        if res.status == 0:
            return None
    # Find the ray: maximise how far it stays strictly inside, within a unit box.
    res = linprog(
        np.sum(unit, axis=0),
        A_ub=unit,
        b_ub=np.zeros(len(unit)),
        bounds=[(-1.0, 1.0)] * 3,
        method="highs",
    )
    d = np.asarray(res.x, dtype=np.float64)
    if np.linalg.norm(d) < 1e-9:
        # Only a null direction of a rank-deficient set of normals.
        _, _, vt = np.linalg.svd(unit)
        d = vt[-1]
    ray: FloatArray = d / np.linalg.norm(d)
    return ray


def _fmt(v: FloatArray) -> str:
    return "(" + ", ".join(f"{x + 0.0:.3g}" for x in v) + ")"  # + 0.0: no "-0"


def _opposed_walls(link: Link) -> tuple[int, int] | None:
    """A pair of opposite walls (anti-parallel normals) that leave no room between them."""
    n, o = link.wall_unit_normals, link.wall_offsets_m
    for i in range(len(o)):
        for j in range(i + 1, len(o)):
            if np.allclose(n[i], -n[j], atol=1e-12) and o[i] + o[j] <= EMPTY_TOL_M:
                return i, j
    return None


def _face_problems(link: Link, name: str) -> list[Problem]:
    A, b = tube_halfspaces(link)
    m = len(link.walls.b_m)
    start = m if name == "entrance" else m + len(link.entrance.b_m)
    faces = link.entrance if name == "entrance" else link.exit
    v = link.v_hat_mps
    speed = float(np.linalg.norm(v))
    problems = []
    for i in range(len(faces.b_m)):
        row = start + i
        others = np.delete(np.arange(len(b)), row)
        radius = chebyshev_radius_m(A[others], b[others], A[row : row + 1], b[row : row + 1])
        if radius <= EMPTY_TOL_M:
            problems.append(
                Problem(
                    name,
                    f"row {i} (plane {_fmt(faces.A[i])} . q = {faces.b_m[i]:g}) does not cut "
                    "the tube: its section of the walls has no area",
                )
            )
        cosine = float(faces.A[i] @ v) / (faces.norms[i] * speed)
        if name == "entrance" and cosine >= -PARALLEL_TOL:
            problems.append(
                Problem(
                    name,
                    f"row {i}: v_hat_mps does not point into the link through the entrance "
                    f"(A . v_hat = {faces.A[i] @ v:.3g} must be < 0: the outward normal of the "
                    "entrance points against the flow)",
                )
            )
        if name == "exit" and cosine <= PARALLEL_TOL:
            problems.append(
                Problem(
                    name,
                    f"row {i}: v_hat_mps does not point out of the link through the exit "
                    f"(A . v_hat = {faces.A[i] @ v:.3g} must be > 0)",
                )
            )
    return problems


def geometry_problems(link: Link) -> list[Problem]:
    """Every geometric reason to refuse ``link``: non-parallel walls, empty or unbounded tube,
    faces that do not cut it, an empty set 𝒜.

    Assumes a structurally valid link (rows of three, no zero rows) with ``v_hat != 0`` and
    ``d_hat_b > 0``.
    """
    problems = []
    v = link.v_hat_mps
    speed = float(np.linalg.norm(v))
    along = link.walls.A @ v
    for n in np.flatnonzero(np.abs(along) > PARALLEL_TOL * link.walls.norms * speed):
        problems.append(
            Problem(
                "v_hat_mps",
                f"is not parallel to wall {n} (walls.A[{n}] . v_hat = {along[n]:.6g}, "
                "must be 0): vehicles would be driven into that wall",
            )
        )
    walls_radius = chebyshev_radius_m(link.walls.A, link.walls.b_m)
    if walls_radius <= EMPTY_TOL_M:
        pair = _opposed_walls(link)
        detail = (
            f"walls {pair[0]} and {pair[1]} face each other with no room between them"
            if pair
            else "the walls enclose no volume"
        )
        problems.append(Problem("walls.b_m", f"empty tube: {detail}"))
        return problems
    if tube_is_empty(link):
        problems.append(
            Problem(
                "exit.b_m",
                "empty tube: nothing lies between the entrance and the exit inside the walls",
            )
        )
        return problems
    ray = _unbounded_direction(tube_halfspaces(link)[0])
    if ray is not None:
        problems.append(
            Problem("walls", f"the tube is unbounded along {_fmt(ray)}: add walls that close it")
        )
        return problems
    problems += _face_problems(link, "entrance") + _face_problems(link, "exit")
    if set_A_is_empty(link):
        clearance = _wall_clearance_m(link)
        problems.append(
            Problem(
                "d_hat_b_m",
                f"the set 𝒜 is empty: no point of the tube is d_hat_b = {link.d_hat_b_m:g} m "
                f"from every wall (the most any point gets is {clearance:.6g} m)",
            )
        )
    return problems


def junction_problems(upstream: Link, downstream: Link) -> list[str]:
    """Reasons a junction ``upstream -> downstream`` cannot be flown (empty 𝒜1 ∩ 𝒜2)."""
    if set_A_is_empty(upstream) or set_A_is_empty(downstream):
        return []  # already reported on the link itself
    if junction_is_empty(upstream, downstream):
        return [
            f"junction {upstream.link_id} -> {downstream.link_id}: 𝒜 of {upstream.link_id} "
            f"and 𝒜 of {downstream.link_id} do not overlap, so no vehicle can be inside both; "
            "overlap the tubes (start the downstream entrance before the upstream exit)"
        ]
    return []
