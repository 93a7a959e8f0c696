"""Signed protocols end to end: ``skylane ground --key`` signs, ``skylane onboard --trust DIR``
flies only what a key in DIR signed (docs/signing.md, issue 6 item 1).

Over a real Zenoh peer on tcp/127.0.0.1: the ground station (``ground.GroundStation`` with a
``Signer``, ``ground.zenoh_io.GroundNode``) publishes; one executor (``onboard.runner``) beside
a fake ArduCopter over UDP receives. Forged, unsigned, replayed and revoked-key documents are
refused with a logged reason and an alert on ``alert/protocol/<vehicle>``; the previous
protocol is kept.
"""

from __future__ import annotations

import asyncio
import json
import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from ground.network import load_network_file
from ground.station import GroundStation
from ground.zenoh_io import GroundNode, open_session
from onboard.config import RunnerConfig, protocol_verifier
from onboard.protocol_cache import ProtocolCache, accept_unsigned, offer
from onboard.types import ProtocolOffer
from protocols import parse_link
from protocols.wire.keys import TrustStore, generate_private_key, load_private_key, write_key_pair
from protocols.wire.signing import Signer, canonical_json, envelope_verifier
from protocols.wire.zenoh_config import ZenohSettings
from tests.kit.waiting import async_wait_for

ROOT = Path(__file__).resolve().parents[2]
LINK_FILE = ROOT / "examples" / "paper-link.json"
NET = "purdue-demo"
PROTOCOL_KEY = f"skylane/{NET}/link/L1/protocol"


@pytest.mark.timeout(90)
def test_signed_protocols_flown_forged_unsigned_replayed_revoked_refused(
    tmp_path: Path,
    make_doc,
    free_port,
    fake_autopilot,
    fly_beside,
    caplog: pytest.LogCaptureFixture,
) -> None:  # type: ignore[no-untyped-def]
    ground_keys, trust = tmp_path / "ground-keys", tmp_path / "trust"
    pair = write_key_pair(ground_keys)
    trust.mkdir()
    shutil.copy(pair.public_path, trust)
    signer = Signer(load_private_key(pair.private_path))
    attacker = Signer(generate_private_key())
    rotated = generate_private_key()  # the ground's next key, added to the store later

    doc = make_doc()
    link = parse_link(doc)
    fake = fake_autopilot(mav_type=2, autopilot=3, custom_mode=4)  # ArduCopter, GUIDED, armed
    fake.place(link, (100.0, 0.0, 0.0), (0.0, 10.0, 0.0))
    zport, mport = free_port(), free_port()
    session = open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{zport}"]))
    station = GroundStation(
        load_network_file(LINK_FILE), clock=time.time, lambda_for=lambda _: 10.0, signer=signer
    )
    alerts: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_alert(sample: Any) -> None:
        with lock:
            alerts.append(json.loads(sample.payload.to_bytes()))

    alert_sub = session.declare_subscriber(f"skylane/{NET}/alert/protocol/uav1", on_alert)
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{mport}",
        vehicle="uav1",
        network=NET,
        route=("L1",),
        zenoh_connect=(f"tcp/127.0.0.1:{zport}",),
        trust_dir=str(trust),
    )
    v1_bytes = station.protocol_publications()[0][1]
    assert json.loads(v1_bytes)["key_id"] == signer.key_id  # the ground signs what it puts

    def swap(version: int) -> None:
        reply, pubs = station.on_swap("L1", json.dumps(make_doc(version=version)).encode())
        assert json.loads(reply)["ok"], reply
        node.publish(pubs)

    def put(payload: bytes) -> None:
        session.put(PROTOCOL_KEY, payload)

    async def refused(payload_or_action: Callable[[], None], needle: str) -> None:
        with lock:
            before = len(alerts)
        payload_or_action()
        await async_wait_for(lambda: len(alerts) > before, 15.0, "len(alerts) > before")
        with lock:
            reason = alerts[-1]["reason"]
        assert needle in reason and "previous kept" in reason, reason
        assert runner.state.cache.version("L1") == 2  # still flying v2
        assert runner.state.phase.value == "FOLLOWING"

    async def scenario() -> None:
        nonlocal runner
        async with fly_beside(fake, cfg) as runner:
            # a late joiner: v1 comes from the ground's queryable, signed
            await async_wait_for(
                lambda: runner.state.phase.value == "FOLLOWING",
                15.0,
                'runner.state.phase.value == "FOLLOWING"',
            )
            assert runner.state.cache.version("L1") == 1
            swap(2)  # a new signed version from the ground is flown
            await async_wait_for(
                lambda: runner.state.cache.version("L1") == 2,
                15.0,
                'runner.state.cache.version("L1") == 2',
            )

            envelope = json.loads(station.protocol_publications()[0][1])
            tampered = json.loads(json.dumps(envelope))
            tampered["payload"]["version"] = 3
            tampered["payload"]["v_hat_mps"] = [20, 0, 0]
            await refused(lambda: put(canonical_json(tampered)), "payload changed after signing")
            forged = attacker.sign_document(make_doc(version=3))
            await refused(lambda: put(forged), "not in the trust store")
            unsigned = json.dumps(make_doc(version=3)).encode()
            await refused(lambda: put(unsigned), "expected skylane.signed/1")
            await refused(lambda: put(v1_bytes), "v1 is not newer than the flown v2")

            (trust / f"{signer.key_id}.pub").unlink()  # revocation, no restart
            await refused(lambda: swap(3), "not in the trust store")

            # rotation: the new key's .pub in the store; a document it signs is flown
            rotated_pair = write_key_pair(tmp_path / "next-keys", rotated)
            shutil.copy(rotated_pair.public_path, trust)
            put(Signer(rotated).sign_document(make_doc(version=4)))
            await async_wait_for(
                lambda: runner.state.cache.version("L1") == 4,
                15.0,
                'runner.state.cache.version("L1") == 4',
            )

    runner: Any = None
    try:
        with GroundNode(station, session) as node, caplog.at_level(logging.WARNING):
            asyncio.run(scenario())
    finally:
        alert_sub.undeclare()
        session.close()
        fake.close()
    refusals = [r for r in caplog.records if "rejected, previous kept" in r.getMessage()]
    assert len(refusals) >= 5  # each refusal logged with its reason
    assert not any("NOT verified" in r.getMessage() for r in caplog.records)


