"""The paper's potentials: sigma-norm, psi/phi (pair and boundary) and wall distances.

design.md section 2. All functions are pure and vectorised; they accept any array shape and
work in float64. ``psi_b`` / ``phi_b`` are ``psi`` / ``phi`` with ``d_hat_b`` in place of
``d_hat`` (the paper's experiment uses the same log-cosh form for both).

Numerics: the sigma-norm is evaluated as ``r^2 / (sqrt(1 + eps r^2) + 1)``, which equals
``(sqrt(1 + eps r^2) - 1) / eps`` without the cancellation at small r, and ``log cosh``
(:func:`log_cosh`) without cancellation near 0 or overflow for large |t|.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from protocols.document.link import FloatArray, Link

ArrayLike = npt.ArrayLike
Gradient = Literal["true", "printed"]
_LOG2 = float(np.log(2.0))


def log_cosh(t: ArrayLike) -> FloatArray:
    """``log(cosh(t))`` to full relative precision for every finite t, without overflow.

    ``log1p(2 sinh(t/2)^2)`` for |t| < 1 (no cancellation near 0), and
    ``|t| + log1p(exp(-2|t|)) - log 2`` otherwise (no overflow).
    """
    a = np.abs(np.asarray(t, dtype=np.float64))
    small = np.log1p(2.0 * np.sinh(0.5 * np.minimum(a, 1.0)) ** 2)
    out: FloatArray = np.where(a < 1.0, small, a + np.log1p(np.exp(-2.0 * a)) - _LOG2)
    return out


def sigma_norm_of_distance(r_m: ArrayLike, eps: float) -> FloatArray:
    """sigma-norm of a vector of Euclidean length ``r_m``: ``(sqrt(1 + eps r^2) - 1) / eps``.

    Parameters
    ----------
    r_m : array_like
        Euclidean lengths, m (any shape).
    eps : float
        The sigma-norm parameter (> 0), 1/m.

    Returns
    -------
    ndarray
        sigma-norms, same shape as ``r_m``.
    """
    r2 = np.square(np.asarray(r_m, dtype=np.float64))
    return sigma_norm_of_r2(r2, eps)


def sigma_norm_of_r2(r2_m2: ArrayLike, eps: float) -> FloatArray:
    """sigma-norm from the squared length ``r2_m2`` (m^2): ``r^2 / (sqrt(1 + eps r^2) + 1)``."""
    r2 = np.asarray(r2_m2, dtype=np.float64)
    out: FloatArray = r2 / (np.sqrt(1.0 + eps * r2) + 1.0)
    return out


def sigma_norm(z: ArrayLike, eps: float) -> FloatArray:
    """sigma-norm ``||z||_s`` of vectors ``z`` of shape (..., 3) (last axis summed), shape (...)."""
    za = np.asarray(z, dtype=np.float64)
    return sigma_norm_of_r2(np.einsum("...k,...k->...", za, za), eps)


def distance_of_sigma_norm(x: ArrayLike, eps: float) -> FloatArray:
    """Inverse of :func:`sigma_norm_of_distance`: the length whose sigma-norm is ``x`` (>= 0)."""
    xa = np.asarray(x, dtype=np.float64)
    out: FloatArray = np.sqrt(((1.0 + eps * xa) ** 2 - 1.0) / eps)
    return out


def psi(x: ArrayLike, d_hat: float) -> FloatArray:
    """Repulsive potential ``log cosh(x - d_hat)`` for ``x < d_hat``, else 0 (>= 0).

    ``x`` is a sigma-norm (pairs) or a wall distance (boundary, with ``d_hat = d_hat_b``).
    """
    xa = np.asarray(x, dtype=np.float64)
    out: FloatArray = np.where(xa < d_hat, log_cosh(xa - d_hat), 0.0)
    return out


def phi(x: ArrayLike, d_hat: float) -> FloatArray:
    """Derivative of :func:`psi`: ``tanh(x - d_hat)`` for ``x < d_hat``, else 0 (<= 0)."""
    xa = np.asarray(x, dtype=np.float64)
    out: FloatArray = np.tanh(np.minimum(xa - d_hat, 0.0))
    return out


def psi_b(d_m: ArrayLike, link: Link) -> FloatArray:
    """Boundary potential of the link: :func:`psi` with ``link.d_hat_b_m``."""
    return psi(d_m, link.d_hat_b_m)


def phi_b(d_m: ArrayLike, link: Link) -> FloatArray:
    """Boundary potential's derivative: :func:`phi` with ``link.d_hat_b_m``."""
    return phi(d_m, link.d_hat_b_m)


