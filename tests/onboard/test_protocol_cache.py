"""onboard.protocol_cache: newer valid versions replace, everything else is rejected and logged."""

from __future__ import annotations

from typing import Any

from onboard.protocol_cache import ProtocolCache, offer, offer_from_bytes
from onboard.types import ProtocolOffer
from protocols.document.strict_json import MAX_DOCUMENT_BYTES
from protocols.errors import Problem

NET = "purdue-demo"
NOW = 1_765_600_000.0


def _offer(doc: Any, key: str = "skylane/purdue-demo/link/L1/protocol") -> ProtocolOffer:
    return ProtocolOffer(NOW, key, doc)


def test_first_valid_version_is_taken(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, report = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    assert cache.version("L1") == 3
    assert cache.active("L1", NOW) is not None
    assert report.replaced == ("L1",) and report.alerts == ()


def test_newer_replaces_older_and_equal_are_rejected(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    cache, report = offer(cache, [_offer(make_doc(version=4))], NOW, NET)
    assert cache.version("L1") == 4 and report.replaced == ("L1",)
    for version in (2, 4):
        changed = make_doc(version=version, K_per_s=0.2)
        cache2, report = offer(cache, [_offer(changed)], NOW, NET)
        assert cache2.version("L1") == 4
        assert cache2.links["L1"].K_per_s == cache.links["L1"].K_per_s
        assert len(report.alerts) == 1 and "not newer" in report.alerts[0].reason


def test_the_same_document_twice_is_silently_kept(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    cache2, report = offer(cache, [_offer(make_doc(version=3))], NOW, NET)
    assert cache2.links["L1"] is cache.links["L1"] and report.alerts == ()


def test_invalid_documents_are_rejected_with_reasons_and_old_kept(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    bad = [
        ("not a JSON object", "not JSON: Expecting value"),
        ("v_hat", make_doc(version=9, v_hat_mps=[10, 5, 0])),  # not parallel to the walls
        ("network", make_doc(version=9, network="elsewhere")),
        ("expired", make_doc(version=9, valid_until_unix_s=NOW - 1)),
        ("schema", make_doc(version=9, schema="skylane.link/0")),
    ]
    for needle, doc in bad:
        new, report = offer(cache, [_offer(doc)], NOW, NET)
        assert new.version("L1") == 3, needle
        assert len(report.alerts) == 1 and report.alerts[0].kind == "protocol"
        assert any(line.level == "warning" for line in report.log)
    new, report = offer(cache, [_offer(make_doc(version=9, v_hat_mps=[10, 5, 0]))], NOW, NET)
    assert "v_hat" in report.alerts[0].reason


def test_valid_from_beyond_the_skew_tolerance_is_refused(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    cache, report = offer(
        cache, [_offer(make_doc(version=4, valid_from_unix_s=NOW + 10))], NOW, NET
    )
    assert cache.version("L1") == 3
    assert "beyond the 2 s clock-skew tolerance" in report.alerts[0].reason


def test_valid_from_within_the_skew_tolerance_is_flown_at_once(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    cache, report = offer(
        cache, [_offer(make_doc(version=4, valid_from_unix_s=NOW + 1.5))], NOW, NET
    )
    assert cache.version("L1") == 4 and report.replaced == ("L1",) and not report.alerts
    assert cache.active("L1", NOW) is not None


def test_undecodable_bytes_are_refused_with_the_verifiers_reason(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(version=3))], NOW, NET)
    cases = {
        b'{"a": 1, "a": 2}': "appears twice",
        b"\xff\xfe": "not UTF-8",
        b" " * (MAX_DOCUMENT_BYTES + 1): f"the limit is {MAX_DOCUMENT_BYTES} bytes",
        b'{"a": ': "bad JSON",
    }
    for data, reason in cases.items():
        item = offer_from_bytes(NOW, "skylane/x/link/L1/protocol", data)
        new, report = offer(cache, [item], NOW, NET)
        assert new.version("L1") == 3
        assert reason in report.alerts[0].reason, (data[:20], report.alerts[0].reason)


def test_expiry_makes_the_protocol_inactive(make_doc) -> None:  # type: ignore[no-untyped-def]
    cache, _ = offer(ProtocolCache(), [_offer(make_doc(valid_until_unix_s=NOW + 5))], NOW, NET)
    assert cache.active("L1", NOW + 4.9) is not None
    assert cache.active("L1", NOW + 5) is None


def test_the_verifier_slot_can_refuse(make_doc) -> None:  # type: ignore[no-untyped-def]
    def verify(env):  # type: ignore[no-untyped-def]
        return env, [Problem("signature", "missing")]

    cache, report = offer(ProtocolCache(), [_offer(make_doc())], NOW, NET, verify=verify)
    assert cache.version("L1") is None and "signature: missing" in report.alerts[0].reason


def test_envelope_fields_are_stripped_by_the_placeholder(make_doc) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc(key_id="ground-1", signature="AAAA")
    cache, report = offer(ProtocolCache(), [_offer(doc)], NOW, NET)
    assert cache.version("L1") == 1, report.log
