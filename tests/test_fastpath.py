"""The fast path over a network: junction transitions, evaluation methods, determinism, grid."""

from __future__ import annotations

import numpy as np
import pytest

from protocols.geometry import in_junction
from protocols.link import Network
from skylane.fastnet import NetworkSim
from skylane.gridnet import grid_network, link_count


@pytest.fixture(scope="module")
def small() -> Network:
    return grid_network(2, 3)  # R0C0..R1C2 and the switch X0C1


def test_grid_is_valid_and_large_enough() -> None:
    net = grid_network(4, 10)  # parse_network validated every link and junction
    assert len(net.links) == link_count(4, 10) == 64 >= 50
    assert len(net.junctions) == 84
    kinds = {(a[0], b[0]) for a, b in net.junctions}
    assert kinds == {("R", "R"), ("R", "X"), ("X", "R")}


def test_junction_transition_inside_both_sets_and_convergence_to_v_hat2(small) -> None:  # type: ignore[no-untyped-def]
    sim = NetworkSim(small, dt_s=0.1, seed=0, entries=False)
    (vid,) = sim.add("R0C0", [[900.0, 5.0, -3.0]], [[10.0, 0.0, 0.0]])
    x = sim.index["X0C1"]
    sim.next_of[:] = x  # route this vehicle onto the switch link
    before = sim.links[sim.index["R0C0"]]
    switched_at = None
    for _ in range(400):
        q_prev = sim.to_link(sim.index["R0C0"], sim.q)
        sim.step()
        if sim.link_of[0] == x:
            switched_at = sim.to_link(sim.index["R0C0"], sim.q)
            break
        assert not in_junction(q_prev, before, sim.links[x])[0]
    assert switched_at is not None, "the vehicle never transited"
    # it switched where it is inside A1 ∩ A2, and not one step earlier
    assert in_junction(switched_at, before, sim.links[x])[0]
    assert sim.counters().transitions == 1
    # on X0C1 it flies X0C1's law: its velocity converges to X0C1's v_hat (its own frame)
    for _ in range(600):
        sim.step()
    q, p, ids = sim.states_in_link("X0C1")
    assert list(ids) == [vid]
    dv0 = np.linalg.norm(sim.links[x].v_hat_mps - sim.rot[x] @ np.array([10.0, 0.0, 0.0]))
    dv = np.linalg.norm(p[0] - sim.links[x].v_hat_mps)
    assert dv0 > 1.0  # the switch link turns: there was something to converge
    assert dv < 0.02 * dv0
    assert abs(q[0, 1]) < 20.0 and abs(q[0, 2]) < 20.0  # inside its set A


def test_vehicles_leave_at_the_exit_of_a_sink(small) -> None:  # type: ignore[no-untyped-def]
    sim = NetworkSim(small, dt_s=0.2, seed=0, entries=False)
    sim.add("R1C2", [[1100.0, 0.0, 0.0]], [[10.0, 0.0, 0.0]])
    for _ in range(30):
        sim.step()
    assert sim.n == 0
    c = sim.counters()
    assert c.exited == 1 and c.missed == 0


def test_evaluation_methods_agree(small) -> None:  # type: ignore[no-untyped-def]
    finals = []
    for method in ("batched", "per-link", "all-pairs"):
        sim = NetworkSim(small, dt_s=0.1, seed=2, method=method, entry_speed_error_mps=1.0)
        sim.populate(300, speed_error_mps=0.5)
        for _ in range(50):
            sim.step()
        finals.append((sim.q.copy(), sim.link_of.copy(), sim.counters()))
    for q, links, counters in finals[1:]:
        np.testing.assert_array_equal(links, finals[0][1])
        np.testing.assert_allclose(q, finals[0][0], rtol=0, atol=1e-9)
        assert counters == finals[0][2]


def test_deterministic_for_a_seed(small) -> None:  # type: ignore[no-untyped-def]
    runs = []
    for seed in (5, 5, 6):
        sim = NetworkSim(small, dt_s=0.2, seed=seed, entry_speed_error_mps=2.0)
        sim.populate(100)
        sim.run(20.0)
        runs.append((sim.q.copy(), sim.vid.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][0].shape != runs[2][0].shape or not np.array_equal(runs[0][0], runs[2][0])


def test_neighbours_across_links_repel(small) -> None:  # type: ignore[no-untyped-def]
    # two vehicles 4 m apart at the same point of the overlap of R0C0 and R0C1, one on each:
    # each sees the other as a neighbour although they fly different links
    sim = NetworkSim(small, dt_s=0.1, seed=0, entries=False)
    sim.add("R0C0", [[1050.0, 0.0, 0.0]], [[10.0, 0.0, 0.0]])
    sim.add("R0C1", [[50.0, 0.0, 4.0]], [[10.0, 0.0, 0.0]])
    sim.next_of[:] = -1  # keep them on their links for the check
    groups = sim._groups()
    u = sim.acceleration(sim.q, sim.p, groups)
    assert u[0, 2] < -0.1 and u[1, 2] > 0.1  # pushed apart vertically
