"""c1*, c2*, c3*, c*, r* in closed form, and the paper's printed values (errata 3-6, 9)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.potentials import psi, sigma_norm_of_distance
from protocols.control.safety import PAPER_C_STAR, safety_constants
from protocols.control.sim import cross_section_box
from protocols.document.link import Faces, Link, frozen_array


def test_closed_forms_for_table_1(paper_link: Link) -> None:
    c = safety_constants(paper_link)
    sigma_min = (np.sqrt(1.0 + 0.9 * 1.5**2) - 1.0) / 0.9
    assert_allclose(c.c1_star, np.log(np.cosh(sigma_min - 10.0)), rtol=1e-14)
    assert c.c1_star == pytest.approx(8.4855, abs=5e-5)
    assert c.c2_star == pytest.approx(12.5, rel=1e-15)  # 1/2 min(25 - 10, 10 - 5)^2
    assert_allclose(c.c3_star, np.log(np.cosh(20.0)), rtol=1e-15)
    assert c.c3_star == pytest.approx(19.307, abs=5e-4)
    assert c.c_star == c.c1_star and c.binding == "c1_star"
    assert_allclose(c.r_star_m, np.sqrt(((1 + 0.9 * 10) ** 2 - 1) / 0.9), rtol=1e-15)
    assert c.r_star_m == pytest.approx(10.488, abs=5e-4)


def test_printed_values_and_explanations(paper_link: Link) -> None:
    """Errata 5 and 6: the printed c3* = phi_b(d_b_min) = tanh(-20) is negative; the
    reported c* = 8.3069 is log cosh 9 = psi at a sigma-norm of 1.0, which matches neither
    psi(||1.5||_s) = 8.4855 nor psi(1.5) = 7.8069."""
    c = safety_constants(paper_link)
    assert c.printed["c3_star"] == pytest.approx(np.tanh(-20.0), rel=1e-15)
    assert c.printed["c3_star"] < 0.0
    assert c.printed["c_star"] == PAPER_C_STAR
    assert pytest.approx(float(psi(1.0, 10.0)), abs=5e-5) == PAPER_C_STAR
    assert float(psi(1.5, 10.0)) == pytest.approx(7.8069, abs=5e-5)
    assert abs(c.c_star - PAPER_C_STAR) > 0.1
    assert c.printed["c1_star"] == c.c1_star and c.printed["c2_star"] == c.c2_star
    for key in ("c1_star", "c2_star", "c3_star", "c_star"):
        assert c.explanations[key]
    assert "-1.0000" in c.explanations["c3_star"]
    assert "1.00" in c.explanations["c_star"]


def test_c2_star_bounds_the_speed_not_the_speed_error(paper_link: Link) -> None:
    """Erratum 4: 1/2 |p - v_hat|^2 <= c2* gives v_min <= |p| <= v_max; the printed C1,
    |p - v_hat| in [v_min, v_max], would exclude flying exactly at v_hat."""
    c2 = safety_constants(paper_link).c2_star
    rng = np.random.default_rng(3)
    dv = rng.normal(size=(5000, 3))
    dv *= (np.sqrt(2.0 * c2) * rng.uniform(0.0, 1.0, 5000) / np.linalg.norm(dv, axis=1))[:, None]
    speed = np.linalg.norm(paper_link.v_hat_mps + dv, axis=1)
    assert speed.min() >= 5.0 - 1e-12 and speed.max() <= 25.0 + 1e-12
    error = np.linalg.norm(dv, axis=1)
    assert np.mean((error >= 5.0) & (error <= 25.0)) < 0.1  # the printed C1 mostly fails


def test_c_star_follows_the_link(paper_link: Link) -> None:
    slow = dataclasses.replace(paper_link, v_hat_mps=frozen_array([6.0, 0.0, 0.0]))
    c = safety_constants(slow)
    assert c.c2_star == pytest.approx(0.5) and c.c_star == c.c2_star and c.binding == "c2_star"
    inner = dataclasses.replace(paper_link, d_b_min_m=15.0)
    assert safety_constants(inner).c3_star == pytest.approx(np.log(np.cosh(5.0)))


def test_the_printed_walls_make_an_empty_tube(paper_link: Link) -> None:
    """Erratum 3: b = [40, -40, 40, -40] asks for y <= 40 and y >= 40 at once; the set A is
    then empty (also refused by the loader: test_validation.py, empty-tube-paper-printed-b)."""
    printed = dataclasses.replace(
        paper_link, walls=Faces(A=paper_link.walls.A, b_m=frozen_array([40.0, -40.0, 40.0, -40.0]))
    )
    with pytest.raises(ValueError, match="empty"):
        cross_section_box(printed)
    box = cross_section_box(paper_link)  # the corrected walls: |y|, |z| <= 20 in A
    assert_allclose(np.sort(np.abs(box), axis=None), [20.0] * 4, atol=1e-9)


def test_equilibrium_spacing_is_r_star(paper_link: Link) -> None:
    """Item 9: psi = 0 exactly from ||q||_s = d_hat on, i.e. |q| >= r* = 10.49 m."""
    r = paper_link.r_star_m
    assert float(psi(sigma_norm_of_distance(r, 0.9), 10.0)) == 0.0
    assert float(psi(sigma_norm_of_distance(r - 1e-6, 0.9), 10.0)) > 0.0
