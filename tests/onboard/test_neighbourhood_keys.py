"""Issue 16 item 1: an executor hears every neighbour within r* across every kind of junction of
``examples/network-demo.json``, at an entrance approach and in the free airspace around the
network, and not the far traffic; and it watches its route's ground shards.

(a) pure: vehicles moving through each junction, each publishing its state's cell key and
following its neighbourhood (``protocols.wire.cells.resubscribe``) at 10 Hz; at every step,
each pair within r* has the publisher's last cell in the subscriber's last subscribed set.
(b) through Zenoh on 127.0.0.1: real ``onboard.zenoh_io.ZenohIO`` edges, clients of a router
(``skylane.router_io``), placed on both sides of a merge and a split: neighbours within r*
are received, a far vehicle's states are not (while a subscriber of the legacy selector, an
older receiver, still gets every state).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from scipy.spatial import cKDTree

from onboard.ground_watch import GroundWatch
from onboard.zenoh_io import ZenohIO
from protocols import load_network
from protocols.document.frames import LinkFrame, geodetic_to_ecef
from protocols.document.link import Link, Network
from protocols.wire import cells, topics
from protocols.wire.state import VehicleState
from protocols.wire.zenoh_config import ZenohSettings
from skylane.router_io import Router
from tests.kit.waiting import wait_for

NET = "purdue-demo"
NETWORK = load_network("examples/network-demo.json")
R_STAR_M = max(link.r_star_m for link in NETWORK.links.values())


def _length_m(link: Link) -> float:
    return float(link.exit.b_m[0])


def _groups(network: Network) -> dict[str, list[tuple[str, float, float]]]:
    """Where vehicles start, per kind of place: (link, first x, last x) ranges, m. Each
    junction's group holds every upstream and downstream link that meets there (a merge's
    two upstreams, a split's two downstreams), ending or starting within 150 m of it."""
    groups: dict[str, list[tuple[str, float, float]]] = {}
    for up, down in network.junctions:
        ups = [u for u, d in network.junctions if d == down]
        downs = [d for u, d in network.junctions if u == up]
        kind = "merge" if len(ups) > 1 else "split" if len(downs) > 1 else "straight"
        ranges = [
            (u, _length_m(network.links[u]) - 150.0, _length_m(network.links[u])) for u in ups
        ]
        ranges += [(d, 0.0, 150.0) for d in downs]
        groups[f"{kind} {'+'.join(ups)}->{'+'.join(downs)}"] = ranges
    entrances = [lid for lid in network.links if all(d != lid for _, d in network.junctions)]
    exits = [lid for lid, link in network.links.items() if not link.next_links]
    # the approach to an entrance and the free airspace before it, and after an exit
    groups["entrance " + "+".join(entrances)] = [(e, -250.0, 20.0) for e in entrances]
    groups["exit " + "+".join(exits)] = [
        (e, _length_m(network.links[e]) - 20.0, _length_m(network.links[e]) + 100.0) for e in exits
    ]
    return groups


