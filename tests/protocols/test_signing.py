"""Signed protocols: canonical JSON, round trip, rotation, revocation, skew, replay, key files."""

from __future__ import annotations

import base64
import copy
import hashlib
import json
import os
import shutil
import stat
import struct
from pathlib import Path
from typing import Any

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from protocols import ProtocolRejected, link_to_document, parse_link
from protocols.wire.keys import (
    KeyFileError,
    TrustStore,
    load_private_key,
    load_public_key,
    private_key_from_seed,
    public_key_pem,
    write_key_pair,
)
from protocols.wire.signing import (
    SIGNED_SCHEMA,
    CanonicalError,
    Signer,
    canonical_json,
    envelope_verifier,
    key_id_of,
    open_envelope,
    sign_document,
    verify_envelope,
)

ROOT = Path(__file__).resolve().parents[2]
NOW = 1_700_000_100.0
FROM, UNTIL = 1_700_000_000, 1_700_086_400


def _doc(**changes: Any) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((ROOT / "examples" / "paper-link.json").read_text())
    doc.update(version=5, valid_from_unix_s=FROM, valid_until_unix_s=UNTIL)
    doc.update(changes)
    return doc


def _key(n: int) -> Ed25519PrivateKey:
    return private_key_from_seed(hashlib.sha256(f"test key {n}".encode()).digest())


def _trusted(*keys: Ed25519PrivateKey) -> dict[str, Any]:
    return {key_id_of(k.public_key()): k.public_key() for k in keys}


def _signed(doc: dict[str, Any] | None = None, key: Ed25519PrivateKey | None = None) -> bytes:
    return canonical_json(sign_document(_doc() if doc is None else doc, key or _key(1)))


def _refused(data: bytes, trusted: Any, **kw: Any) -> list[tuple[str, str]]:
    kw.setdefault("now_unix_s", NOW)
    kw.setdefault("flown_version", None)
    with pytest.raises(ProtocolRejected) as info:
        verify_envelope(data, trusted, **kw)
    return [(p.field, p.reason) for p in info.value.problems]


# ----------------------------------------------------------------------------- canonical JSON

# RFC 8785 appendix B: IEEE-754 bit patterns and their canonical (ECMAScript) text.
RFC8785_NUMBERS = {
    "0000000000000000": "0",
    "8000000000000000": "0",
    "0000000000000001": "5e-324",
    "8000000000000001": "-5e-324",
    "7fefffffffffffff": "1.7976931348623157e+308",
    "ffefffffffffffff": "-1.7976931348623157e+308",
    "4340000000000000": "9007199254740992",
    "c340000000000000": "-9007199254740992",
    "4430000000000000": "295147905179352830000",
    "44b52d02c7e14af5": "9.999999999999997e+22",
    "44b52d02c7e14af6": "1e+23",
    "44b52d02c7e14af7": "1.0000000000000001e+23",
    "444b1ae4d6e2ef4e": "999999999999999700000",
    "444b1ae4d6e2ef4f": "999999999999999900000",
    "444b1ae4d6e2ef50": "1e+21",
    "3eb0c6f7a0b5ed8c": "9.999999999999997e-7",
    "3eb0c6f7a0b5ed8d": "0.000001",
    "41b3de4355555553": "333333333.3333332",
    "41b3de4355555554": "333333333.33333325",
    "41b3de4355555555": "333333333.3333333",
    "41b3de4355555556": "333333333.3333334",
    "41b3de4355555557": "333333333.33333343",
    "becbf647612f3696": "-0.0000033333333333333333",
    "43143ff3c1cb0959": "1424953923781206.2",
}


@pytest.mark.parametrize(("bits", "text"), sorted(RFC8785_NUMBERS.items()))
def test_canonical_numbers_match_rfc8785(bits: str, text: str) -> None:
    value = struct.unpack(">d", bytes.fromhex(bits))[0]
    assert canonical_json(value) == text.encode()
    assert float(canonical_json(value)) == value  # and it reads back exactly


def test_canonical_keys_sort_by_utf16_and_strings_escape_like_json_stringify() -> None:
    # RFC 8785 section 3.2.3's example: the emoji (a surrogate pair) sorts before U+FB33.
    value = {"\u20ac": 1, "\r": 2, "\ufb33": 3, "1": 4, "\U0001f600": 5, "\u0080": 6, "\u00f6": 7}
    expected = '{"\\r":2,"1":4,"\u0080":6,"\u00f6":7,"\u20ac":1,"\U0001f600":5,"\ufb33":3}'
    assert canonical_json(value) == expected.encode("utf-8")
    assert canonical_json('a"\\\b\f\n\r\t\x01\x7f') == b'"a\\"\\\\\\b\\f\\n\\r\\t\\u0001\x7f"'


