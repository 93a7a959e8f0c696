"""Generate tests/data/bad-protocols/: signed (or not) protocol documents a vehicle must refuse.

Run from the project root::

    .venv/bin/python tests/data/make_bad_protocols.py          # (re)write the files
    .venv/bin/python tests/data/make_bad_protocols.py --check  # exit 1 if they are stale

Everything is reproducible: the two TEST-ONLY keys come from fixed seeds (tests/data/keys/)
and Ed25519 signatures are deterministic, so the output is byte-for-byte the same each run.
``expected.json`` maps each file to the field and reason substring its refusal must carry,
and to the receiver's clock and flown version to check it with.
"""

from __future__ import annotations

import base64
import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from protocols.wire.keys import private_key_from_seed, private_key_pem, public_key_pem  # noqa: E402
from protocols.wire.signing import _seal, canonical_json, key_id_of  # noqa: E402

OUT = ROOT / "tests" / "data" / "bad-protocols"
KEYS = ROOT / "tests" / "data" / "keys"
TRUSTED_SEED = hashlib.sha256(b"skylane TEST-ONLY key: trusted").digest()
UNTRUSTED_SEED = hashlib.sha256(b"skylane TEST-ONLY key: untrusted").digest()
TRUSTED = private_key_from_seed(TRUSTED_SEED)
UNTRUSTED = private_key_from_seed(UNTRUSTED_SEED)
NOW_UNIX_S = 1_700_000_100.0
VALID_FROM = 1_700_000_000
VALID_UNTIL = 1_700_086_400


def base_payload() -> dict[str, Any]:
    """The paper's link (examples/paper-link.json), version 5, valid for a day."""
    doc: dict[str, Any] = json.loads((ROOT / "examples" / "paper-link.json").read_text())
    doc.update(version=5, valid_from_unix_s=VALID_FROM, valid_until_unix_s=VALID_UNTIL)
    return doc


def signed(payload: dict[str, Any] | None = None, key: Any = TRUSTED) -> dict[str, Any]:
    return _seal(base_payload() if payload is None else payload, key)


def with_payload(**changes: Any) -> dict[str, Any]:
    doc = base_payload()
    doc.update(changes)
    return doc


def dumps(value: Any) -> bytes:
    # Not canonical on purpose: receivers must not depend on the sender's formatting.
    return json.dumps(value, ensure_ascii=False, allow_nan=True).encode("utf-8")


def tamper(fn: Callable[[dict[str, Any]], Any]) -> bytes:
    envelope = signed()
    fn(envelope)
    return dumps(envelope)


def _flip_signature(env: dict[str, Any]) -> None:
    raw = bytearray(base64.b64decode(env["signature"]))
    raw[10] ^= 0x01
    env["signature"] = base64.b64encode(bytes(raw)).decode()


def _changed_payload(env: dict[str, Any]) -> None:
    env["payload"]["v_hat_mps"] = [20, 0, 0]


def _changed_payload_new_digest(env: dict[str, Any]) -> None:
    env["payload"]["entries_per_period"] = 9
    env["payload_sha256"] = hashlib.sha256(canonical_json(env["payload"])).hexdigest()


def _other_documents_signature(env: dict[str, Any]) -> None:
    env["signature"] = signed(with_payload(version=6))["signature"]


def _untrusted_claiming_trusted() -> bytes:
    env = signed(key=UNTRUSTED)
    env["key_id"] = key_id_of(TRUSTED.public_key())
    return dumps(env)


def _pop(name: str) -> Callable[[dict[str, Any]], None]:
    return lambda env: env.pop(name)


