"""onboard.zenoh_io against a second Zenoh peer on tcp/127.0.0.1 (the ground's role)."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import pytest
import zenoh

from onboard.types import Alert
from onboard.zenoh_io import ZenohIO, parse_route, session_config
from protocols.wire.cells import state_key_at
from protocols.wire.state import VehicleState
from protocols.wire.zenoh_config import ZenohSettings
from tests.kit.waiting import wait_for

NET = "testnet"


def _state(vehicle: str, seq: int = 0) -> VehicleState:
    return VehicleState(
        vehicle=vehicle,
        network=NET,
        link="",
        state="WAITING",
        mode="",
        t_unix_s=1.0,
        lat_deg=40.0,
        lon_deg=-86.0,
        alt_m=200.0,
        vel_ned_mps=(1.0, 2.0, 3.0),
        seq=seq,
    )


def test_parse_route() -> None:
    assert parse_route(b'["L1", "L2"]') == ("L1", "L2")
    assert parse_route(b'{"links": ["L3"]}') == ("L3",)
    doc = b'{"schema": "skylane.route/1", "network": "n", "vehicle": "v", "links": ["L1"]}'
    assert parse_route(doc, "n", "v") == ("L1",)
    assert "vehicle" in str(parse_route(doc, "n", "w"))
    for bad in (b"", b"[]", b"[1]", b'{"route": ["L1"]}', b"\xff"):
        assert isinstance(parse_route(bad), str)


@pytest.mark.timeout(60)
def test_late_joiner_gets_protocol_and_route_and_exchanges_states(  # type: ignore[no-untyped-def]
    make_doc, free_port, ground_config
) -> None:
    port = free_port()
    ground = zenoh.open(ground_config(port))
    doc = make_doc(network=NET)
    states: list[tuple[str, bytes]] = []
    alerts: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        with lock:
            states.append((str(sample.key_expr), sample.payload.to_bytes()))

    def on_alert(sample: Any) -> None:
        with lock:
            alerts.append((str(sample.key_expr), sample.payload.to_bytes()))

    def answer(query: Any) -> None:
        key = str(query.key_expr)
        if key.endswith("/protocol"):
            query.reply(f"skylane/{NET}/link/L1/protocol", json.dumps(doc))
        else:
            query.reply(f"skylane/{NET}/route/uav1", json.dumps(["L1"]))

    entities = [
        ground.declare_queryable(f"skylane/{NET}/link/L1/protocol", answer),
        ground.declare_queryable(f"skylane/{NET}/route/uav1", answer),
        ground.declare_subscriber(f"skylane/{NET}/vehicle/uav1/state", on_state),
        ground.declare_subscriber(f"skylane/{NET}/state/*/*/uav1", on_state),
        ground.declare_subscriber(f"skylane/{NET}/alert/**", on_alert),
    ]
    try:
        settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",))
        with ZenohIO(NET, "uav1", settings=settings, clock=time.time) as zio:
            zio.watch_links(["L1"])
            got: dict[str, Any] = {"offers": [], "neighbours": [], "route": None}

            def drained() -> bool:
                offers, neighbours, route, _ = zio.drain()
                got["offers"] += offers
                got["neighbours"] += neighbours
                got["route"] = route or got["route"]
                return bool(got["offers"]) and got["route"] is not None

            wait_for(drained, 10.0, "drained")
            assert got["route"] == ("L1",)
            assert got["offers"][0].document == doc
            assert got["offers"][0].key == f"skylane/{NET}/link/L1/protocol"

            # a newer version put by the ground arrives through the subscription
            ground.put(
                f"skylane/{NET}/link/L1/protocol", json.dumps(make_doc(network=NET, version=2))
            )
            # own state out (on its cell key and the legacy key); it subscribes its cells
            zio.publish_state(_state("uav1", seq=4))
            wait_for(lambda: len(states) == 2, 10.0, "own state on both keys")
            # a neighbour's state in its cell, our own echo (ignored), garbage (ignored)
            # and a state on the legacy key (no longer subscribed by an executor)
            here = state_key_at(NET, "{}", 40.0, -86.0)
            ground.put(f"skylane/{NET}/vehicle/uav4/state", _state("uav4").encode())
            ground.put(here.format("uav1"), _state("uav1").encode())
            ground.put(here.format("uav3"), b"{not json")
            ground.put(here.format("uav2"), _state("uav2").encode())

            def newer() -> bool:
                offers, neighbours, _, _ = zio.drain()
                got["offers"] += offers
                got["neighbours"] += neighbours
                return any(o.document.get("version") == 2 for o in got["offers"]) and bool(
                    got["neighbours"]
                )

            wait_for(newer, 10.0, "newer")
            assert [n.key for n in got["neighbours"]] == ["zenoh:uav2"]
            assert got["neighbours"][0].vel_ned_mps == (1.0, 2.0, 3.0)

            # own state and alerts reach the ground; the liveliness token is visible
            zio.publish_state(_state("uav1", seq=5))
            zio.publish_alert(Alert(3.0, "pilot", "mode changed to FBWA"))

            def fifth() -> list[str]:
                with lock:
                    return [k for k, b in states if json.loads(b)["seq"] == 5]

            wait_for(lambda: len(fifth()) == 2 and alerts, 10.0, "states and alerts")
            assert sorted(fifth()) == sorted(
                [here.format("uav1"), f"skylane/{NET}/vehicle/uav1/state"]
            )
            with lock:
                key, body = alerts[-1]
            assert key == f"skylane/{NET}/alert/pilot/uav1"
            assert json.loads(body)["reason"] == "mode changed to FBWA"
            tokens = [
                str(r.ok.key_expr)
                for r in ground.liveliness().get(f"skylane/{NET}/alive/*", timeout=5)
                if r.ok is not None
            ]
            assert tokens == [f"skylane/{NET}/alive/uav1"]
            _, _, _, seen = zio.drain()
            assert seen is not None  # connected to a peer: the zenoh source is alive
    finally:
        for e in entities:
            e.undeclare()
        ground.close()


@pytest.mark.timeout(60)
def test_admission_request_and_grant(free_port, ground_config) -> None:  # type: ignore[no-untyped-def]
    from onboard.types import AdmissionRequest

    port = free_port()
    ground = zenoh.open(ground_config(port))
    asked: list[dict[str, Any]] = []

    def answer(query: Any) -> None:
        req = json.loads(query.payload.to_bytes())
        asked.append(req)
        link = str(query.key_expr).split("/")[-1]
        decision = {
            "schema": "skylane.admission/1",
            "granted": link == "L1",
            "slot_unix_s": 100.0,
            "reason": "ok" if link == "L1" else "full",
            "link": link,
            "vehicles": [req["vehicle"]],
        }
        query.reply(str(query.key_expr), json.dumps(decision))

    q = ground.declare_queryable(f"skylane/{NET}/admission/*", answer)
    try:
        settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",))
        with ZenohIO(NET, "uav1", settings=settings, clock=time.time) as zio:
            wait_for(
                lambda: zio.drain()[3] is not None, 10.0, "zio.drain()[3] is not None"
            )  # connected
            zio.request_admission(AdmissionRequest("L1", (-5.0, 1.0, 0.0), (10.0, 0.0, 0.0)))
            zio.request_admission(AdmissionRequest("L2", (0.0, 0.0, 0.0), (10.0, 0.0, 0.0)))
            wait_for(lambda: zio.granted(100.0), 10.0, "zio.granted(100.0)")
            assert zio.granted(100.0) == frozenset({"L1"})
            assert zio.granted(99.0) == frozenset()  # the slot has not begun
            wait_for(lambda: len(asked) == 2, 10.0, "len(asked) == 2")
            assert asked[0]["vehicle"] == "uav1" and asked[0]["q_m"] == [[-5.0, 1.0, 0.0]]
    finally:
        q.undeclare()
        ground.close()


@pytest.mark.timeout(60)
def test_two_vehicles_connected_only_to_the_ground_see_each_others_states(  # type: ignore[no-untyped-def]
    free_port, ground_config
) -> None:
    # A vehicle that only connects is a Zenoh client, so the ground (a peer that listens)
    # routes the other vehicles' states to it. As a peer it would get the ground's own
    # publications only: the second half shows that this is what the client mode fixes.
    port = free_port()
    ground = zenoh.open(ground_config(port))
    connect = (f"tcp/127.0.0.1:{port}",)
    try:
        with (
            ZenohIO(NET, "uav1", settings=ZenohSettings(connect=connect), clock=time.time) as one,
            ZenohIO(NET, "uav2", settings=ZenohSettings(connect=connect), clock=time.time) as two,
        ):
            assert json.loads(one._config.get_json("mode")) == "client"
            wait_for(
                lambda: one.connected() and two.connected(),
                10.0,
                "one.connected() and two.connected()",
            )
            seen: list[str] = []

            def heard() -> bool:
                one.publish_state(_state("uav1", seq=len(seen)))
                two.follow(40.0, -86.0)  # subscribes the cells around it
                _, neighbours, _, _ = two.drain()
                seen.extend(n.key for n in neighbours)
                return bool(seen)

            wait_for(heard, 10.0, "heard")
            assert set(seen) == {"zenoh:uav1"}
        # the negative control: two PEERS that only connect to the ground do not hear each
        # other. b hears the ground's own put, sent after the ground got a's: had the ground
        # forwarded a's, it would have reached b first (one FIFO link ground -> b).
        conf = session_config(
            ZenohSettings(connect=connect, listen=(f"tcp/127.0.0.1:{free_port()}",))
        )
        conf.insert_json5("listen/endpoints", "[]")
        a, b = zenoh.open(conf), zenoh.open(conf)
        heard_b: list[bytes] = []
        heard_ground: list[bytes] = []
        subs = [
            b.declare_subscriber(
                f"skylane/{NET}/x", lambda s: heard_b.append(s.payload.to_bytes())
            ),
            ground.declare_subscriber(f"skylane/{NET}/x", lambda s: heard_ground.append(b"1")),
        ]
        try:

            def ground_heard() -> bool:
                a.put(f"skylane/{NET}/x", b"hello")
                return bool(heard_ground)

            wait_for(ground_heard, 10.0, "ground_heard")

            def b_heard_the_ground() -> bool:
                ground.put(f"skylane/{NET}/x", b"from the ground")
                return bool(heard_b)

            wait_for(b_heard_the_ground, 10.0, "b_heard_the_ground")
            assert b"hello" not in heard_b and b"from the ground" in heard_b
        finally:
            for sub in subs:
                sub.undeclare()
            a.close()
            b.close()
    finally:
        ground.close()
