"""The fast path over a network: junction transitions, evaluation methods, determinism, grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocols.document.geometry import in_junction
from protocols.document.link import Network
from skylane.capacity.fastnet import NetworkSim
from skylane.capacity.gridnet import grid_network, link_count

ROOT = Path(__file__).resolve().parents[2]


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


# --- the fast path and the executor path agree -----------------------------------------------
def _executor_path(link, q0, p0, dt_s, duration_s):  # type: ignore[no-untyped-def]
    """Fly the vehicles with one onboard executor each (pure step, no sockets).

    Each executor gets its own telemetry (geodetic position, NED velocity) and the others as
    Zenoh-state neighbours, every ``dt_s``; its guidance's acceleration (the protocol's u,
    in NED) is held over the step of an exact double integrator (zero-order hold).
    Returns positions (K, N, 3) in the link frame and the u the executors flew (K-1, N, 3).
    """
    from onboard.executor import step
    from onboard.guidance import ned_to_link_rotation
    from onboard.state import ExecutorConfig, Phase, initial_state
    from onboard.types import (
        AutopilotKind,
        AutopilotStatus,
        Inputs,
        NeighbourObservation,
        OwnTelemetry,
        ProtocolOffer,
    )
    from protocols.document.frames import link_to_geodetic, link_to_ned_vectors

    n = q0.shape[0]
    cfgs = [
        ExecutorConfig(f"v{i}", link.network, AutopilotKind.ARDUCOPTER, route=(link.link_id,))
        for i in range(n)
    ]
    states = [initial_state(c) for c in cfgs]
    t0 = 1_765_600_000.0
    q, p = q0.copy(), p0.copy()
    qs, us = [q.copy()], []
    for k in range(round(duration_s / dt_s)):
        now = t0 + k * dt_s
        lat, lon, alt = link_to_geodetic(q, link)
        vel = link_to_ned_vectors(p, link, lat_deg=lat, lon_deg=lon)
        seen = [
            NeighbourObservation("zenoh", f"v{j}", now, float(lat[j]), float(lon[j]),
                                 float(alt[j]), tuple(float(x) for x in vel[j]))
            for j in range(n)
        ]  # fmt: skip
        u = np.zeros((n, 3))
        for i in range(n):
            tel = OwnTelemetry(now, float(lat[i]), float(lon[i]), float(alt[i]),
                               tuple(float(x) for x in vel[i]))  # fmt: skip
            inputs = Inputs(
                tel,
                AutopilotStatus(now, "GUIDED", True),
                neighbours=tuple(o for j, o in enumerate(seen) if j != i),
                protocols=(ProtocolOffer(t0, "test", link.document),) if k == 0 else (),
                source_seen_s=(("zenoh", now),),
            )
            states[i], out = step(states[i], inputs, now, cfgs[i])
            assert states[i].phase is Phase.FOLLOWING, (states[i].phase, states[i].failsafe_reason)
            assert out.guidance is not None
            rot = ned_to_link_rotation(tel, link)
            u[i] = np.asarray(out.guidance.accel_ned_mps2) @ rot
        q = q + p * dt_s + 0.5 * u * dt_s**2
        p = p + u * dt_s
        qs.append(q.copy())
        us.append(u)
    return np.array(qs), np.array(us)


def _fast_path(link, q0, p0, dt_s, duration_s, *, rk4):  # type: ignore[no-untyped-def]
    """The same vehicles in NetworkSim: its RK4 step, or its law held over each step."""
    net = Network(link.network, {link.link_id: link})
    sim = NetworkSim(net, dt_s=dt_s, seed=0, entries=False)
    sim.add(link.link_id, q0, p0)
    qs, us = [sim.to_link(0, sim.q)], []
    for _ in range(round(duration_s / dt_s)):
        if rk4:
            sim.step()
        else:
            u = sim.acceleration(sim.q, sim.p, sim._groups())
            sim.q = sim.q + sim.p * dt_s + 0.5 * u * dt_s**2
            sim.p = sim.p + u * dt_s
            us.append(u @ sim.rot[0].T)
        qs.append(sim.to_link(0, sim.q))
    return np.array(qs), (np.array(us) if us else None)


@pytest.mark.timeout(300)
def test_fast_path_and_executor_path_agree() -> None:
    from protocols import load_link

    link = load_link(ROOT / "examples" / "paper-link.json")
    # three vehicles closer than r* (pair terms act), one in the wall layer (|z| > 20 m)
    q0 = np.array([[100.0, 5.0, 0.0], [106.0, -2.0, 3.0], [98.0, 9.0, -26.0]])
    p0 = np.array([[11.0, 0.5, 0.0], [9.5, -0.3, 0.2], [10.0, 0.0, 0.8]])
    dt, duration = 0.1, 20.0
    q_ex, u_ex = _executor_path(link, q0, p0, dt, duration)
    # the same integrator: the executor flies the fast path's law, up to its NED -> link
    # rotation cached per 0.001 deg cell (onboard.guidance: the frame turns <= 1.6e-5 rad in
    # a cell, so u moves by <= K |p| 1.6e-5 ~ 2e-5 m/s^2, and q by ~1e-4 m in 20 s)
    q_zoh, u_zoh = _fast_path(link, q0, p0, dt, duration, rk4=False)
    np.testing.assert_allclose(u_ex, u_zoh, rtol=0, atol=5e-5)
    np.testing.assert_allclose(q_ex, q_zoh, rtol=0, atol=2e-3)
    # against the fast path's RK4: the difference is the hold's integration error, O(dt)
    err = [
        np.abs(_fast_path(link, q0, p0, h, duration, rk4=True)[0][-1] - q_zoh_h[-1]).max()
        for h, q_zoh_h in (
            (dt, q_zoh),
            (dt / 2, _fast_path(link, q0, p0, dt / 2, duration, rk4=False)[0]),
        )
    ]
    # (measured 0.68 m at dt = 0.1 s and 0.33 m at 0.05 s after 20 s and ~200 m flown)
    assert err[0] < 1.0
    assert 1.6 < err[0] / err[1] < 2.5  # first order in dt: it is the hold's integration error
    assert np.abs(q_ex[-1] - q_ex[0]).max() > 150.0  # they did fly
