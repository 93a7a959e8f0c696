"""sigma-norm, psi/phi and wall distances against their closed forms (design.md section 2)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.potentials import (
    distance_of_sigma_norm,
    log_cosh,
    pair_weight,
    phi,
    phi_b,
    psi,
    psi_b,
    sigma_norm,
    sigma_norm_of_distance,
    wall_distances_m,
)
from protocols.document.link import Faces, Link, frozen_array

RNG = np.random.default_rng(20240611)


def test_sigma_norm_closed_form_and_small_r() -> None:
    eps = 0.9
    r = np.concatenate(([0.0, 1e-9, 1e-4], RNG.uniform(0.0, 200.0, 200)))
    naive = (np.sqrt(1.0 + eps * r**2) - 1.0) / eps
    assert_allclose(sigma_norm_of_distance(r, eps), naive, rtol=1e-12, atol=1e-15)
    # at small r the stable form keeps full relative precision: ||r||_s ~ r^2 / 2
    assert_allclose(sigma_norm_of_distance(1e-9, eps), 0.5e-18, rtol=1e-9)
    z = RNG.normal(size=(50, 3)) * 20.0
    assert_allclose(sigma_norm(z, eps), sigma_norm_of_distance(np.linalg.norm(z, axis=1), eps))
    assert_allclose(distance_of_sigma_norm(sigma_norm_of_distance(r, eps), eps), r, atol=1e-7)


def test_sigma_norm_is_below_the_norm_only_up_to_2_over_1_minus_eps() -> None:
    """The paper says ||d|| > ||d||_s for every d; that holds only for |d| < 2 / (1 - eps)
    (20 m for eps = 0.9). r* = 10.49 m is inside that range, so '||q||_s >= d_hat implies
    ||q|| > d_hat' still holds for Table 1."""
    eps = 0.9
    r = RNG.uniform(0.01, 100.0, 1000)
    below = sigma_norm_of_distance(r, eps) < r
    np.testing.assert_array_equal(below, r < 2.0 / (1.0 - eps))
    assert distance_of_sigma_norm(10.0, eps) > 10.0


def test_r_star_is_where_the_sigma_norm_reaches_d_hat(paper_link: Link) -> None:
    r_star = np.sqrt(((1.0 + 0.9 * 10.0) ** 2 - 1.0) / 0.9)
    assert_allclose(paper_link.r_star_m, r_star, rtol=1e-15)
    assert_allclose(paper_link.r_star_m, 10.488, atol=5e-4)
    assert_allclose(sigma_norm_of_distance(paper_link.r_star_m, 0.9), 10.0, rtol=1e-14)


def test_log_cosh_is_accurate_and_does_not_overflow() -> None:
    t = np.array([-20.0, -3.0, -1.0, 1.0, 2.5, 20.0])
    assert_allclose(log_cosh(t), np.log(np.cosh(t)), rtol=1e-14)
    assert_allclose(log_cosh([1000.0, -1000.0]), 1000.0 - np.log(2.0), rtol=1e-15)
    small = np.array([1e-8, -1e-4, 1e-2, 0.3, -0.9])
    series = small**2 / 2 - small**4 / 12 + small**6 / 45 - 17 * small**8 / 2520
    assert_allclose(log_cosh(small[:3]), series[:3], rtol=1e-14)
    assert_allclose(log_cosh(small[3:]), np.log(np.cosh(small[3:])), rtol=1e-12)
    assert log_cosh(0.0) == 0.0


def test_psi_and_phi_properties() -> None:
    d_hat = 10.0
    x = np.linspace(-5.0, 15.0, 2001)
    p, f = psi(x, d_hat), phi(x, d_hat)
    assert np.all(p[x >= d_hat] == 0.0) and np.all(f[x >= d_hat] == 0.0)
    assert np.all(p[(x >= 0) & (x < d_hat)] > 0.0)
    assert np.all(f <= 0.0)
    assert_allclose(p[x < d_hat], log_cosh(x[x < d_hat] - d_hat), rtol=1e-15)
    far = x < d_hat - 1.0
    assert_allclose(p[far], np.log(np.cosh(x[far] - d_hat)), rtol=1e-14)
    # phi is the derivative of psi (central differences, away from the kink at d_hat)
    h = 1e-6
    xs = x[np.abs(x - d_hat) > 1e-3]
    fd = (psi(xs + h, d_hat) - psi(xs - h, d_hat)) / (2 * h)
    assert_allclose(phi(xs, d_hat), fd, atol=1e-8)


def test_boundary_potentials_use_d_hat_b(paper_link: Link) -> None:
    d = np.array([0.0, 5.0, 19.0, 20.0, 35.0])
    assert_allclose(psi_b(d, paper_link), psi(d, 20.0))
    assert_allclose(phi_b(d, paper_link), phi(d, 20.0))
    assert_allclose(psi_b(0.0, paper_link), np.log(np.cosh(20.0)))


def test_wall_distances_are_positive_inside(paper_link: Link) -> None:
    q = np.array([[0.0, 0.0, 0.0], [500.0, 30.0, -25.0], [10.0, 45.0, 0.0]])
    d = wall_distances_m(q, paper_link)
    # rows of A: +y, -y, +z, -z with b = 40
    assert_allclose(d[0], [40.0, 40.0, 40.0, 40.0])
    assert_allclose(d[1], [10.0, 70.0, 65.0, 15.0])
    assert d[2, 0] == pytest.approx(-5.0)  # outside the y = 40 wall: negative
    assert wall_distances_m(q[1], paper_link).shape == (4,)


def test_wall_distances_do_not_depend_on_row_scaling(paper_link: Link) -> None:
    """Erratum 2: the printed (A_n q - b_n) / (A_n A_n^T) is negative inside and, for a
    row that is not unit length, not a distance; (b_n - A_n q) / |A_n| is both."""
    scale = np.array([2.0, 1.0, 3.0, 0.5])
    walls = Faces(
        A=frozen_array(paper_link.walls.A * scale[:, None]),
        b_m=frozen_array(paper_link.walls.b_m * scale),
    )
    scaled = dataclasses.replace(paper_link, walls=walls)
    q = RNG.uniform(-30.0, 30.0, size=(20, 3))
    assert_allclose(wall_distances_m(q, scaled), wall_distances_m(q, paper_link), rtol=1e-14)
    a, b = scaled.walls.A, scaled.walls.b_m
    printed = (q @ a.T - b) / np.einsum("nk,nk->n", a, a)
    assert np.all(printed < 0.0)  # inside the tube the printed formula is negative
    assert not np.allclose(-printed, wall_distances_m(q, paper_link))


def test_pair_weight_true_and_printed(paper_link: Link) -> None:
    r = np.array([0.0, 1.0, 5.0, 10.0, paper_link.r_star_m, 20.0])
    r2 = r * r
    s = np.sqrt(1.0 + 0.9 * r2)
    ph = phi(sigma_norm_of_distance(r, 0.9), 10.0)
    assert_allclose(pair_weight(r2, paper_link, "true"), ph / s)
    printed = pair_weight(r2, paper_link, "printed")
    assert printed[0] == 0.0  # q = 0: the printed q_hat is undefined, guarded to 0
    assert_allclose(printed[1:], ph[1:] / (s[1:] - 1.0), rtol=1e-12)
    assert np.all(pair_weight(r2[4:], paper_link) == 0.0)  # at and beyond r*
    with pytest.raises(ValueError, match="gradient"):
        pair_weight(r2, paper_link, "wrong")  # type: ignore[arg-type]
