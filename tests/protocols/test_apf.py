"""The APF law: the gradient of H, the r* cutoff against all pairs, and the pair search."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.apf import (
    SMALL_N,
    acceleration,
    acceleration_all_pairs,
    acceleration_for,
    pair_acceleration,
)
from protocols.control.energy import boundary_energy, pairwise_energy
from protocols.control.neighbours import CellList, build_cell_list, pairs_within
from protocols.document.link import FloatArray, Link


def tube_cloud(n: int, seed: int, spacing_m: float, half_width_m: float = 40.0) -> FloatArray:
    """n positions uniform in a tube |y|, |z| <= half_width, mean spacing ~ spacing_m."""
    rng = np.random.default_rng(seed)
    length = n * spacing_m**3 / (2 * half_width_m) ** 2
    return np.column_stack(
        (
            rng.uniform(0.0, length, n),
            rng.uniform(-half_width_m, half_width_m, n),
            rng.uniform(-half_width_m, half_width_m, n),
        )
    )


def cluster(n: int, seed: int) -> tuple[FloatArray, FloatArray]:
    """A tight group with pairs inside r* and vehicles in the wall layer (|y|, |z| > 20)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform([-12.0, -36.0, -36.0], [12.0, 36.0, 36.0], size=(n, 3))
    q[: n // 2, 1:] *= 0.3  # half of them near the axis, close to each other
    p = np.array([10.0, 0.0, 0.0]) + rng.normal(scale=2.0, size=(n, 3))
    return q, p


def potential(q: FloatArray, link: Link) -> float:
    return pairwise_energy(q, link, method="all") + boundary_energy(q, link)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_acceleration_is_minus_the_gradient_of_the_potential(paper_link: Link, seed: int) -> None:
    q, p = cluster(10, seed)
    h = 1e-6
    grad = np.zeros_like(q)
    for i in range(q.shape[0]):
        for k in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, k] += h
            qm[i, k] -= h
            grad[i, k] = (potential(qp, paper_link) - potential(qm, paper_link)) / (2 * h)
    damping = -paper_link.K_per_s * (p - paper_link.v_hat_mps)
    u = acceleration(q, p, paper_link)
    assert np.abs(grad).max() > 0.1  # the configuration does exercise both potentials
    assert_allclose(u, -grad + damping, atol=2e-7)
    # the printed q_hat is not that gradient
    u_printed = acceleration(q, p, paper_link, gradient="printed")
    assert np.abs(u_printed - u).max() > 1e-2


@pytest.mark.parametrize("gradient", ["true", "printed"])
@pytest.mark.parametrize(("n", "spacing"), [(100, 10.0), (400, 10.0), (1500, 8.0), (600, 25.0)])
def test_cutoff_equals_all_pairs(paper_link: Link, gradient: str, n: int, spacing: float) -> None:
    q = tube_cloud(n, seed=n, spacing_m=spacing)
    p = np.random.default_rng(7).normal(size=(n, 3)) + paper_link.v_hat_mps
    u_ref = acceleration_all_pairs(q, p, paper_link, gradient=gradient)  # type: ignore[arg-type]
    u = acceleration(q, p, paper_link, gradient=gradient)  # type: ignore[arg-type]
    assert n >= SMALL_N  # the cell list, not the dense path
    assert_allclose(u, u_ref, rtol=0.0, atol=1e-12)


def test_pairs_beyond_r_star_contribute_exactly_zero(paper_link: Link) -> None:
    r_star = paper_link.r_star_m
    for gap, zero in ((r_star, True), (r_star * (1 + 1e-12), True), (r_star - 0.01, False)):
        q = np.array([[0.0, 0.0, 0.0], [gap, 0.0, 0.0]])
        u = pair_acceleration(q, paper_link, method="cells")
        assert bool(np.all(u == 0.0)) is zero
    # the pair force pushes the two apart, along the line joining them
    u = pair_acceleration(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), paper_link)
    assert u[0, 0] < 0.0 < u[1, 0]
    assert_allclose(u[0], -u[1])
    assert_allclose(u[:, 1:], 0.0)


def test_walls_push_inward(paper_link: Link) -> None:
    q = np.array([[0.0, 35.0, 0.0], [0.0, 0.0, -30.0], [0.0, 0.0, 0.0]])
    p = np.tile(paper_link.v_hat_mps, (3, 1))
    u = acceleration(q, p, paper_link)
    assert u[0, 1] < 0.0 and u[1, 2] > 0.0
    assert_allclose(u[2], 0.0)  # in the set A with v = v_hat: no force at all
    assert_allclose(u[0, 1], np.tanh(5.0 - 20.0), rtol=1e-14)  # d_in = 5 from the y wall


def test_acceleration_for_one_vehicle_matches_the_swarm(paper_link: Link) -> None:
    q, p = cluster(8, seed=5)
    u = acceleration(q, p, paper_link)
    for i in range(q.shape[0]):
        others = np.delete(q, i, axis=0)
        assert_allclose(acceleration_for(q[i], p[i], others, paper_link), u[i], atol=1e-14)
    # an empty neighbour list and a list containing the vehicle itself are fine
    alone = acceleration_for(q[0], p[0], np.zeros((0, 3)), paper_link)
    assert_allclose(acceleration_for(q[0], p[0], q[:1], paper_link), alone)


def test_shapes_are_checked(paper_link: Link) -> None:
    with pytest.raises(ValueError, match="shape"):
        acceleration(np.zeros((3, 2)), np.zeros((3, 2)), paper_link)
    with pytest.raises(ValueError, match="shape"):
        acceleration(np.zeros((3, 3)), np.zeros((2, 3)), paper_link)
    assert acceleration(np.zeros((0, 3)), np.zeros((0, 3)), paper_link).shape == (0, 3)


