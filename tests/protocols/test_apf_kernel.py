"""The compiled APF kernel (protocols.control.apf_kernel) against a plain reference of the law.

The reference below is the law of design.md section 2 written out over every pair, with no
cell list and no shared code with the kernel, so that both have to agree to 1e-12 m/s^2.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control import apf, apf_kernel
from protocols.control.apf import SMALL_N, acceleration, pair_acceleration
from protocols.document.link import FloatArray, Link


def reference_pairs(q: FloatArray, link: Link, gradient: str = "true") -> FloatArray:
    """-sum_j phi(||q_ij||_s) grad||q_ij||_s over every pair (phi <= 0: repulsion)."""
    n = q.shape[0]
    u = np.zeros((n, 3))
    i, j = np.triu_indices(n, 1)
    d = q[i] - q[j]  # q_ij
    r2 = (d * d).sum(axis=1)
    s = np.sqrt(1.0 + link.eps * r2)
    sigma = r2 / (s + 1.0)  # ||q_ij||_s = (s - 1) / eps
    phi = np.tanh(np.minimum(sigma - link.d_hat_m, 0.0))
    if gradient == "true":
        w = phi / s  # grad ||q||_s = q / sqrt(1 + eps |q|^2)
    else:
        den = link.eps * sigma  # the printed q_hat = q / (sqrt(1 + eps |q|^2) - 1)
        w = np.divide(phi, den, out=np.zeros_like(phi), where=den > 0.0)
    np.add.at(u, i, -w[:, None] * d)
    np.add.at(u, j, w[:, None] * d)
    return u


def reference_law(q: FloatArray, p: FloatArray, link: Link, gradient: str = "true") -> FloatArray:
    """u_i = pair term + sum_n phi_b(d_in) A_n / |A_n| - K (p_i - v_hat)."""
    u = reference_pairs(q, link, gradient)
    norms = np.linalg.norm(link.walls.A, axis=1)
    for a_n, b_n, norm in zip(link.walls.A, link.walls.b_m, norms, strict=True):
        d_in = (b_n - q @ a_n) / norm
        u += np.tanh(np.minimum(d_in - link.d_hat_b_m, 0.0))[:, None] * (a_n / norm)
    u -= link.K_per_s * (p - link.v_hat_mps)
    return u


def layout(kind: int, n: int, r: float, rng: np.random.Generator) -> FloatArray:
    """Random tubes, lattices on cell boundaries (multiples of r/2, r/3, r), far offsets."""
    if kind == 0:
        return rng.uniform([0.0, -40.0, -40.0], [n * r**3 / 6400.0, 40.0, 40.0], (n, 3))
    if kind == 1:
        return np.round(rng.uniform(0.0, 60.0, (n, 3)) / (r / 2)) * (r / 2)
    if kind == 2:
        return np.round(rng.uniform(-50.0, 50.0, (n, 3)) / (r / 3)) * (r / 3) + 1e5
    if kind == 3:
        return np.round(rng.uniform(0.0, 80.0, (n, 3)) / r) * r  # pairs exactly at r*
    return rng.normal(size=(n, 3)) * rng.uniform(2.0, 40.0)


@pytest.mark.parametrize("gradient", ["true", "printed"])
def test_kernel_equals_the_reference_on_random_layouts(paper_link: Link, gradient: str) -> None:
    rng = np.random.default_rng(16)
    r = paper_link.r_star_m
    close = 0
    for trial in range(40):
        n = int(rng.integers(SMALL_N, 400))
        q = layout(trial % 5, n, r, rng)
        p = paper_link.v_hat_mps + rng.normal(scale=2.0, size=(n, 3))
        u = acceleration(q, p, paper_link, gradient=gradient, method="kernel")  # type: ignore[arg-type]
        assert_allclose(u, reference_law(q, p, paper_link, gradient), rtol=0.0, atol=1e-12)
        d = np.linalg.norm(q[:, None] - q[None], axis=2)
        close += int(np.count_nonzero((d > 0.0) & (d < r)))
    assert close > 1000  # the layouts do exercise the pair term


def test_kernel_is_the_default_and_its_pair_term_matches(paper_link: Link) -> None:
    rng = np.random.default_rng(3)
    q = layout(0, 900, paper_link.r_star_m, rng)
    p = paper_link.v_hat_mps + rng.normal(size=(900, 3))
    assert_allclose(acceleration(q, p, paper_link), reference_law(q, p, paper_link), atol=1e-12)
    for gradient in ("true", "printed"):
        pair = pair_acceleration(q, paper_link, gradient=gradient, method="kernel")  # type: ignore[arg-type]
        assert_allclose(pair, reference_pairs(q, paper_link, gradient), rtol=0.0, atol=1e-12)
        assert np.abs(pair).max() > 0.1
    assert_allclose(acceleration(q[:1], p[:1], paper_link, method="kernel"),
                    reference_law(q[:1], p[:1], paper_link), rtol=0.0, atol=1e-15)  # fmt: skip
    assert acceleration(q[:0], p[:0], paper_link, method="kernel").shape == (0, 3)


def test_sparse_layouts_rank_x_slabs_then_fall_back(paper_link: Link) -> None:
    """Groups 2 km apart along x (the capacity study's layout) go through ranked slabs; a table
    refused outright goes back to the numpy cell list; both equal the reference."""
    rng = np.random.default_rng(5)
    shift = np.array([2000.0, 0.0, 0.0])
    groups = [layout(0, 60, paper_link.r_star_m, rng) + g * shift for g in range(10)]
    q = np.vstack(groups)
    p = paper_link.v_hat_mps + rng.normal(size=q.shape)
    ref = reference_law(q, p, paper_link)
    n = q.shape[0]
    dense_cells = 8.0 * n + 4096.0
    assert apf_kernel._ranked_slabs(q[:, 0], paper_link.r_star_m)[1] < 4 * n  # gaps gone
    law = apf_kernel.law(q, p, paper_link, printed=False, with_rest=True, max_cells=dense_cells)
    assert law is not None
    assert_allclose(law, ref, rtol=0.0, atol=1e-12)
    refused = apf_kernel.law(q, p, paper_link, printed=False, with_rest=True, max_cells=10.0)
    assert refused is None
    assert_allclose(acceleration(q, p, paper_link), ref, rtol=0.0, atol=1e-12)


def test_non_finite_states_behave_as_the_numpy_law(paper_link: Link) -> None:
    rng = np.random.default_rng(8)
    q = layout(0, 100, paper_link.r_star_m, rng)
    p = np.tile(paper_link.v_hat_mps, (100, 1))
    bad_q = q.copy()
    bad_q[7, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        acceleration(bad_q, p, paper_link)
    bad_p = p.copy()
    bad_p[3, 0] = np.inf
    u = acceleration(q, bad_p, paper_link)
    assert not np.isfinite(u[3]).all() and np.isfinite(np.delete(u, 3, axis=0)).all()


def test_numba_is_imported_only_where_the_kernel_runs() -> None:
    code = (
        "import sys, numpy as np\n"
        "from protocols import load_link\n"
        "from protocols.control.apf import acceleration\n"
        "link = load_link('examples/paper-link.json')\n"
        "acceleration(np.zeros((5, 3)), np.zeros((5, 3)), link)\n"
        "assert 'numba' not in sys.modules, 'numba imported for a small fleet'\n"
        "import skylane.cli\n"
        "assert 'numba' not in sys.modules, 'numba imported by the command line'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("gradient", ["true", "printed"])
def test_one_vehicle_float_path_equals_the_numpy_one(
    paper_link: Link, gradient: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """acceleration_for runs on Python floats up to FEW_NEIGHBOURS neighbours; the numpy
    evaluation (forced with FEW_NEIGHBOURS = -1) and the reference give the same u."""
    rng = np.random.default_rng(21)
    cases = []
    for trial in range(300):
        k = int(rng.integers(0, apf.FEW_NEIGHBOURS + 1))
        q = rng.uniform(-45.0, 45.0, 3)  # some outside the walls' d_hat_b layer, some in
        nb = q + rng.normal(scale=rng.uniform(0.05, 8.0), size=(k, 3))
        if trial % 5 == 0 and k:
            nb[0] = q  # the vehicle itself among its neighbours contributes 0
        cases.append((q, paper_link.v_hat_mps + rng.normal(size=3), nb))
    fast = [apf.acceleration_for(q, p, nb, paper_link, gradient=gradient) for q, p, nb in cases]  # type: ignore[arg-type]
    monkeypatch.setattr(apf, "FEW_NEIGHBOURS", -1)
    for (q, p, nb), u in zip(cases, fast, strict=True):
        slow = apf.acceleration_for(q, p, nb, paper_link, gradient=gradient)  # type: ignore[arg-type]
        assert_allclose(u, slow, rtol=1e-13, atol=1e-13)
        others = np.vstack([q, nb])
        ref = reference_law(others, np.vstack([p, np.zeros_like(nb)]), paper_link, gradient)
        if not (nb == q).all(axis=1).any():  # (the reference counts a copy of q as a pair)
            assert_allclose(u, ref[0], rtol=0.0, atol=1e-12)


def test_one_vehicle_float_path_propagates_nan(paper_link: Link) -> None:
    p = np.zeros(3)
    assert np.isnan(apf.acceleration_for(np.zeros(3), p, [[np.nan, 0.0, 0.0]], paper_link)).all()
    assert np.isnan(apf.acceleration_for([np.nan, 0.0, 0.0], p, np.zeros((0, 3)), paper_link)).all()
    with pytest.raises(ValueError, match="gradient"):
        apf.acceleration_for(np.zeros(3), p, [[1.0, 0.0, 0.0]], paper_link, gradient="x")  # type: ignore[arg-type]


def test_without_numba_auto_uses_the_cell_list_and_kernel_says_what_to_install(
    paper_link: Link, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the aircraft's install has no numba (it is in the sim and ground extras)
    rng = np.random.default_rng(5)
    q = layout(0, 200, paper_link.r_star_m, rng)
    p = paper_link.v_hat_mps + rng.normal(size=(200, 3))
    monkeypatch.setattr(apf, "kernel_available", lambda: False)
    assert apf._choose("auto", 200) == "cells"
    assert_allclose(acceleration(q, p, paper_link), reference_law(q, p, paper_link), atol=1e-12)
    with pytest.raises(ValueError, match=r"needs numba: pip install 'skylane\[sim\]'"):
        acceleration(q, p, paper_link, method="kernel")