def _positions(
    q_by_link: list[tuple[Link, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat, lon, ecef) of link-frame positions, stacked in order."""
    lat, lon, ecef = [], [], []
    for link, q in q_by_link:
        la, lo, al = LinkFrame.of(link).to_geodetic(q)
        lat.append(la)
        lon.append(lo)
        ecef.append(geodetic_to_ecef(la, lo, al))
    return np.concatenate(lat), np.concatenate(lon), np.concatenate(ecef)


@pytest.mark.parametrize("group", sorted(_groups(NETWORK)))
def test_every_pair_within_r_star_is_subscribed_across_junctions(group: str) -> None:
    rng = np.random.default_rng(sum(map(ord, group)))
    ranges = _groups(NETWORK)[group]
    radius_m = cells.neighbourhood_radius_m([R_STAR_M])  # they hold the network's protocols
    per_link = 10
    starts: list[tuple[Link, np.ndarray, np.ndarray]] = []
    for link_id, x0, x1 in ranges:
        link = NETWORK.links[link_id]
        q = np.column_stack([rng.uniform(x0, x1, per_link), rng.uniform(-20, 20, per_link),
                             rng.uniform(-10, 10, per_link)])  # fmt: skip
        v = np.column_stack([rng.uniform(link.v_min_mps, link.v_max_mps, per_link),
                             rng.uniform(-2, 2, per_link), np.zeros(per_link)])  # fmt: skip
        v[::4, 0] *= -1.0  # some fly against the flow: closing at up to 2 v_max
        starts.append((link, q, v))
    held: list[frozenset[cells.Cell]] = []
    pub_cell: list[cells.Cell] = []
    checked = 0
    for k in range(50):  # 5 s at 10 Hz
        t = 0.1 * k
        lat, lon, ecef = _positions([(link, q + v * t) for link, q, v in starts])
        if k > 0:  # what each one subscribed and published 0.1 s ago, against where all are now
            for a, b in cKDTree(ecef).query_pairs(R_STAR_M):
                for sub, pub in ((a, b), (b, a)):
                    assert pub_cell[pub] in held[sub], (group, t, sub, pub)
                    checked += 1
        if not held:
            held = [frozenset()] * len(lat)
        held = [
            (h | add) - drop
            for h, (add, drop) in (
                (h, cells.resubscribe(h, la, lo, radius_m))
                for h, la, lo in zip(held, lat.tolist(), lon.tolist(), strict=True)
            )
        ]
        pub_cell = [
            cells.cell_of(la, lo) for la, lo in zip(lat.tolist(), lon.tolist(), strict=True)
        ]
    assert checked > 50  # the group brought vehicles within r* of each other


def test_a_subscribed_set_is_a_neighbourhood_not_the_network() -> None:
    link = NETWORK.links["T1"]
    la, lo, _ = LinkFrame.of(link).to_geodetic([[1000.0, 0.0, 0.0]])
    held, _ = cells.resubscribe(frozenset(), float(la[0]), float(lo[0]), 40.5)
    assert 4 <= len(held) <= 12
    # a vehicle 500 m down the link is in none of them
    la2, lo2, _ = LinkFrame.of(link).to_geodetic([[1500.0, 0.0, 0.0]])
    assert cells.cell_of(float(la2[0]), float(lo2[0])) not in held
    # hysteresis: 30 m on, the cells behind are kept until beyond R + 20 m
    la3, lo3, _ = LinkFrame.of(link).to_geodetic([[1030.0, 0.0, 0.0]])
    add, drop = cells.resubscribe(held, float(la3[0]), float(lo3[0]), 40.5)
    assert drop <= held and len(drop) < len(held) and add.isdisjoint(held)
    far, _ = cells.resubscribe(frozenset(), float(la2[0]), float(lo2[0]), 40.5)
    add, drop = cells.resubscribe(held, float(la2[0]), float(lo2[0]), 40.5)
    assert drop == held - far and add == far - held


# -- the ground's liveliness for one vehicle (pure) ---------------------------------------


def test_ground_watch_is_up_while_every_route_link_is_held() -> None:
    g = GroundWatch()
    assert g.up() is None and g.seen_s(1.0) is None  # no ground yet
    assert g.link("L1", True, 2.0) == (None, True)  # before a route: any link
    assert g.follow(("L1", "L2"), 3.0) == (True, False)  # L2 not held: down
    assert g.seen_s(4.0) == 3.0 and g.missing() == ("L2",)
    assert g.link("L2", True, 5.0) == (False, True)  # back: the edge asks again
    assert g.seen_s(6.0) == 6.0
    g.link("L9", False, 7.0)  # another shard's link: nothing changes
    assert g.up() is True
    assert g.link("L1", False, 8.0) == (True, False)
    assert g.seen_s(9.0) == 8.0
    g.ground_alive(True, 9.5)  # a sharded ground's ground/alive does not count
    assert g.up() is False


def test_ground_watch_an_older_ground_only_has_ground_alive() -> None:
    g = GroundWatch()
    g.follow(("L1",), 1.0)
    assert g.ground_alive(True, 2.0) == (None, True)
    assert g.ground_alive(False, 3.0) == (True, False)
    assert g.seen_s(4.0) == 3.0
    assert g.ground_alive(True, 5.0) == (False, True)


# -- through Zenoh ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    with Router(ZenohSettings(listen=("tcp/127.0.0.1:0",))) as r:
        yield r.info().listen[0]


def _state(vehicle: str, lat: float, lon: float, seq: int, east_mps: float) -> VehicleState:
    return VehicleState(vehicle=vehicle, network=NET, link="", state="FOLLOWING", mode="GUIDED",
                        t_unix_s=1000.0 + seq, lat_deg=lat, lon_deg=lon, alt_m=200.0,
                        vel_ned_mps=(0.0, east_mps, 0.0), seq=seq)  # fmt: skip


def _at(link_id: str, x_m: float, y_m: float = 0.0) -> tuple[float, float]:
    la, lo, _ = LinkFrame.of(NETWORK.links[link_id]).to_geodetic([[x_m, y_m, 0.0]])
    return float(la[0]), float(lo[0])


@pytest.mark.timeout(60)
def test_through_zenoh_neighbours_are_heard_and_far_traffic_is_not(router: str) -> None:
    places = {
        # the merge (F1's and F2's tubes reach into T1's): F1, F2 and the start of T1
        "a": _at("F1", 1115.0),
        "b": _at("F2", 1115.0, 2.0),
        "c": _at("T1", 3.0),
        # the split (T1's tube reaches past T2's and B1's starts): T2, B1 and T1's end
        "d": _at("T2", 4.0),
        "e": _at("B1", 3.0, -1.0),
        "f": _at("T1", 1958.0),
        "far": _at("R1", 400.0),
    }
    ecef: dict[str, np.ndarray] = {}
    near: dict[str, set[str]] = {}

    def placed() -> None:
        """Where each vehicle is, and who is within r* of it."""
        ecef.update({v: geodetic_to_ecef(la, lo, 200.0)[0] for v, (la, lo) in places.items()})
        near.update({v: {w for w in places if w != v and np.linalg.norm(ecef[v] - ecef[w])
                         <= R_STAR_M} for v in places})  # fmt: skip

    placed()
    assert near["a"] >= {"b", "c"} and near["d"] >= {"e", "f"} and near["far"] == set()
    settings = ZenohSettings(connect=(router,))
    heard: dict[str, set[str]] = {v: set() for v in places}
    legacy: set[str] = set()
    lock = threading.Lock()
    monitor = zenoh.open(_client(router))
    subs = [
        monitor.declare_subscriber(topics.states_selector(NET), lambda s: _note(lock, legacy, s)),
    ]
    edges = {v: ZenohIO(NET, v, clock=time.time, settings=settings) for v in places}
    try:
        for edge in edges.values():
            edge.__enter__()
            edge.hold_protocols(NETWORK.links.values())
        seq = [0]

        def publish(who: list[str], east_mps: float = 10.0) -> None:
            seq[0] += 1
            for v in who:
                edges[v].publish_state(_state(v, *places[v], seq[0], east_mps))

        def drain() -> None:
            for v, edge in edges.items():
                heard[v] |= {n.neighbour_id for n in edge.drain()[1]}

        def everyone_hears_its_neighbours() -> bool:
            publish(list(places))
            drain()
            return all(heard[v] >= near[v] for v in places)

        wait_for(everyone_hears_its_neighbours, 15.0, lambda: f"neighbours: heard {heard}")
        # the far vehicle's states went out (the legacy subscriber has them) ...
        publish(["far"])
        wait_for(lambda: "far" in _copy(lock, legacy), 5.0, "the far state on the legacy key")
        # ... and a sentinel from every other vehicle, sent after the router had the far
        # one, reached its neighbours: had the far state been routed to them it would have
        # arrived first (one FIFO path router -> client)
        publish([v for v in places if v != "far"], east_mps=11.0)  # the sentinels
        got: dict[str, set[str]] = {v: set() for v in places}

        def sentinels() -> bool:
            for v, edge in edges.items():
                for n in edge.drain()[1]:
                    heard[v].add(n.neighbour_id)
                    if n.vel_ned_mps[1] == 11.0:
                        got[v].add(n.neighbour_id)
            return all(got[v] >= near[v] for v in places if v != "far")

        wait_for(sentinels, 10.0, lambda: f"sentinels: got {got}")
        for v in places:
            assert heard[v] <= set(places) - {v}
            assert ("far" in heard[v]) == (v in near["far"]), (v, heard[v])
            # what it hears is its neighbourhood: within R + 20 m + a cell's diagonal
            for w in heard[v]:
                assert np.linalg.norm(ecef[v] - ecef[w]) < 40.5 + 20.0 + 70.0, (v, w)
        assert heard["far"] == set()
        assert all(0 < len(e.subscribed_cells) <= 12 for e in edges.values())
        # moving on: the far vehicle flies to the merge, drops its old cells, hears a and b
        old = edges["far"].subscribed_cells
        places["far"] = _at("F1", 1115.0, -3.0)
        placed()
        assert near["far"] >= {"a", "b"}
        wait_for(everyone_hears_its_neighbours, 15.0, lambda: f"after the move: {heard}")
        assert edges["far"].subscribed_cells.isdisjoint(old)
        assert edges["far"].undeclared == len(old)
    finally:
        for edge in edges.values():
            edge.close()
        for sub in subs:
            sub.undeclare()
        monitor.close()


def _client(endpoint: str) -> Any:
    from onboard.zenoh_io import session_config

    return session_config(ZenohSettings(connect=(endpoint,)))


def _note(lock: threading.Lock, into: set[str], sample: Any) -> None:
    with lock:
        into.add(topics.last_segment(str(sample.key_expr), -2))


def _copy(lock: threading.Lock, of: set[str]) -> set[str]:
    with lock:
        return set(of)


@pytest.mark.timeout(60)
def test_the_ground_is_up_while_the_shards_of_its_route_hold_their_links(router: str) -> None:
    ground = zenoh.open(_client(router))
    asked: list[str] = []
    queryable = ground.declare_queryable(
        topics.protocol_key(NET, "L2"), lambda q: asked.append(str(q.key_expr))
    )
    tokens = {k: ground.liveliness().declare_token(topics.ground_link_key(NET, k))
              for k in ("L1", "L2", "L3")}  # fmt: skip
    alive = ground.liveliness().declare_token(topics.GROUND_ALIVE.key(NET))
    zio = ZenohIO(NET, "uav1", clock=time.time, settings=ZenohSettings(connect=(router,)))
    try:
        with zio:
            zio.watch_links(["L1", "L2"])
            wait_for(lambda: len(asked) == 1, 10.0, "the protocol get")

            def up() -> bool:
                seen = zio.ground_seen()
                return bool(seen) and time.time() - seen[0][1] < 0.5

            wait_for(up, 10.0, "the ground up")
            tokens.pop("L3").undeclare()  # another route's shard stops: still up
            tokens.pop("L2").undeclare()  # this route's stops: down, though ground/alive stays
            wait_for(lambda: not up(), 10.0, "the ground down for uav1")
            gone_s = zio.ground_seen()[0][1]
            wait_for(lambda: time.time() - gone_s > 0.3, 2.0, "time to pass")
            assert zio.ground_seen()[0][1] == gone_s  # last seen when L2's token went
            tokens["L2"] = ground.liveliness().declare_token(topics.ground_link_key(NET, "L2"))
            wait_for(up, 10.0, "the ground back")
            zio.drain()  # the edge asks the protocols again (a late joiner)
            wait_for(lambda: len(asked) == 2, 10.0, "the protocol asked again")
    finally:
        for token in [*tokens.values(), alive]:
            token.undeclare()
        queryable.undeclare()
        ground.close()
