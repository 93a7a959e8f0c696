"""Hypothesis fuzzing of the protocol parser and verifier, structured and byte-level.

Properties: nothing but :class:`ProtocolRejected` ever escapes; an authentic document is
accepted exactly when the foundation's validation and the freshness rules accept it; a byte
mutation that still verifies never changes what is flown; valid signed documents always
verify. A short run is part of the normal suite; ``SKYLANE_FUZZ=long`` runs 10^4 examples
per property (``make fuzz``).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from protocols import ProtocolRejected, load_link, parse_link
from protocols.wire.keys import private_key_from_seed
from protocols.wire.signing import (
    CanonicalError,
    _seal,
    canonical_json,
    decode_json,
    freshness_problems,
    key_id_of,
    sign_document,
    verify_envelope,
)

LONG = os.environ.get("SKYLANE_FUZZ", "") == "long"
EXAMPLES = 10_000 if LONG else 40
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
TIMEOUT = pytest.mark.timeout(7200 if LONG else 120)

KEY = private_key_from_seed(hashlib.sha256(b"fuzz key").digest())
TRUSTED = {key_id_of(KEY.public_key()): KEY.public_key()}
NOW = 1_700_000_100.0
PAPER_LINK = Path(__file__).resolve().parents[2] / "examples" / "paper-link.json"
BASE: dict[str, Any] = {  # the paper's link, version 5, valid for a day around NOW
    **json.loads(PAPER_LINK.read_text()),
    "version": 5,
    "valid_from_unix_s": 1_700_000_000,
    "valid_until_unix_s": 1_700_086_400,
    "next": ["L2"],
}
GOOD = canonical_json(_seal(BASE, KEY))


def _outcome(data: bytes, flown: int | None = 4, now: float = NOW) -> Any:
    """The link verified from ``data``, or the ProtocolRejected; anything else propagates."""
    try:
        return verify_envelope(data, TRUSTED, now_unix_s=now, flown_version=flown)
    except ProtocolRejected as exc:
        assert exc.problems, "a refusal must say why"
        assert all(isinstance(p.field, str) and p.reason for p in exc.problems)
        return exc


# ----------------------------------------------------------------------------- values

names = st.text(
    alphabet=st.characters(codec="utf-8") | st.sampled_from("\x00\x07\n\r\t/*$?#\u2028"),
    max_size=12,
)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, 2**53 + 1, -0.0, 1e21, 40, 1000, 10.0]),
    names,
)
json_values = st.recursive(
    scalars,
    lambda c: st.lists(c, max_size=4) | st.dictionaries(names, c, max_size=4),
    max_leaves=12,
)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


ALL_PATHS = [p for p in _paths(BASE) if p]


@st.composite
def mutated_documents(draw: st.DrawFn) -> dict[str, Any]:
    """The base link with a few members replaced, deleted or added, anywhere in the tree."""
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(ALL_PATHS))
        parent: Any = doc
        try:
            for part in path[:-1]:
                parent = parent[part]
            op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
            if op == "replace":
                parent[path[-1]] = draw(json_values)
            elif op == "delete":
                del parent[path[-1]]
            elif isinstance(parent, dict):
                parent[draw(names)] = draw(json_values)
            elif isinstance(parent, list):
                parent.append(draw(json_values))
        except (KeyError, IndexError, TypeError):
            continue  # an earlier step removed or retyped this path
    return doc


def _envelope_bytes(payload: Any) -> bytes:
    """Sign ``payload`` when it has a canonical form, else an envelope the verifier must
    refuse (a signature cannot exist for it)."""
    try:
        return canonical_json(_seal(payload, KEY))
    except CanonicalError:
        envelope = {
            "schema": "skylane.signed/1",
            "key_id": key_id_of(KEY.public_key()),
            "payload_sha256": "0" * 64,
            "payload": payload,
            "signature": "A" * 86 + "==",
        }
        try:
            return json.dumps(envelope, allow_nan=True, ensure_ascii=False).encode("utf-8")
        except (UnicodeEncodeError, ValueError, TypeError, RecursionError):
            return json.dumps(envelope, allow_nan=True).encode("ascii")


# ----------------------------------------------------------------------------- structured


@TIMEOUT
@FUZZ
@given(json_values)
@example(6.434103473098403e16)
@example({"\U0001f600": [1.0, -0.0, 1e21, 5e-324], "\ufb33": "\x00\u2028"})
def test_canonical_json_round_trips_or_refuses(value: Any) -> None:
    try:
        data = canonical_json(value)
    except CanonicalError as exc:
        assert exc.reason
        return
    decoded = json.loads(data)
    assert canonical_json(decoded) == data  # idempotent
    assert _same_json(decoded, value)


def _same_json(a: Any, b: Any) -> bool:
    """Equal as JSON values, numbers as IEEE doubles (JCS reads ``57526606380581940`` as the
    double 5.752660638058194e16, which Python's int would not equal exactly)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return a == b if isinstance(a, int) and isinstance(b, int) else float(a) == float(b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_json(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_json(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


@TIMEOUT
@FUZZ
@given(mutated_documents(), st.one_of(st.none(), st.integers(0, 10)))
def test_authentic_documents_are_accepted_exactly_when_valid(
    doc: dict[str, Any], flown: int | None
) -> None:
    got = _outcome(_envelope_bytes(doc), flown)
    try:
        # judged as the receiver sees it: the canonical bytes on the wire, where 1.0 and 1
        # are the same number (RFC 8785), so {"entries_per_period": 1.0} is the integer 1
        link = parse_link(json.loads(canonical_json(doc)))
        valid = not freshness_problems(link, now_unix_s=NOW, flown_version=flown)
    except (ProtocolRejected, CanonicalError):
        valid = False  # CanonicalError: no signature can exist for it (NaN, 2^53 + 1, ...)
    if valid:
        assert not isinstance(got, ProtocolRejected), got
        assert got.document == json.loads(canonical_json(doc))
    else:
        assert isinstance(got, ProtocolRejected)


@TIMEOUT
@FUZZ
@given(mutated_documents())
def test_sign_document_signs_only_valid_documents(doc: dict[str, Any]) -> None:
    try:
        envelope = sign_document(doc, KEY)
    except ProtocolRejected:
        return
    link = verify_envelope(
        canonical_json(envelope), TRUSTED, now_unix_s=NOW, flown_version=None, skew_s=math.inf
    )
    assert link.document == envelope["payload"]


# A generator of valid documents: every choice inside the rules of protocols/document/schema.py.
valid_names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9._-]{0,20}", fullmatch=True)
unit = st.floats(0.0, 1.0)


