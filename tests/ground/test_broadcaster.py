"""Broadcaster (issue 5 item 1): bytes per link, swaps raise versions, reloads, routes."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from ground_testkit import EXAMPLES
from numpy.testing import assert_allclose

from ground.broadcaster import Broadcaster, protocol_bytes
from ground.malfunction import MalfunctionCriterion, MotionTrack
from ground.network import load_network_file, load_routes, parse_routes
from ground.station import GroundStation
from protocols import ProtocolRejected, link_to_document, parse_link, parse_network
from protocols.wire import topics


def test_protocol_bytes_round_trip_and_cover_every_link(demo_network) -> None:
    b = Broadcaster(demo_network)
    pubs = b.protocol_publications()
    assert [k for k, _ in pubs] == [
        topics.protocol_key(demo_network.name, lid) for lid in demo_network.links
    ]
    for (_, payload), link in zip(pubs, demo_network.links.values(), strict=True):
        back = parse_link(json.loads(payload))
        assert link_to_document(back) == link_to_document(link)
        assert payload == protocol_bytes(back)  # canonical: a function of the link alone


def test_swap_raises_the_version_and_keeps_a_higher_one(demo_network) -> None:
    b = Broadcaster(demo_network)
    doc = copy.deepcopy(demo_network.links["T2"].document)
    doc["v_hat_mps"] = [15, 0, 0]
    first = b.swap(doc)
    assert first.version == demo_network.links["T2"].version + 1
    again = b.swap(doc)  # the same file twice is still a new version
    assert again.version == first.version + 1
    doc["version"] = 40
    assert b.swap(doc).version == 40
    _, payload = b.protocol_publication("T2")
    assert json.loads(payload)["version"] == 40 and json.loads(payload)["v_hat_mps"] == [15, 0, 0]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"network": "elsewhere"}, "network"),
        ({"link": "ZZ"}, "link"),
        ({"v_min_mps": 50}, "v_min_mps"),
        ({"next": ["NOPE"]}, "next[0]"),
    ],
)
def test_bad_swaps_change_nothing(demo_network, change, field) -> None:
    b = Broadcaster(demo_network)
    before = b.protocol_publications()
    doc = copy.deepcopy(demo_network.links["T2"].document)
    doc.update(change)
    with pytest.raises(ProtocolRejected) as err:
        b.swap(doc)
    assert any(p.field.startswith(field) for p in err.value.problems), err.value.lines()
    assert b.protocol_publications() == before


def test_reload_versions_only_the_changed_links(demo_network) -> None:
    b = Broadcaster(demo_network)
    doc = copy.deepcopy(demo_network.document)
    doc["links"][0]["v_hat_mps"] = [18, 0, 0]
    changed = b.reload(parse_network(doc))
    first = doc["links"][0]["link"]
    assert changed == [first]
    assert b.links[first].version == demo_network.links[first].version + 1
    assert all(
        b.links[lid].version == demo_network.links[lid].version
        for lid in demo_network.links
        if lid != first
    )
    assert b.reload(parse_network(doc)) == []


def test_routes_are_checked_against_the_junctions(demo_network, tmp_path) -> None:
    routes = parse_routes({"u1": ["F1", "T1", "T2"]}, demo_network)
    b = Broadcaster(demo_network, routes)
    ((key, payload),) = b.route_publications()
    assert key == topics.route_key(demo_network.name, "u1")
    assert json.loads(payload)["links"] == ["F1", "T1", "T2"]
    with pytest.raises(ProtocolRejected) as err:
        parse_routes({"u1": ["F1", "T2"], "u2": ["XX"], "u3": []}, demo_network, "r.json")
    assert len(err.value.problems) == 3
    path = tmp_path / "routes.json"
    path.write_text("{not json")
    with pytest.raises(ProtocolRejected) as err:
        load_routes(path, demo_network)
    assert err.value.lines()[0].startswith(f"{path}: bad JSON")


def test_a_link_file_is_a_one_link_network() -> None:
    net = load_network_file(EXAMPLES / "paper-link.json")
    assert list(net.links) == ["L1"] and net.name == "purdue-demo"


def test_station_computes_lambda_once_per_protocol(demo_network) -> None:
    calls: list[str] = []

    def lam(link) -> float:  # type: ignore[no-untyped-def]
        calls.append(link.link_id)
        return 1.0

    st = GroundStation(demo_network, clock=lambda: 0.0, lambda_for=lam, c_star_for=lambda _: 8.0)
    assert set(calls) <= set(demo_network.links) and "T2" in calls
    doc = copy.deepcopy(demo_network.links["T2"].document)
    reply, pubs = st.on_swap("T2", json.dumps(doc).encode())  # same content, new version
    assert json.loads(reply)["ok"] and len(pubs) == 1
    assert calls.count("T2") == 1  # cached: the version is not part of the key
    doc["v_hat_mps"] = [15, 0, 0]
    reply, _ = st.on_swap("T2", json.dumps(doc).encode())
    assert json.loads(reply)["version"] == 3 and calls.count("T2") == 2
    reply, pubs = st.on_swap("T2", b"{")
    assert not json.loads(reply)["ok"] and pubs == []


def test_motion_track_residual_is_the_unexplained_acceleration() -> None:
    c = MalfunctionCriterion(window_s=2.0, hold_s=0.5)
    tr = MotionTrack("L1", c)
    u = np.array([0.3, -0.4, 0.0])  # the law asks for 0.5 m/s^2; the vehicle keeps its speed
    verdicts = [tr.add(0.1 * k, np.array([12.0, 0.0, 0.0]), u) for k in range(40)]
    judged = [v for v in verdicts if v is not None]
    assert judged
    assert_allclose([v.residual_mps2 for v in judged], 0.5, rtol=1e-9)
    assert_allclose(judged[0].limit_mps2, c.abs_mps2 + c.rel * 0.5)
    assert not judged[0].sustained and judged[-1].sustained
    # a vehicle that does what the law says leaves no residual
    ok = MotionTrack("L1", c)
    out = [ok.add(0.1 * k, np.array([12.0, 0.0, 0.0]) + 0.1 * k * u, u) for k in range(40)]
    assert_allclose([v.residual_mps2 for v in out if v is not None], 0.0, atol=1e-9)


def test_with_a_signer_every_publication_is_a_verifiable_envelope(demo_network, tmp_path) -> None:
    """`skylane ground --key`: what the ground puts (and answers) verifies against the key's
    trust store, and a swap is signed too."""
    from protocols.wire.keys import TrustStore, load_private_key, write_key_pair
    from protocols.wire.signing import Signer, verify_envelope

    pair = write_key_pair(tmp_path)
    signer = Signer(load_private_key(pair.private_path))
    station = GroundStation(demo_network, clock=lambda: 1.0e9, lambda_for=lambda _: 10.0,
                            signer=signer)  # fmt: skip
    store = TrustStore(tmp_path)
    for (_, payload), link in zip(
        station.protocol_publications(), demo_network.links.values(), strict=True
    ):
        got = verify_envelope(payload, store, now_unix_s=1.0e9, flown_version=None)
        assert link_to_document(got) == link_to_document(link)
        assert payload == protocol_bytes(link, signer)
    lid, link = next(iter(demo_network.links.items()))
    doc = link_to_document(link)
    reply, pubs = station.on_swap(lid, json.dumps(doc).encode())
    assert json.loads(reply)["ok"]
    swapped = verify_envelope(pubs[0][1], store, now_unix_s=1.0e9, flown_version=link.version)
    assert swapped.version == link.version + 1