def brute_pairs(q: FloatArray, r_cut: float) -> set[tuple[int, int]]:
    """Every pair with dx^2 + dy^2 + dz^2 < r_cut^2, summed in that order (as the search)."""
    d = q[:, None, :] - q[None, :, :]
    r2 = d[..., 0] * d[..., 0]
    r2 = r2 + d[..., 1] * d[..., 1]
    r2 = r2 + d[..., 2] * d[..., 2]
    i, j = np.nonzero(np.triu(r2 < r_cut * r_cut, 1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def test_pair_search_on_random_layouts_including_cell_boundaries() -> None:
    """Lattices at multiples of r/2 and r/3 put vehicles exactly on cell and bin boundaries
    and pairs exactly at the cutoff (this caught a pair lost to rounding in the cell index)."""
    rng = np.random.default_rng(123)
    on_grid = 0
    for trial in range(150):
        n, r = int(rng.integers(2, 250)), float(rng.uniform(0.5, 20.0))
        kind = trial % 4
        if kind == 0:
            q = rng.uniform(0.0, rng.uniform(1.0, 200.0), (n, 3))
        elif kind == 1:
            q = np.round(rng.uniform(0.0, 100.0, (n, 3)) / (r / 2)) * (r / 2)
        elif kind == 2:
            q = rng.normal(size=(n, 3)) * rng.uniform(1.0, 50.0)
        else:
            q = np.round(rng.uniform(-100, 100, (n, 3)) / (r / 3)) * (r / 3) + 1e6 * (trial % 2)
        cells = build_cell_list(q, r, kdtree_below=0)  # the grid, however small N is
        on_grid += cells.pairs is None  # (very sparse layouts still fall back to cKDTree)
        assert pair_set(cells) == brute_pairs(q, r), (trial, n, r)
        i, j, _, _ = pairs_within(q, r)  # the default choice of method
        found = {(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist(), strict=True)}
        assert len(found) == len(i)
        assert found == brute_pairs(q, r), (trial, n, r)
    assert on_grid > 60  # about half the layouts exercise the grid, the rest its fallback


def pair_set(cells: CellList) -> set[tuple[int, int]]:
    pairs: set[tuple[int, int]] = set()
    count = 0
    for blk in cells.blocks():
        a, b = cells.order[blk.i], cells.order[blk.j]
        pairs |= {(min(x, y), max(x, y)) for x, y in zip(a.tolist(), b.tolist(), strict=True)}
        count += blk.i.size
    assert count == len(pairs)  # each pair once
    return pairs


@pytest.mark.parametrize(
    ("name", "q"),
    [
        ("tube", tube_cloud(700, seed=11, spacing_m=9.0)),
        ("cube", np.random.default_rng(2).uniform(0.0, 60.0, (500, 3))),
        ("plane", np.random.default_rng(3).uniform(0, 300, (400, 3)) * [1.0, 1.0, 0.0]),
        ("lattice", np.stack(np.meshgrid(*[np.arange(6.0) * 10.488] * 3), -1).reshape(-1, 3)),
        ("half-lattice", np.stack(np.meshgrid(*[np.arange(9.0) * 5.244] * 3), -1).reshape(-1, 3)),
        ("near-r", np.array([[0.0, 0.0, 0.0], [10.488 * (1 - 1e-12), 0, 0], [0, 0, 10.488]])),
        ("duplicates", np.repeat(np.random.default_rng(4).uniform(0, 30, (60, 3)), 3, axis=0)),
        ("sparse", np.random.default_rng(5).uniform(0.0, 1e5, (300, 3)) * [1, 1e-3, 1e-3]),
        ("spread", np.random.default_rng(6).uniform(-1e7, 1e7, (300, 3))),
    ],
)  # fmt: skip
def test_pair_search_finds_exactly_the_close_pairs(name: str, q: FloatArray) -> None:
    r_cut = 10.488
    i, j, dq, r2 = pairs_within(q, r_cut)
    found = {(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist(), strict=True)}
    assert len(found) == len(i)  # each pair once
    assert found == brute_pairs(q, r_cut)
    assert_allclose(dq, q[i] - q[j], atol=1e-9)
    assert_allclose(r2, np.einsum("ik,ik->i", dq, dq))


def test_sparse_layouts_compress_then_fall_back() -> None:
    # groups of vehicles 2 km apart along x: most x slabs are empty and get compressed away
    shift = np.array([2000.0, 0.0, 0.0])
    groups = [tube_cloud(40, seed=g, spacing_m=8.0) + g * shift for g in range(12)]
    q_groups = np.vstack(groups)
    q = tube_cloud(300, seed=8, spacing_m=10.0)
    full = build_cell_list(q, 10.488, kdtree_below=0)
    compressed = build_cell_list(q_groups, 10.488)
    fallback = build_cell_list(q, 10.488, max_cells=10)  # table refused: cKDTree
    assert full.pairs is None and compressed.pairs is None and fallback.pairs is not None
    assert compressed.start.size < 20 * q_groups.shape[0]  # the empty 2 km gaps are gone
    for qq, cells in ((q, full), (q_groups, compressed), (q, fallback)):
        assert pair_set(cells) == brute_pairs(qq, 10.488)


def test_pair_search_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="finite"):
        build_cell_list(np.array([[0.0, np.nan, 0.0], [1.0, 1.0, 1.0]]), 1.0)
    with pytest.raises(ValueError, match="cutoff"):
        build_cell_list(np.zeros((2, 3)), 0.0)
    i, j, dq, r2 = pairs_within(np.zeros((1, 3)), 1.0)
    assert i.size == j.size == r2.size == 0 and dq.shape == (0, 3)
