"""Two ground shards over one network through Zenoh (issue 16 item 3), on tcp/127.0.0.1.

One in-process Zenoh router; shard A serves F1, F2, T1 and shard B the rest of
examples/network-demo.json (T1's exit is T2's and B1's entrance: the junction between
them). No link is served twice, each answers protocols, admission and routes only for its
links, a vehicle near the junction is in both monitors' view while only its link's owner
alerts it, the stats topic's counts move and the per-vehicle monitor rate holds.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from ground_testkit import EXAMPLES, free_port, state_of

from ground.monitor import Monitor
from ground.network import load_network_file
from ground.shard import RateGate, ShardError, shard_of
from ground.station import GroundStation
from ground.zenoh_io import GroundNode, open_session, query_json, send_route, served_links
from protocols import Network
from protocols.document.loader import parse_network
from protocols.wire import topics
from protocols.wire.cells import state_key_at
from protocols.wire.state import VehicleState
from protocols.wire.zenoh_config import ZenohSettings, build_config
from tests.kit.waiting import wait_for

pytestmark = pytest.mark.timeout(60)

A_LINKS = ("F1", "F2", "T1")
B_LINKS = ("T2", "B1", "R1", "S1", "S2")
A_RATE_HZ = 4.0  # shard A's monitor rate; B takes every state


def _open_router() -> tuple[zenoh.Session, str]:
    """A router session on a loopback port (retried: another process may take the port)."""
    for _ in range(5):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = build_config(ZenohSettings(listen=(endpoint,)), zenoh, default_mode="router")
        try:
            return zenoh.open(config), endpoint
        except zenoh.ZError:
            continue
    raise RuntimeError("no loopback port for the router after 5 tries")


@contextlib.contextmanager
def _shard(network: Network, links: tuple[str, ...], endpoint: str, **kw: Any) -> Iterator[Any]:
    station = GroundStation(network, clock=time.time, lambda_for=lambda lk: 2.0,
                            c_star_for=lambda lk: 8.0, shard=shard_of(network, links))  # fmt: skip
    with (
        open_session(ZenohSettings(connect=(endpoint,))) as session,
        GroundNode(station, session, period_s=0.05, claim_window_s=0.2, **kw) as node,
    ):
        stop = threading.Event()
        thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
        thread.start()
        try:
            yield node
        finally:
            stop.set()
            thread.join(5.0)


class Mesh:
    def __init__(self, endpoint: str, a: Any, b: Any, client: zenoh.Session) -> None:
        self.endpoint, self.a, self.b, self.client = endpoint, a, b, client
        self.net = a.station.name
        self.links = a.station.broadcaster.links


@pytest.fixture(scope="module")
def mesh() -> Iterator[Mesh]:
    network = load_network_file(EXAMPLES / "network-demo.json")
    router, endpoint = _open_router()
    with (
        router,
        _shard(network, A_LINKS, endpoint, monitor_rate_hz=A_RATE_HZ) as a,
        _shard(network, B_LINKS, endpoint, monitor_rate_hz=0.0) as b,
        open_session(ZenohSettings(connect=(endpoint,))) as client,
    ):
        yield Mesh(endpoint, a, b, client)


def _put(client: zenoh.Session, state: VehicleState, legacy: bool = False) -> None:
    payload = state.encode()
    client.put(state_key_at(state.network, state.vehicle, state.lat_deg, state.lon_deg), payload)
    if legacy:
        client.put(topics.state_key(state.network, state.vehicle), payload)


def _alerts(node: Any, vehicle: str) -> list[tuple[str, str]]:
    return [(a.kind, a.link) for a in node.station.monitor.book.history if a.vehicle == vehicle]


def _in_view(node: Any, vehicle: str) -> Any:
    return next((v for v in node.station.snapshot().vehicles if v.vehicle == vehicle), None)


# -- ownership -----------------------------------------------------------------------------


def test_every_link_is_held_once_and_a_second_shard_for_one_is_refused(mesh: Mesh) -> None:
    assert served_links(mesh.client, mesh.net, window_s=0.5) == set(A_LINKS) | set(B_LINKS)
    network = load_network_file(EXAMPLES / "network-demo.json")
    shard = shard_of(network, ("S2", "T1"))
    station = GroundStation(network, clock=time.time, lambda_for=lambda lk: 2.0,
                            c_star_for=lambda lk: 8.0, shard=shard)  # fmt: skip
    with open_session(ZenohSettings(connect=(mesh.endpoint,))) as session:
        with pytest.raises(ShardError) as refused, GroundNode(station, session, claim_window_s=0.2):
            pass
        assert "T1" in str(refused.value) and "S2" in str(refused.value)
        # it declared nothing: the protocols of T1 still come from A alone
        replies = query_json(session, topics.protocol_key(mesh.net, "T1"), timeout_s=1.0)
    assert [k for k, _ in replies] == [topics.protocol_key(mesh.net, "T1")]


def test_unknown_link_is_named() -> None:
    network = load_network_file(EXAMPLES / "network-demo.json")
    with pytest.raises(ShardError, match="'X9' not in network"):
        shard_of(network, ["T1", "X9"])


def test_each_shard_answers_protocols_admission_and_routes_of_its_links_only(mesh: Mesh) -> None:
    net, client = mesh.net, mesh.client
    replies = query_json(client, topics.protocols_selector(net), timeout_s=1.0)
    keys = Counter(k for k, _ in replies)
    assert keys == Counter(topics.protocol_key(net, lid) for lid in A_LINKS + B_LINKS)
    assert [k for k, _ in mesh.a.station.protocol_publications()] == [
        topics.protocol_key(net, lid) for lid in A_LINKS
    ]
    t2 = mesh.links["T2"]
    request = {"vehicle": "adm", "q_m": [[0.0, 0.0, 0.0]], "p_mps": [list(t2.v_hat_mps)]}
    replies = query_json(client, topics.admission_key(net, "T2"), json.dumps(request).encode())
    assert len(replies) == 1 and replies[0][1]["granted"] is True
    assert "T2" in mesh.b.station.admissions and "T2" not in mesh.a.station.admissions
    assert set(mesh.a.station.admissions) == set(A_LINKS)
    # a route is answered (and published) by the owner of its first link, checked whole
    assert send_route(client, net, "r1", ["F1", "T1", "T2"])["ok"]  # type: ignore[index]
    assert mesh.a.station.broadcaster.routes["r1"] == ("F1", "T1", "T2")
    assert "r1" not in mesh.b.station.broadcaster.routes
    assert send_route(client, net, "r2", ["T2", "R1"])["ok"]  # type: ignore[index]
    assert "r2" in mesh.b.station.broadcaster.routes
    assert "r2" not in mesh.a.station.broadcaster.routes
    late = query_json(client, topics.routes_selector(net), timeout_s=1.0)
    assert sorted(k for k, _ in late) == [topics.route_key(net, "r1"), topics.route_key(net, "r2")]
    bad = send_route(client, net, "r3", ["T2", "F1"])
    assert bad is not None and not bad["ok"] and bad["problems"]


# -- the junction between the shards -------------------------------------------------------


def test_junction_vehicles_are_seen_by_both_and_alerted_only_by_the_owner(mesh: Mesh) -> None:
    t1, t2 = mesh.links["T1"], mesh.links["T2"]
    now = time.time

    def put_both(seq: int) -> None:
        # 10 m before T1's exit, inside, no grant: a rogue of A's T1
        _put(mesh.client, state_of(t1, "j1", [1990.0, 0.0, 0.0], t1.v_hat_mps, now(), seq))
        # 10 m into T2, 5 m through its +y wall, no grant: rogue and boundary of B's T2
        _put(mesh.client, state_of(t2, "j2", [10.0, 45.0, 0.0], t2.v_hat_mps, now(), seq))

    seq = iter(range(10_000))

    def alerted() -> bool:
        put_both(next(seq))
        a, b = _alerts(mesh.a, "j1"), _alerts(mesh.b, "j2")
        return ("rogue", "T1") in a and {("rogue", "T2"), ("boundary", "T2")} <= set(b)

    wait_for(alerted, 10.0, "A's rogue alert for j1 and B's rogue and boundary for j2", poll_s=0.1)
    for node in (mesh.a, mesh.b):
        views = {v: _in_view(node, v) for v in ("j1", "j2")}
        assert views["j1"] is not None and views["j1"].link == "T1", views
        assert views["j2"] is not None and views["j2"].link == "T2", views
    assert _alerts(mesh.b, "j1") == [] and _alerts(mesh.a, "j2") == []
    # gone quiet: stale for the owner of its link only
    wait_for(lambda: ("stale", "T1") in _alerts(mesh.a, "j1"), 5.0, "A's stale alert of j1")
    wait_for(lambda: ("stale", "T2") in _alerts(mesh.b, "j2"), 5.0, "B's stale alert of j2")
    for node, other in ((mesh.a, "j2"), (mesh.b, "j1")):
        wait_for(lambda n=node, v=other: getattr(_in_view(n, v), "stale", False), 5.0,
                 f"{other} stale in the other shard's view")  # fmt: skip
        assert _alerts(node, other) == [], (node.shard.name, _alerts(node, other))


def test_a_handover_from_another_shards_link_is_no_rogue_entry() -> None:
    network = load_network_file(EXAMPLES / "network-demo.json")
    t1, t2 = network.links["T1"], network.links["T2"]
    monitor = Monitor(network.links, owned=B_LINKS)  # B's monitor, pure
    t = 1_800_000_000.0
    for k in range(6):  # inside A's T1, then across the junction into B's T2
        q, link = ([1995.0 + 2 * k, 0, 0], t1) if k < 3 else ([2.0 * k, 0, 0], t2)
        monitor.ingest(state_of(link, "h", q, link.v_hat_mps, t + 0.1 * k, k), t + 0.1 * k)
        alerts = monitor.tick(t + 0.1 * k)
        assert alerts == [], alerts
    assert monitor.flying_in("h") == "T2"
    monitor.ingest(state_of(t2, "x", [50.0, 0, 0], t2.v_hat_mps, t + 0.7, 1), t + 0.7)
    assert [a.kind for a in monitor.tick(t + 0.7)] == ["rogue"]  # a fresh one is still caught


# -- stats and the monitor rate ------------------------------------------------------------


def test_stats_topic_is_put_every_second_and_its_counts_move(mesh: Mesh) -> None:
    docs: list[dict[str, Any]] = []
    t1 = mesh.links["T1"]
    key = topics.ground_stats_key(mesh.net, mesh.a.shard.name)
    with mesh.client.declare_subscriber(
        key, lambda s: docs.append(json.loads(s.payload.to_bytes()))
    ):
        wait_for(lambda: docs, 3.0, "a stats object of shard A")
        first = docs[-1]
        seq = iter(range(10_000))

        def moved() -> bool:
            state = state_of(t1, "st", [500.0, 0, 0], t1.v_hat_mps, time.time(), next(seq))
            _put(mesh.client, state)
            last = docs[-1]
            return last["states_received"] > first["states_received"] and last["vehicles"] >= 1

        wait_for(moved, 5.0, "shard A's stats counting the new states", poll_s=0.1)
    last = docs[-1]
    assert last["schema"] == "skylane.ground-stats/1" and last["shard"] == "F1"
    assert last["links"] == list(A_LINKS) and last["alerts"] >= first["alerts"]
    assert 0.0 <= last["tick_s_p50"] <= last["tick_s_max"]
    assert last["monitor_load"] == pytest.approx(last["tick_s_max"] / 0.05)
    assert last["t_unix_s"] > first["t_unix_s"]


def test_the_monitor_rate_holds_per_vehicle(mesh: Mesh) -> None:
    """Two vehicles at 20 Hz each on both keys: A (4 Hz) ingests ~4 states per vehicle per
    second, each vehicle alike; B (no gate) ingests every one, each once (both hear them:
    they fly the last 50 m of T1, next to B's T2)."""
    t1 = mesh.links["T1"]
    got: dict[str, Counter[str]] = {"a": Counter(), "b": Counter()}
    for name, node in (("a", mesh.a), ("b", mesh.b)):
        ingest = node.station.monitor.ingest

        def counting(state: VehicleState, now: float, _in=ingest, _c=got[name]) -> bool:
            new = _in(state, now)
            if new and state.vehicle.startswith("rate"):
                _c[state.vehicle] += 1
            return new

        node.station.monitor.ingest = counting
    vehicles, hz, seconds = ("rate0", "rate1"), 20.0, 2.0
    start = time.time()
    k = 0
    while (due := start + k / hz) < start + seconds:
        time.sleep(max(0.0, due - time.time()))  # the publisher's pace, not a wait
        for n, v in enumerate(vehicles):
            q = [1950.0 + 12.0 * k / hz, 10.0 * n, 0.0]  # heard by both shards
            _put(mesh.client, state_of(t1, v, q, t1.v_hat_mps, time.time(), k), legacy=True)
        k += 1
    sent = k
    wait_for(lambda: all(got["b"][v] == sent for v in vehicles), 3.0,
             lambda: f"B ingesting all {sent} states of each vehicle once: {got['b']}")  # fmt: skip
    for v in vehicles:
        rate = got["a"][v] / seconds
        assert abs(rate - A_RATE_HZ) <= 1.0, (v, rate, got["a"])


def test_rate_gate_passes_one_state_per_slot_per_vehicle() -> None:
    gate = RateGate(5.0)
    times = np.arange(0.0, 2.0, 0.05)  # 20 Hz for 2 s
    passed = Counter(v for t in times for v in ("a", "b") if gate.admit(v, float(t)))
    assert passed == Counter({"a": 10, "b": 10})
    assert all(RateGate(0.0).admit("a", 0.0) for _ in range(3))


def test_the_ground_of_every_link_still_alerts_a_vehicle_in_no_link_going_quiet() -> None:
    network = load_network_file(EXAMPLES / "network-demo.json")
    t1 = network.links["T1"]
    t = [1_800_000_000.0]
    stations = {
        name: GroundStation(network, clock=lambda: t[0], lambda_for=lambda lk: 2.0,
                            c_star_for=lambda lk: 8.0, shard=shard_of(network, links))
        for name, links in (("all", ()), ("a", A_LINKS))
    }  # fmt: skip
    outside = state_of(t1, "free", [500.0, 200.0, 0.0], t1.v_hat_mps, t[0], 1, claim="")
    for st in stations.values():
        st.on_state(outside.encode())
        assert st.tick() == []
    t[0] += 1.0
    kinds = {name: [a.kind for a in st.monitor.tick(t[0])] for name, st in stations.items()}
    assert kinds == {"all": ["stale"], "a": []}  # in no link, claiming none: not a shard's


def test_a_shard_reloads_and_swaps_its_own_links_only() -> None:
    network = load_network_file(EXAMPLES / "network-demo.json")
    shard = shard_of(network, A_LINKS)
    station = GroundStation(network, clock=lambda: 1.0e9, lambda_for=lambda lk: 2.0,
                            c_star_for=lambda lk: 8.0, shard=shard)  # fmt: skip
    doc = json.loads((EXAMPLES / "network-demo.json").read_text())
    for link in doc["links"]:
        if link["link"] in ("T1", "T2"):
            link["v_hat_mps"] = [14, 0, 0]
    pubs = station.reload(parse_network(doc, "edited"))
    assert [k for k, _ in pubs] == [topics.protocol_key(network.name, "T1")]
    reply, pubs = station.on_swap("T2", json.dumps(network.links["T2"].document).encode())
    assert pubs == [] and json.loads(reply)["problems"] == ["T2 is not served by this ground shard"]
