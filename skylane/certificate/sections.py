"""Plane slices of a link's tube and set A: the polygons the certificate draws (pure numpy).

A polytope ``{q : A q <= b}`` cut by the plane ``q = c + s u1 + t u2`` is the polygon
``{(s, t) : (A u1) s + (A u2) t <= b - A c}``; its vertices are the feasible pairwise
intersections of its edge lines, in angular order. Unbounded directions (a tube with no exit)
are clipped to a square of ``clip_m`` around ``c``.

Two views per link: the *cross-section* (the plane through the set A's centre across v_hat,
axes: horizontal across the tube, then up) and the *plan* (the link frame's x-y plane at the
centre's height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from protocols.document.geometry import set_A_halfspaces, tube_halfspaces
from protocols.document.link import FloatArray, Link

CLIP_M = 5000.0
_TOL = 1e-7


@dataclass(frozen=True)
class View:
    """A plane through ``centre_m`` with in-plane unit axes ``u1``, ``u2`` (link frame)."""

    name: str
    centre_m: FloatArray
    u1: FloatArray
    u2: FloatArray
    axis_labels: tuple[str, str]

    def to_plane(self, q_m: FloatArray) -> FloatArray:
        """Link-frame points (N, 3) -> plane coordinates (N, 2) (orthogonal projection)."""
        d = np.atleast_2d(q_m) - self.centre_m
        return np.stack((d @ self.u1, d @ self.u2), axis=1)


def polygon(a: FloatArray, b: FloatArray, view: View, clip_m: float = CLIP_M) -> FloatArray:
    """Vertices (K, 2) of ``{A q <= b}`` in ``view``'s plane, counter-clockwise; (0, 2) if empty."""
    g = np.stack((a @ view.u1, a @ view.u2), axis=1)
    h = b - a @ view.centre_m
    keep = np.linalg.norm(g, axis=1) > 1e-12  # rows parallel to the plane: always or never
    if np.any(~keep & (h < -_TOL)):
        return np.zeros((0, 2))
    box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    g = np.vstack((g[keep], box))
    h = np.concatenate((h[keep], np.full(4, clip_m)))
    points = []
    for i in range(len(g)):
        for j in range(i + 1, len(g)):
            m = np.array([g[i], g[j]])
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            x = np.linalg.solve(m, np.array([h[i], h[j]]))
            if np.all(g @ x <= h + 1e-6 * (1.0 + np.abs(h))):
                points.append(x)
    if len(points) < 3:
        return np.zeros((0, 2))
    pts = np.unique(np.round(np.array(points), 9), axis=0)
    mid = pts.mean(axis=0)
    order = np.argsort(np.arctan2(pts[:, 1] - mid[1], pts[:, 0] - mid[0]))
    out: FloatArray = pts[order]
    return out


def centre_of_A(link: Link) -> FloatArray:
    """The centre of the largest ball in the set A (its Chebyshev centre), link frame, m.

    The ball's radius is capped so that a set A with no exit still has a finite centre.
    """
    a, b = set_A_halfspaces(link)
    norms = np.linalg.norm(a, axis=1)
    cap = np.array([[0.0, 0.0, 0.0, 1.0]])
    res = linprog(
        np.array([0.0, 0.0, 0.0, -1.0]),
        A_ub=np.vstack((np.hstack((a, norms[:, None])), cap)),
        b_ub=np.concatenate((b, [CLIP_M])),
        bounds=[(None, None)] * 3 + [(0.0, None)],
        method="highs",
    )
    if res.status != 0:
        raise ValueError(f"link {link.link_id}: the set A has no interior to draw")
    centre: FloatArray = res.x[:3]
    return centre


def views(link: Link) -> tuple[View, View]:
    """The cross-section and plan views of ``link`` (see the module docstring)."""
    c = centre_of_A(link)
    e = link.v_hat_mps / link.speed_hat_mps
    up = np.array([0.0, 0.0, 1.0])
    across = np.cross(up, e)
    if np.linalg.norm(across) < 1e-9:  # a vertical link: "across" is the link frame's x
        across = np.array([1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    vertical = np.cross(e, across)
    cross = View(
        "cross-section", c, across, vertical,
        ("across v_hat, from the centre of A (m)", "up, from the centre of A (m)"),
    )  # fmt: skip
    plan = View(
        "plan", np.array([0.0, 0.0, c[2]]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
        ("x, link frame (m)", "y, link frame (m)"),
    )  # fmt: skip
    return cross, plan


def tube_and_A(link: Link, view: View) -> tuple[FloatArray, FloatArray]:
    """(tube polygon, set A polygon) of ``link`` in ``view``."""
    return polygon(*tube_halfspaces(link), view), polygon(*set_A_halfspaces(link), view)
