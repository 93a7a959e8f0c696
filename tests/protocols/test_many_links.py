"""protocols.control.many_links and protocols.document.link_table: many links in one pass
equal the per-link functions (apf.acceleration, energy.hamiltonian, a per-link cKDTree,
geometry.inside_tube) on vehicles spread over a grid network, at junctions and outside it."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial import cKDTree

from protocols.control.apf import acceleration
from protocols.control.energy import hamiltonian
from protocols.control.many_links import (
    acceleration_in_own_links,
    energy_per_link,
    nearest_in_link,
    neighbour_pairs,
    same_link_pairs,
)
from protocols.document.frames import LinkFrame
from protocols.document.geometry import inside_tube
from protocols.document.link_table import LinkTable


@pytest.fixture(scope="module")
def spread():  # type: ignore[no-untyped-def]
    """A 2 x 4 grid; 600 vehicles in its tubes (dense: many pairs within r*) and 100 around
    it; ECEF positions and velocities, and each one's carry time."""
    from skylane.capacity.gridnet import grid_network

    links = list(grid_network(2, 4).links.values())
    table = LinkTable.of(links)
    rng = np.random.default_rng(1)
    xs, vs = [], []
    for k in rng.integers(0, len(links), 600):
        lk, frame = links[k], LinkFrame.of(links[k])
        q = np.array([rng.uniform(0, 1000), rng.uniform(-22, 22), rng.uniform(-22, 22)])
        xs.append(frame.to_ecef(q)[0])
        vs.append(frame.link_from_ecef.T @ (lk.v_hat_mps + rng.normal(0, 1.5, 3)))
    for _ in range(100):  # around the network: above, beside, before it
        frame = LinkFrame.of(links[0])
        q = np.array([rng.uniform(-300, 4300), rng.uniform(-300, 500), rng.uniform(-100, 200)])
        xs.append(frame.to_ecef(q)[0])
        vs.append(rng.normal(0, 5, 3))
    x, v = np.array(xs), np.array(vs)
    dt = rng.uniform(0.0, 0.6, len(x))
    return links, table, x, v, dt


def _first_inside(links, table, x):  # type: ignore[no-untyped-def]
    """Per point, the first link whose tube holds it (-1: none), link by link."""
    out = np.full(len(x), -1)
    for k in reversed(range(len(links))):
        inside = inside_tube(table.to_link(x, np.full(len(x), k)), links[k])
        out[inside] = k
    return out


def test_candidates_hold_every_link_whose_tube_holds_the_point(spread) -> None:  # type: ignore[no-untyped-def]
    links, table, x, _, _ = spread
    pt, lk = table.candidates(x)
    found = set(zip(pt.tolist(), lk.tolist(), strict=True))
    for k, link in enumerate(links):
        for i in np.flatnonzero(inside_tube(table.to_link(x, np.full(len(x), k)), link)):
            assert (int(i), k) in found
    assert len(found) < 3 * len(x)  # a few candidates a point, not every link


def test_one_pass_equals_link_by_link(spread) -> None:  # type: ignore[no-untyped-def]
    links, table, x, v, dt = spread
    link = _first_inside(links, table, x)
    inside = np.flatnonzero(link >= 0)
    lk = link[inside]
    assert len(np.unique(lk)) == len(links) and len(inside) < len(x)
    q = table.to_link(x[inside], lk)
    p = table.vectors_to_link(v[inside], lk)
    r_star = float(table.r_star_m.max())
    still, carried = neighbour_pairs(x, v, dt, max(r_star, float(table.d_min_m.max())), r_star)
    slot = np.full(len(x), -1)
    slot[inside] = np.arange(len(inside))
    pairs = same_link_pairs(still, slot, lk)
    nn, _ = nearest_in_link(q, lk, pairs)
    h = energy_per_link(table, q, p, lk, pairs)
    u = acceleration_in_own_links(table, x, v, dt, inside, lk, carried)
    for k, linkk in enumerate(links):
        own = np.flatnonzero(lk == k)
        assert_allclose(h[k], hamiltonian(q[own], p[own], linkk), rtol=1e-12, atol=1e-12)
        d, _ = cKDTree(q[own]).query(q[own], k=2)
        near = d[:, 1] < r_star
        assert_allclose(nn[own][near], d[near, 1], rtol=1e-12)
        assert nn[own].min() == pytest.approx(d[:, 1].min(), rel=1e-12)
        # the link's own evaluation: every vehicle carried, in this link's frame
        every = np.full(len(x), k)
        qa = table.to_link(x, every) + table.vectors_to_link(v, every) * dt[:, None]
        pa = table.vectors_to_link(v, every)
        order = np.concatenate([inside[own], np.setdiff1d(np.arange(len(x)), inside[own])])
        want = acceleration(qa[order], pa[order], linkk)[: len(own)]
        assert_allclose(u[own], want, rtol=1e-9, atol=1e-9)