def test_canonical_form_ignores_formatting_and_integral_floats() -> None:
    a = json.loads('{"b": [1.0, 2.50, -0.0], "a": {"y": 1E2, "x": true}}')
    b = {"a": {"x": True, "y": 100}, "b": [1, 2.5, 0]}
    assert canonical_json(a) == canonical_json(b) == b'{"a":{"x":true,"y":100},"b":[1,2.5,0]}'


@pytest.mark.parametrize(
    ("value", "path", "reason"),
    [
        ({"x": [1, float("nan")]}, "x[1]", "NaN"),
        ({"x": {"y": float("-inf")}}, "x.y", "-Infinity"),
        ({"v": 2**53 + 1}, "v", "not exactly representable"),
        ({"v": 10**400}, "v", "not exactly representable"),
        ({"s": "a\ud800"}, "s", "lone surrogate"),
        ({1: 2}, "", "not a string"),
        ({"o": object()}, "o", "not a JSON value"),
        (
            {"d": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[0]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]},
            "d",
            "deeper",
        ),
    ],
)
def test_values_without_a_canonical_form_are_refused(value: Any, path: str, reason: str) -> None:
    with pytest.raises(CanonicalError) as info:
        canonical_json(value)
    assert info.value.path.startswith(path) and reason in info.value.reason


def test_big_integers_are_accepted_only_in_their_canonical_double_spelling() -> None:
    # A float beyond 2^53 prints as integer digits; those digits read back as the same int.
    assert canonical_json(5.752660638058194e16) == b"57526606380581940"
    assert canonical_json(57526606380581940) == b"57526606380581940"
    assert canonical_json(295147905179352830000) == b"295147905179352830000"
    for n in (2**68, 10**21, 2**53 + 1):  # their digits would not survive the trip
        with pytest.raises(CanonicalError, match="not exactly representable"):
            canonical_json(n)


# ----------------------------------------------------------------------------- round trip


def test_round_trip_gives_the_link_parse_link_gives() -> None:
    doc = _doc()
    link = verify_envelope(_signed(doc), _trusted(_key(1)), now_unix_s=NOW, flown_version=None)
    assert link.document == parse_link(doc).document == doc
    assert (link.link_id, link.version, link.network) == ("L1", 5, "purdue-demo")


def test_envelope_shape_digest_and_signature_are_as_documented() -> None:
    key = _key(1)
    env = json.loads(_signed(key=key))
    assert set(env) == {"schema", "key_id", "payload_sha256", "payload", "signature"}
    assert env["schema"] == SIGNED_SCHEMA
    raw_public = key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
    assert env["key_id"] == hashlib.sha256(raw_public).hexdigest()[:16]
    assert env["payload_sha256"] == hashlib.sha256(canonical_json(env["payload"])).hexdigest()
    signature = base64.b64decode(env["signature"])
    message = canonical_json({k: v for k, v in env.items() if k != "signature"})
    key.public_key().verify(signature, message)  # raises if docs/signing.md is wrong


def test_signing_is_deterministic_and_independent_of_key_order() -> None:
    doc = _doc()
    reordered = dict(reversed(list(copy.deepcopy(doc).items())))
    assert _signed(doc) == _signed(reordered) == _signed(doc)


def test_pretty_printed_and_reordered_envelope_still_verifies() -> None:
    env = json.loads(_signed())
    pretty = json.dumps(dict(reversed(list(env.items()))), indent=4).encode()
    link = verify_envelope(pretty, _trusted(_key(1)), now_unix_s=NOW, flown_version=None)
    assert link.version == 5


def test_signer_encodes_links_for_the_broadcaster() -> None:
    link = parse_link(_doc())
    signer = Signer(_key(2))
    data = signer.encode(link)
    got = verify_envelope(data, _trusted(_key(2)), now_unix_s=NOW, flown_version=4)
    assert got.document == link_to_document(link)
    assert json.loads(data)["key_id"] == signer.key_id
    assert signer.sign_document(_doc()) == _signed(key=_key(2))