def wall_planes(link: Link) -> tuple[FloatArray, FloatArray]:
    """Unit outward normals ``A_n / |A_n|`` (m, 3) and offsets ``b_n / |A_n|`` (m,), m."""
    a = link.walls.A
    norms = np.sqrt(np.einsum("nk,nk->n", a, a))
    unit: FloatArray = a / norms[:, None]
    offsets: FloatArray = link.walls.b_m / norms
    return unit, offsets


def wall_distances_m(q_m: ArrayLike, link: Link) -> FloatArray:
    """Signed distances ``d_in = (b_n - A_n q_i) / |A_n|`` to every wall, positive inside.

    (The paper prints ``(A_n q - b_n) / (A_n A_n^T)``, negative inside and not a distance for
    non-unit rows: design.md section 2 erratum 2.)

    Parameters
    ----------
    q_m : array_like, shape (N, 3) or (3,)
        Positions in the link frame, m.
    link : Link

    Returns
    -------
    ndarray, shape (N, m) (or (m,) for a single position)
        Distance of each position to each wall plane, m.
    """
    unit, offsets = wall_planes(link)
    out: FloatArray = offsets - np.asarray(q_m, dtype=np.float64) @ unit.T
    return out


def pair_weight(r2_m2: ArrayLike, link: Link, gradient: Gradient = "true") -> FloatArray:
    """Scalar w (<= 0) with pair force on i ``-phi(||q_ij||_s) grad||q_ij||_s = -w q_ij``.

    ``gradient="true"`` gives ``w = phi / sqrt(1 + eps r^2)`` (the gradient of the sigma-norm,
    so that dH/dt = -K sum |dv|^2); ``"printed"`` gives the paper's printed
    ``q_hat = q / (sqrt(1 + eps r^2) - 1)``, ``w = phi / (sqrt(1 + eps r^2) - 1)``, with w = 0
    for coincident vehicles (q = 0, where it is undefined). w <= 0: the force on i,
    ``-w q_ij``, points from j to i (repulsion).
    """
    if gradient not in ("true", "printed"):
        raise ValueError(f"gradient must be 'true' or 'printed', got {gradient!r}")
    given = np.asarray(r2_m2, dtype=np.float64)
    r2 = given.reshape(-1)
    s = r2 * link.eps
    s += 1.0
    np.sqrt(s, out=s)  # sqrt(1 + eps r^2)
    ph = s + 1.0
    np.divide(r2, ph, out=ph)  # ||q||_s = r^2 / (sqrt(1 + eps r^2) + 1), no cancellation
    den = link.eps * ph if gradient == "printed" else s  # printed: sqrt(1 + eps r^2) - 1
    ph -= link.d_hat_m
    np.minimum(ph, 0.0, out=ph)
    np.tanh(ph, out=ph)  # phi(||q||_s), in place
    if gradient == "true":
        ph /= s
        out: FloatArray = ph.reshape(given.shape)
        return out
    safe = np.where(den > 0.0, den, 1.0)
    out = np.where(den > 0.0, ph / safe, 0.0).reshape(given.shape)
    return out


def wall_acceleration(q_m: ArrayLike, link: Link) -> FloatArray:
    """Boundary term of the law: ``sum_n phi_b(d_in) A_n / |A_n|`` (points inward), (N, 3)."""
    unit, offsets = wall_planes(link)
    x = np.asarray(q_m, dtype=np.float64) @ -unit.T
    x += offsets - link.d_hat_b_m  # d_in - d_hat_b, one pass over (N, walls)
    np.minimum(x, 0.0, out=x)
    np.tanh(x, out=x)  # (a masked tanh is slower: it loses the SIMD loop)
    out: FloatArray = x @ unit
    return out