@st.composite
def valid_documents(draw: st.DrawFn) -> tuple[dict[str, Any], float]:
    d_hat_b = draw(st.floats(1.0, 50.0))
    half_y, half_z = (d_hat_b + draw(st.floats(0.5, 300.0)) for _ in range(2))
    scale = draw(st.floats(0.5, 10.0))
    length = draw(st.floats(1.0, 10_000.0))
    v_min = draw(st.floats(0.5, 20.0))
    v_max = v_min + draw(st.floats(1.0, 40.0))
    speed = v_min + (v_max - v_min) * draw(st.floats(0.01, 0.99))
    d_hat = draw(st.floats(2.0, 50.0))
    valid_from = draw(st.floats(0.0, 4e9))
    duration = draw(st.floats(1.0, 1e7))
    link = draw(valid_names)
    doc = {
        "schema": "skylane.link/1",
        "network": draw(valid_names),
        "link": link,
        "version": draw(st.integers(1, 2**53)),
        "valid_from_unix_s": valid_from,
        "valid_until_unix_s": valid_from + duration,
        "origin": {
            "lat_deg": draw(st.floats(-89.0, 89.0)),
            "lon_deg": draw(st.floats(-180.0, 180.0)),
            "alt_m": draw(st.floats(-100.0, 5000.0)),
        },
        "axes": draw(st.just("ENU") | st.builds(lambda y: {"yaw_deg": y}, st.floats(-360, 360))),
        "walls": {
            "A": [[0, scale, 0], [0, -scale, 0], [0, 0, 1], [0, 0, -1]],
            "b_m": [scale * half_y, scale * half_y, half_z, half_z],
        },
        "entrance": {"A": [[-1, 0, 0]], "b_m": [0]},
        "exit": {"A": [[1, 0, 0]], "b_m": [length]},
        "v_hat_mps": [speed, 0, 0],
        "v_max_mps": v_max,
        "v_min_mps": v_min,
        "d_min_m": d_hat * draw(st.floats(0.05, 0.9)),
        "d_hat_m": d_hat,
        "d_b_min_m": d_hat_b * draw(st.floats(0.0, 0.9)),
        "d_hat_b_m": d_hat_b,
        "K_per_s": draw(st.floats(0.01, 10.0)),
        "eps": draw(st.floats(0.01, 5.0)),
        "entry_period_s": draw(st.floats(1.0, 1000.0)),
        "entries_per_period": draw(st.integers(1, 100)),
        "next": draw(st.lists(valid_names.filter(lambda n: n != link), unique=True, max_size=3)),
    }
    now = valid_from + duration * draw(st.floats(0.0, 0.999))
    return doc, now