def test_without_trust_unsigned_accepted_and_a_warning_once(
    make_doc, caplog: pytest.LogCaptureFixture
) -> None:  # type: ignore[no-untyped-def]
    cfg = RunnerConfig(mavlink="udpin://127.0.0.1:1", vehicle="uav1", network=NET)
    with caplog.at_level(logging.WARNING):
        verify = protocol_verifier(cfg)
    warnings = [r.getMessage() for r in caplog.records if "NOT verified" in r.getMessage()]
    assert warnings == ["uav1: no --trust DIR: protocols are NOT verified (unsigned documents "
                        "accepted)"]  # fmt: skip
    assert verify is accept_unsigned
    signed = json.loads(Signer(generate_private_key()).sign_document(make_doc(version=2)))
    offers = [ProtocolOffer(1.0, "file", make_doc()), ProtocolOffer(2.0, "zenoh", signed)]
    cache, report = offer(ProtocolCache(), offers[:1], 1.0, NET, verify=verify)
    assert cache.version("L1") == 1 and not report.alerts
    cache, report = offer(cache, offers[1:], 2.0, NET, verify=verify)
    assert cache.version("L1") == 2 and not report.alerts  # an envelope's payload, unchecked


def test_with_trust_unsigned_refused(tmp_path: Path, make_doc) -> None:  # type: ignore[no-untyped-def]
    verify = envelope_verifier(TrustStore(tmp_path))
    cache, report = offer(ProtocolCache(), [ProtocolOffer(1.0, "k", make_doc())], 1.0, NET,
                          verify=verify)  # fmt: skip
    assert cache.version("L1") is None
    assert [a.kind for a in report.alerts] == ["protocol"]
    assert "unsigned link document" in report.alerts[0].reason