def test_sign_refuses_an_invalid_document_with_the_validation_problems() -> None:
    with pytest.raises(ProtocolRejected) as info:
        sign_document(_doc(eps=0, K_per_s=-1), _key(1), "mine.json")
    assert {p.field for p in info.value.problems} == {"eps", "K_per_s"}
    assert info.value.source == "mine.json"


def test_document_and_verifier_adapters_agree_with_the_bytes_api() -> None:
    trusted = _trusted(_key(1))
    env = json.loads(_signed())
    link = verify_envelope(env, trusted, now_unix_s=NOW, flown_version={"L1": 4})
    assert link.version == 5
    verify = envelope_verifier(trusted)
    payload, problems = verify(env)
    assert problems == [] and payload == _doc()
    env["payload"]["version"] = 6
    payload, problems = verify(env)
    assert payload == {} and [p.field for p in problems] == ["payload_sha256"]
    assert open_envelope(env, {})[1][0].field == "key_id"


# ----------------------------------------------------------------------------- keys in use


def test_rotation_accepts_every_key_in_the_store_and_only_those() -> None:
    trusted = _trusted(_key(1), _key(2))
    for n in (1, 2):
        link = verify_envelope(_signed(key=_key(n)), trusted, now_unix_s=NOW, flown_version=None)
        assert link.version == 5
    assert _refused(_signed(key=_key(3)), trusted)[0][0] == "key_id"


def test_a_key_removed_from_the_store_stops_being_trusted_without_a_restart(
    tmp_path: Path,
) -> None:
    old, new = (
        write_key_pair(tmp_path / "ground", _key(1)),
        write_key_pair(tmp_path / "ground", _key(2)),
    )
    trust = tmp_path / "trust"
    trust.mkdir()
    store = TrustStore(trust)
    data_old, data_new = _signed(key=_key(1)), _signed(key=_key(2))
    assert _refused(data_old, store)[0][0] == "key_id"  # empty store trusts nothing

    shutil.copy(old.public_path, trust)
    shutil.copy(new.public_path, trust)
    for data in (data_old, data_new):  # the same store object sees the new files
        assert verify_envelope(data, store, now_unix_s=NOW, flown_version=None).version == 5

    (trust / old.public_path.name).unlink()  # revoke the old key
    assert _refused(data_old, store) == [
        ("key_id", f"unknown key {old.key_id!r} (not in the trust store)")
    ]
    assert verify_envelope(data_new, store, now_unix_s=NOW, flown_version=None).version == 5
    assert set(store) == {new.key_id} and len(store) == 1


def test_store_skips_misnamed_and_garbage_files_but_keeps_the_rest(tmp_path: Path) -> None:
    good = write_key_pair(tmp_path, _key(1))
    (tmp_path / "0123456789abcdef.pub").write_bytes(public_key_pem(_key(2).public_key()))
    (tmp_path / "garbage.pub").write_text("hello")
    (tmp_path / "notes.txt").write_text("not a key")
    store = TrustStore(tmp_path)
    assert set(store) == {good.key_id}
    reasons = {Path(p.field).name: p.reason for p in store.problems}
    assert "must be its key id" in reasons["0123456789abcdef.pub"]
    assert "not an Ed25519 public key" in reasons["garbage.pub"]


def test_a_key_file_replaced_in_place_is_re_read(tmp_path: Path) -> None:
    path = write_key_pair(tmp_path, _key(1)).public_path
    store = TrustStore(tmp_path)
    assert len(store) == 1
    path.write_text("tampered")
    assert len(store) == 0 and store.problems


def test_a_vanished_trust_directory_trusts_nothing(tmp_path: Path) -> None:
    trust = tmp_path / "trust"
    write_key_pair(trust, _key(1))
    store = TrustStore(trust)
    assert len(store) == 1
    shutil.rmtree(trust)
    assert _refused(_signed(), store)[0][0] == "key_id"
    with pytest.raises(KeyFileError):
        TrustStore(tmp_path / "missing")


def test_a_store_mapping_a_key_id_to_another_key_is_refused() -> None:
    trusted = {key_id_of(_key(1).public_key()): _key(2).public_key()}
    assert _refused(_signed(key=_key(1)), trusted)[0] == (
        "key_id",
        f"the trust store maps {key_id_of(_key(1).public_key())!r} to key "
        f"{key_id_of(_key(2).public_key())!r}",
    )