def _set(name: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda env: env.__setitem__(name, value)


def _set_payload(name: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda env: env["payload"].__setitem__(name, value)


def _signature_padding_bits(env: dict[str, Any]) -> None:
    text = env["signature"]  # 64 bytes -> 86 chars + "=="; the last char carries 4 spare bits
    alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"
    last = alphabet.index(text[85])
    env["signature"] = text[:85] + alphabet[last | 0x01] + text[86:]


def _too_large() -> bytes:
    body = dumps(signed())
    return body[:-1] + b" " * (70 * 1024) + b"}"


def _deeply_nested() -> bytes:
    env = signed()
    text = dumps(env).decode()
    return text.replace('"next": []', '"next": ' + "[" * 20000 + "]" * 20000).encode()


def _duplicate_key_in_payload() -> bytes:
    text = dumps(signed()).decode()
    return text.replace('"eps": 0.9', '"eps": 0.9, "eps": 0.5', 1).encode()


def _duplicate_key_in_envelope() -> bytes:
    env = signed()
    text = dumps(env).decode()
    return text.replace('"key_id": ', f'"key_id": "{"0" * 16}", "key_id": ', 1).encode()


def _huge_integer() -> bytes:
    text = dumps(signed()).decode()
    return text.replace('"version": 5', '"version": ' + "9" * 5000, 1).encode()


def _huge_exponent() -> bytes:
    text = dumps(signed()).decode()
    return text.replace(
        f'"valid_until_unix_s": {VALID_UNTIL}', '"valid_until_unix_s": 1e999'
    ).encode()


def _lone_surrogate() -> bytes:
    text = dumps(signed()).decode()
    return text.replace('"link": "L1"', '"link": "L\\ud800"', 1).encode()


Case = tuple[bytes, str, str, dict[str, Any]]


def cases() -> dict[str, Case]:
    """file name -> (bytes, field, reason substring, receiver settings)."""
    none: dict[str, Any] = {}
    good = dumps(signed())
    c: dict[str, Case] = {
        # --- the file as a whole
        "bad-json-malformed.json": (
            b'{"schema": "skylane.signed/1", "key_id": ',
            "",
            "bad JSON",
            none,
        ),
        "bad-json-truncated.json": (good[: len(good) // 2], "", "bad JSON", none),
        "bad-json-trailing-garbage.json": (good + b"}", "", "Extra data", none),
        "empty-file.json": (b"", "", "bad JSON", none),
        "not-utf8.json": (good.replace(b'"L1"', b'"L\xff1"'), "", "not UTF-8", none),
        "too-large.json": (_too_large(), "", "the limit is", none),
        "duplicate-key-envelope.json": (
            _duplicate_key_in_envelope(),
            "",
            "'key_id' appears twice",
            none,
        ),
        "duplicate-key-payload.json": (
            _duplicate_key_in_payload(),
            "",
            "'eps' appears twice",
            none,
        ),
        "deeply-nested.json": (_deeply_nested(), "", "nested too deeply", none),
        "huge-integer-literal.json": (_huge_integer(), "", "number out of range", none),
        "envelope-not-object.json": (b"[1, 2, 3]", "", "expected a JSON object", none),
        # --- envelope structure
        "envelope-schema-wrong.json": (
            tamper(_set("schema", "skylane.signed/2")),
            "schema",
            "expected skylane.signed/1",
            none,
        ),
        "envelope-schema-missing.json": (tamper(_pop("schema")), "schema", "missing", none),
        "unsigned-link-document.json": (
            dumps(base_payload()),
            "schema",
            "unsigned link document",
            none,
        ),
        "missing-signature.json": (tamper(_pop("signature")), "signature", "missing", none),
        "missing-key-id.json": (tamper(_pop("key_id")), "key_id", "missing", none),
        "missing-payload.json": (tamper(_pop("payload")), "payload", "missing", none),
        "missing-payload-sha256.json": (
            tamper(_pop("payload_sha256")),
            "payload_sha256",
            "missing",
            none,
        ),
        "envelope-unknown-field.json": (
            tamper(_set("comment", "trust me")),
            "comment",
            "unknown field",
            none,
        ),
        "key-id-malformed.json": (
            tamper(_set("key_id", "ABC")),
            "key_id",
            "16 lowercase hex",
            none,
        ),
        "payload-sha256-malformed.json": (
            tamper(_set("payload_sha256", 42)),
            "payload_sha256",
            "64 lowercase hex",
            none,
        ),
        "payload-not-object.json": (
            tamper(_set("payload", "L1 v5")),
            "payload",
            "must be an object",
            none,
        ),
        "signature-not-string.json": (
            tamper(_set("signature", 12345)),
            "signature",
            "must be a string",
            none,
        ),
        # --- keys and signatures
        "unknown-key-id.json": (dumps(signed(key=UNTRUSTED)), "key_id", "unknown key", none),
        "untrusted-key-claims-trusted-id.json": (
            _untrusted_claiming_trusted(),
            "signature",
            "does not verify",
            none,
        ),
        "bad-signature.json": (tamper(_flip_signature), "signature", "does not verify", none),
        "signature-of-another-document.json": (
            tamper(_other_documents_signature),
            "signature",
            "does not verify",
            none,
        ),
        "signature-base64-garbage.json": (
            tamper(_set("signature", "@@not*base64!!")),
            "signature",
            "not valid base64",
            none,
        ),
        "signature-wrong-length.json": (
            tamper(_set("signature", base64.b64encode(b"x" * 63).decode())),
            "signature",
            "must be 64 bytes",
            none,
        ),
        "signature-empty.json": (
            tamper(_set("signature", "")),
            "signature",
            "must be 64 bytes",
            none,
        ),
        "signature-non-canonical-base64.json": (
            tamper(_signature_padding_bits),
            "signature",
            "not canonical base64",
            none,
        ),
        "payload-changed-after-signing.json": (
            tamper(_changed_payload),
            "payload_sha256",
            "payload changed after signing",
            none,
        ),
        "payload-changed-digest-recomputed.json": (
            tamper(_changed_payload_new_digest),
            "signature",
            "does not verify",
            none,
        ),
        # --- values without a canonical form (refused before the signature is checked)
        "payload-nan.json": (
            tamper(_set_payload("d_hat_m", float("nan"))),
            "payload.d_hat_m",
            "NaN is not allowed",
            none,
        ),
        "payload-infinity.json": (
            tamper(_set_payload("v_max_mps", float("inf"))),
            "payload.v_max_mps",
            "Infinity is not allowed",
            none,
        ),
        "payload-huge-exponent.json": (
            _huge_exponent(),
            "payload.valid_until_unix_s",
            "Infinity is not allowed",
            none,
        ),
        "payload-integer-not-a-double.json": (
            tamper(_set_payload("version", 2**53 + 1)),
            "payload.version",
            "not exactly representable",
            none,
        ),
        "payload-lone-surrogate-in-id.json": (
            _lone_surrogate(),
            "payload.link",
            "lone surrogate",
            none,
        ),
        # --- authentic (correctly signed) but the foundation's validation refuses it
        "control-character-in-link-id.json": (
            dumps(signed(with_payload(link="L\u00071"))),
            "payload.link",
            "not a valid name",
            none,
        ),
        "newline-in-network-name.json": (
            dumps(signed(with_payload(network="purdue\ndemo"))),
            "payload.network",
            "not a valid name",
            none,
        ),
        "slash-in-next-link.json": (
            dumps(signed(with_payload(next=["L2/protocol"]))),
            "payload.next[0]",
            "not a valid name",
            none,
        ),
        "version-as-string.json": (
            dumps(signed(with_payload(version="6"))),
            "payload.version",
            "must be an integer",
            none,
        ),
        "version-negative.json": (
            dumps(signed(with_payload(version=-1))),
            "payload.version",
            "must be >= 0",
            none,
        ),
        "v-max-boolean.json": (
            dumps(signed(with_payload(v_max_mps=True))),
            "payload.v_max_mps",
            "got a boolean",
            none,
        ),
        "walls-not-list.json": (
            dumps(signed(with_payload(walls={"A": "up", "b_m": [40]}))),
            "payload.walls.A",
            "must be a list",
            none,
        ),
        "v-max-huge.json": (
            dumps(signed(with_payload(v_max_mps=1e300))),
            "payload.v_max_mps",
            "must be <= 1000",
            none,
        ),
        "payload-missing-field.json": (
            dumps(signed({k: v for k, v in base_payload().items() if k != "K_per_s"})),
            "payload.K_per_s",
            "missing",
            none,
        ),
        "payload-unknown-field.json": (
            dumps(signed(with_payload(override=True))),
            "payload.override",
            "unknown field",
            none,
        ),
        "payload-wrong-schema.json": (
            dumps(signed(with_payload(schema="skylane.link/2"))),
            "payload.schema",
            "expected skylane.link/1",
            none,
        ),
        "payload-network-document.json": (
            dumps(
                signed(
                    {
                        "schema": "skylane.network/1",
                        "network": "purdue-demo",
                        "links": [base_payload()],
                    }
                )
            ),
            "payload.schema",
            "network file",
            none,
        ),
        "v-hat-not-parallel-to-walls.json": (
            dumps(signed(with_payload(v_hat_mps=[10, 3, 0]))),
            "payload.v_hat_mps",
            "not parallel",
            none,
        ),
        "empty-tube-paper-printed-b.json": (
            dumps(
                signed(
                    with_payload(
                        walls={
                            "A": [[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                            "b_m": [40, -40, 40, -40],
                        }
                    )
                )
            ),
            "payload.walls.b_m",
            "empty tube",
            none,
        ),
        "valid-until-before-from.json": (
            dumps(signed(with_payload(valid_until_unix_s=VALID_FROM - 1))),
            "payload.valid_until_unix_s",
            "must be after valid_from",
            none,
        ),
        # --- authentic and valid, but not now or not newer
        "replay-older-version.json": (
            dumps(signed(with_payload(version=3))),
            "payload.version",
            "not newer than the flown v5",
            {"flown_version": 5},
        ),
        "replay-equal-version.json": (
            good,
            "payload.version",
            "not newer than the flown v5",
            {"flown_version": 5},
        ),
        "expired.json": (
            dumps(signed(with_payload(valid_until_unix_s=NOW_UNIX_S - 60))),
            "payload.valid_until_unix_s",
            "expired",
            none,
        ),
        "expired-at-valid-until.json": (
            good,
            "payload.valid_until_unix_s",
            "expired",
            {"now_unix_s": VALID_UNTIL},
        ),
        "valid-from-beyond-skew.json": (
            dumps(
                signed(
                    with_payload(valid_from_unix_s=NOW_UNIX_S + 10, valid_until_unix_s=VALID_UNTIL)
                )
            ),
            "payload.valid_from_unix_s",
            "beyond the 2 s clock-skew tolerance",
            none,
        ),
    }
    return c


def build() -> dict[str, bytes]:
    """Every output file (relative path under tests/data) -> its bytes."""
    out: dict[str, bytes] = {}
    expected: dict[str, Any] = {
        "_comment": "file -> the Problem its refusal must carry; checked by "
        "tests/protocols/test_bad_protocols.py. Regenerate with tests/data/make_bad_protocols.py.",
        "_defaults": {"now_unix_s": NOW_UNIX_S, "flown_version": None, "trust": "keys/trust"},
    }
    for name, (data, field, reason, settings) in sorted(cases().items()):
        out[f"bad-protocols/{name}"] = data
        expected[name] = {"field": field, "reason": reason, **settings}
    out["bad-protocols/expected.json"] = (json.dumps(expected, indent=1) + "\n").encode()
    for label, key in (("trusted", TRUSTED), ("untrusted", UNTRUSTED)):
        out[f"keys/TEST-ONLY-{label}.key"] = private_key_pem(key)
    trusted_id = key_id_of(TRUSTED.public_key())
    out[f"keys/trust/{trusted_id}.pub"] = public_key_pem(TRUSTED.public_key())
    return out


def main(argv: list[str]) -> int:
    files = build()
    base = ROOT / "tests" / "data"
    if "--check" in argv:
        stale = [
            n for n, d in files.items() if not (base / n).is_file() or (base / n).read_bytes() != d
        ]
        stale += [
            str(p.relative_to(base))
            for p in (base / "bad-protocols").glob("*")
            if str(p.relative_to(base)) not in files
        ]
        for name in stale:
            print(f"stale: tests/data/{name}")
        return 1 if stale else 0
    for name, data in files.items():
        path = base / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    print(f"wrote {len(files)} files under tests/data/")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