@TIMEOUT
@FUZZ
@given(valid_documents())
def test_valid_signed_documents_always_verify(case: tuple[dict[str, Any], float]) -> None:
    doc, now = case
    data = canonical_json(sign_document(doc, KEY))
    link = verify_envelope(data, TRUSTED, now_unix_s=now, flown_version=doc["version"] - 1)
    assert link.document == json.loads(canonical_json(doc))
    assert link.version == doc["version"]


# ----------------------------------------------------------------------------- byte level


@st.composite
def mutated_bytes(draw: st.DrawFn) -> bytes:
    data = bytearray(draw(st.sampled_from([GOOD, json.dumps(json.loads(GOOD), indent=2).encode()])))
    for _ in range(draw(st.integers(1, 4))):
        n = len(data)
        at = draw(st.integers(0, max(n - 1, 0)))
        op = draw(st.sampled_from(["flip", "set", "delete", "insert", "duplicate", "truncate"]))
        if op == "flip" and n:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and n:
            data[at] = draw(st.sampled_from(b'"{}[],:0123456789.eE+-\\ntfu\x00\xff '))
        elif op == "delete":
            del data[at : at + draw(st.integers(1, 16))]
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif op == "duplicate":
            data[at:at] = data[at : at + draw(st.integers(1, 64))]
        else:
            del data[at:]
    return bytes(data)


@TIMEOUT
@FUZZ
@given(mutated_bytes())
@example(b"[" * 50_000)
@example(b'{"version": ' + b"9" * 5000 + b"}")
@example(GOOD.replace(b'"eps":0.9', b'"eps":0.9,"eps":0.9'))
@example(GOOD.replace(b'"L1"', b'"L\\u0031"'))
def test_mutated_bytes_are_refused_or_mean_the_same(data: bytes) -> None:
    got = _outcome(data)
    if not isinstance(got, ProtocolRejected):
        # Only meaning-preserving edits survive (whitespace, escapes, number spelling).
        assert got.document == BASE


@TIMEOUT
@FUZZ
@given(st.binary(max_size=2048))
def test_random_bytes_are_refused(data: bytes) -> None:
    assert isinstance(_outcome(data), ProtocolRejected)


@TIMEOUT
@FUZZ
@given(mutated_bytes())
@example(b'{"x":' + b"[" * 900 + b"]" * 900 + b"}")
@example(
    b'{"walls": {"A": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]}}'
)
def test_the_parser_never_raises_anything_but_protocol_rejected(data: bytes) -> None:
    # The unsigned parser path of the verifier: decode, then the foundation's validation.
    with contextlib.suppress(ProtocolRejected):
        parse_link(decode_json(data))


@pytest.mark.parametrize("data", [b"[" * 50_000, b'{"version": ' + b"9" * 5000 + b"}"])
def test_loader_decoder_refuses_pathological_json(data: bytes, tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_bytes(data)
    with pytest.raises(ProtocolRejected):
        load_link(path)


def test_an_integral_double_is_the_integer_on_the_wire() -> None:
    # found by the fuzzer: 1.0 and 1 are one number in canonical JSON (RFC 8785), so what a
    # receiver verifies is the integer; the document as typed (1.0) is refused by the loader,
    # and so by `skylane protocol sign`, which validates before it signs
    doc = {**copy.deepcopy(BASE), "entries_per_period": 1.0}
    got = _outcome(canonical_json(_seal(doc, KEY)))
    assert not isinstance(got, ProtocolRejected), got
    assert got.entries_per_period == 1 and isinstance(got.entries_per_period, int)
    with pytest.raises(ProtocolRejected, match="must be an integer"):
        parse_link(doc)