# ----------------------------------------------------------------------------- freshness


@pytest.mark.parametrize(
    ("ahead_s", "skew_s", "accepted"),
    [(0.0, 2.0, True), (1.9, 2.0, True), (2.0, 2.0, True), (2.1, 2.0, False), (4.0, 5.0, True)],
)
def test_valid_from_in_the_future_is_tolerated_up_to_the_skew(
    ahead_s: float, skew_s: float, accepted: bool
) -> None:
    data = _signed(_doc(valid_from_unix_s=NOW + ahead_s))
    kw: dict[str, Any] = {"now_unix_s": NOW, "flown_version": None, "skew_s": skew_s}
    if accepted:
        assert verify_envelope(data, _trusted(_key(1)), **kw).version == 5
    else:
        assert _refused(data, _trusted(_key(1)), **kw)[0][0] == "payload.valid_from_unix_s"


@pytest.mark.parametrize(
    ("flown", "accepted"), [(None, True), (0, True), (4, True), (5, False), (6, False)]
)
def test_replay_of_an_older_or_equal_version_is_refused(flown: int | None, accepted: bool) -> None:
    data, trusted = _signed(), _trusted(_key(1))
    for flown_version in (flown, {"L1": flown} if flown is not None else {"L2": 99}):
        kw: dict[str, Any] = {"now_unix_s": NOW, "flown_version": flown_version}
        if accepted:
            assert verify_envelope(data, trusted, **kw).version == 5
        else:
            assert _refused(data, trusted, **kw) == [
                ("payload.version", f"v5 is not newer than the flown v{flown} (replay or stale)")
            ]


@pytest.mark.parametrize(
    ("now", "accepted"), [(UNTIL - 0.001, True), (UNTIL, False), (UNTIL + 1, False)]
)
def test_expiry_is_at_valid_until(now: float, accepted: bool) -> None:
    data, trusted = _signed(), _trusted(_key(1))
    if accepted:
        assert verify_envelope(data, trusted, now_unix_s=now, flown_version=None).version == 5
    else:
        fields = [f for f, _ in _refused(data, trusted, now_unix_s=now)]
        assert fields == ["payload.valid_until_unix_s"]


def test_every_freshness_problem_is_reported_at_once() -> None:
    data = _signed(_doc(valid_from_unix_s=NOW + 100, valid_until_unix_s=NOW + 200))
    fields = [
        f for f, _ in _refused(data, _trusted(_key(1)), now_unix_s=NOW + 300, flown_version=5)
    ]
    assert fields == ["payload.version", "payload.valid_until_unix_s"]


# ----------------------------------------------------------------------------- key files


def test_write_key_pair_modes_contents_and_refusal_to_overwrite(tmp_path: Path) -> None:
    paths = write_key_pair(tmp_path / "k", _key(1))
    assert paths.private_path.name == f"{paths.key_id}.key"
    assert paths.public_path.name == f"{paths.key_id}.pub"
    assert stat.S_IMODE(paths.private_path.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o700
    assert key_id_of(load_private_key(paths.private_path).public_key()) == paths.key_id
    assert key_id_of(load_public_key(paths.public_path)) == paths.key_id
    before = paths.private_path.read_bytes()
    with pytest.raises(KeyFileError, match="refusing to overwrite"):
        write_key_pair(tmp_path / "k", _key(1))
    assert paths.private_path.read_bytes() == before


def test_mode_is_0600_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o077 ^ 0o777)  # a umask that would leave the owner without read
    try:
        paths = write_key_pair(tmp_path, _key(1))
    finally:
        os.umask(old)
    assert stat.S_IMODE(paths.private_path.stat().st_mode) == 0o600


def test_raw_base64_key_files_are_read_too(tmp_path: Path) -> None:
    key = _key(4)
    raw_public = key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
    (tmp_path / "k.pub").write_bytes(base64.b64encode(raw_public) + b"\n")
    (tmp_path / "k.key").write_bytes(base64.b64encode(hashlib.sha256(b"test key 4").digest()))
    assert key_id_of(load_public_key(tmp_path / "k.pub")) == key_id_of(key.public_key())
    assert key_id_of(load_private_key(tmp_path / "k.key").public_key()) == key_id_of(
        key.public_key()
    )
    with pytest.raises(KeyFileError, match="not an Ed25519 private key"):
        load_private_key(_write(tmp_path / "bad.key", b"nope"))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path
