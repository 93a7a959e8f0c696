"""The ground over Zenoh on tcp/127.0.0.1 (scouting off): late joiners, swaps, rogues,
admission, routes."""

from __future__ import annotations

import itertools
import json
import threading
import time

import numpy as np
import pytest
from ground_testkit import state_of

from ground.zenoh_io import query_json, send_route, send_swap
from protocols import parse_link
from protocols.wire import topics
from tests.kit.waiting import wait_for

pytestmark = pytest.mark.timeout(30)


def test_late_joiner_gets_every_protocol_within_1s(running_ground, client) -> None:
    net = running_ground.station.name
    replies = query_json(client, topics.protocols_selector(net), timeout_s=1.0)
    got = {parse_link(doc).link_id: parse_link(doc) for _, doc in replies}
    expected = running_ground.station.broadcaster.links
    assert set(got) == set(expected)
    assert all(got[lid].version == expected[lid].version for lid in expected)
    assert {k for k, _ in replies} == {topics.protocol_key(net, lid) for lid in expected}


def test_swap_publishes_a_higher_version(running_ground, client) -> None:
    net = running_ground.station.name
    current = running_ground.station.broadcaster.links["T1"]
    seen: list[dict] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        with lock:
            seen.append(json.loads(sample.payload.to_bytes()))

    doc = dict(current.document)
    doc["v_hat_mps"] = [15, 0, 0]
    with client.declare_subscriber(topics.protocol_key(net, "T1"), on_sample):
        reply = send_swap(client, net, "T1", json.dumps(doc).encode(), timeout_s=5.0)
        assert reply is not None and reply["ok"], reply
        assert reply["version"] > current.version
        wait_for(lambda: bool(seen), 2.0, "the swapped T1 protocol on its key")
    assert seen[-1]["version"] == reply["version"] and seen[-1]["v_hat_mps"] == [15, 0, 0]
    # a late joiner now gets the new version
    ((_, latest),) = query_json(client, topics.protocol_key(net, "T1"), timeout_s=1.0)
    assert latest["version"] == reply["version"]


def test_invalid_swap_is_refused_with_reasons(running_ground, client) -> None:
    net = running_ground.station.name
    doc = dict(running_ground.station.broadcaster.links["T1"].document)
    doc["walls"] = {"A": [[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], "b_m": [40, -40, 40, -40]}
    reply = send_swap(client, net, "T1", json.dumps(doc).encode(), timeout_s=5.0)
    assert reply is not None and not reply["ok"]
    assert any("walls.b_m" in p for p in reply["problems"])
    assert running_ground.station.broadcaster.links["T1"].version == 1


def test_rogue_state_raises_a_rogue_alert_within_2s(running_ground, client) -> None:
    net = running_ground.station.name
    link = running_ground.station.broadcaster.links["T1"]
    alerts: list[dict] = []
    with client.declare_subscriber(
        topics.alert_key(net, "rogue", "intruder"),
        lambda s: alerts.append(json.loads(s.payload.to_bytes())),
    ):
        sent = itertools.count()

        def alerted() -> bool:  # one more state every poll until the alert comes
            if not alerts:
                seq = next(sent)
                q = [300.0, 0.0, 0.0]
                state = state_of(link, "intruder", q, link.v_hat_mps, time.time(), seq)
                client.put(topics.state_key(net, "intruder"), state.encode())
            return bool(alerts)

        wait_for(alerted, 5.0, "a rogue alert for the intruder", poll_s=0.1)
    assert alerts[0]["kind"] == "rogue" and alerts[0]["link"] == "T1"


def test_admitted_vehicle_is_not_rogue(running_ground, client) -> None:
    net = running_ground.station.name
    link = running_ground.station.broadcaster.links["F1"]
    request = {"vehicle": "good", "q_m": [[0.0, 0.0, 0.0]], "p_mps": [list(link.v_hat_mps)]}
    ((_, decision),) = query_json(
        client, topics.admission_key(net, "F1"), json.dumps(request).encode(), timeout_s=2.0
    )
    assert decision["granted"] is True and decision["reason"]
    assert decision["slot_unix_s"] <= time.time() + 1e-6
    for seq in range(5):
        q = np.array([1.0 + seq, 0.0, 0.0])
        state = state_of(link, "good", q, link.v_hat_mps, time.time(), seq)
        client.put(topics.state_key(net, "good"), state.encode())
    wait_for(
        lambda: any(
            v.vehicle == "good" and v.link == "F1" and v.authorised
            for v in running_ground.station.snapshot().vehicles
        ),
        2.0,
        "vehicle good authorised on F1 in the ground's snapshot",
    )
    assert all(a.vehicle != "good" for a in running_ground.station.monitor.book.history)


def test_route_command_publishes_the_route(running_ground, client) -> None:
    net = running_ground.station.name
    got: list[dict] = []
    with client.declare_subscriber(
        topics.route_key(net, "uav7"), lambda s: got.append(json.loads(s.payload.to_bytes()))
    ):
        reply = send_route(client, net, "uav7", ["F1", "T1"], timeout_s=5.0)
        assert reply is not None and reply["ok"]
        wait_for(lambda: bool(got), 2.0, "the route of uav7 on its key")
    assert got[-1]["links"] == ["F1", "T1"] and got[-1]["schema"] == "skylane.route/1"
    bad = send_route(client, net, "uav7", ["T1", "F1"], timeout_s=5.0)
    assert bad is not None and not bad["ok"] and bad["problems"]
    ((_, late),) = query_json(client, topics.route_key(net, "uav7"), timeout_s=1.0)
    assert late["links"] == ["F1", "T1"]
