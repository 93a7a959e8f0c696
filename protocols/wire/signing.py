"""Signed protocol documents: canonical JSON, Ed25519 and the ``skylane.signed/1`` envelope.

Pure: no clock (the caller passes ``now_unix_s``), no I/O (key files and the trust store
live in :mod:`protocols.wire.keys`; canonical JSON and the strict decoder in
:mod:`protocols.wire.canonical`, re-exported here). The envelope, the canonical form and the order
of the checks are specified in ``docs/signing.md``::

    {"schema": "skylane.signed/1", "key_id": "<16 hex>", "payload_sha256": "<64 hex>",
     "payload": {<skylane.link/1 document>}, "signature": "<base64 of 64 bytes>"}

The signature is Ed25519 over the canonical JSON bytes of the envelope without its
``signature`` member; ``payload_sha256`` is the SHA-256 of the canonical payload bytes, so a
receiver tells "payload changed after signing" from "signature does not verify".
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import re
from collections.abc import Callable, Mapping
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from protocols.document.link import Link
from protocols.document.loader import link_to_document, parse_link
from protocols.document.schema import LINK_SCHEMA
from protocols.document.strict_json import MAX_DOCUMENT_BYTES, decode_json
from protocols.errors import Problem, ProtocolRejected
from protocols.wire.canonical import CanonicalError, canonical_json

__all__ = [
    "DEFAULT_SKEW_S",
    "ENVELOPE_FIELDS",
    "MAX_ENVELOPE_BYTES",
    "SIGNED_SCHEMA",
    "CanonicalError",
    "Signer",
    "canonical_json",
    "decode_json",
    "envelope_verifier",
    "freshness_problems",
    "key_id_of",
    "open_envelope",
    "sign_document",
    "sign_link",
    "verify_envelope",
]

SIGNED_SCHEMA = "skylane.signed/1"
ENVELOPE_FIELDS = ("schema", "key_id", "payload_sha256", "payload", "signature")
#: The payload is at most a link document; the envelope adds about 300 bytes.
MAX_ENVELOPE_BYTES = MAX_DOCUMENT_BYTES
#: Default tolerance for a ``valid_from_unix_s`` slightly ahead of the receiver's clock.
DEFAULT_SKEW_S = 2.0
SIGNATURE_BYTES = 64
_KEY_ID = re.compile(r"[0-9a-f]{16}")
_SHA256 = re.compile(r"[0-9a-f]{64}")


# ---------------------------------------------------------------------------- signing


def key_id_of(public_key: Ed25519PublicKey) -> str:
    """Key id: the first 16 hex digits of SHA-256 over the 32 raw public-key bytes."""
    raw = public_key.public_bytes(Encoding.Raw, PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def _unsigned(envelope: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in envelope.items() if k != "signature"}


def _seal(payload: Mapping[str, Any], private_key: Ed25519PrivateKey) -> dict[str, Any]:
    # Signs without validating the payload; the public functions validate first.
    plain = json.loads(canonical_json(payload))
    envelope: dict[str, Any] = {
        "schema": SIGNED_SCHEMA,
        "key_id": key_id_of(private_key.public_key()),
        "payload_sha256": hashlib.sha256(canonical_json(plain)).hexdigest(),
        "payload": plain,
    }
    signature = private_key.sign(canonical_json(envelope))
    envelope["signature"] = base64.b64encode(signature).decode("ascii")
    return envelope


def sign_document(
    doc: Mapping[str, Any], private_key: Ed25519PrivateKey, source: str = ""
) -> dict[str, Any]:
    """Validate a ``skylane.link/1`` document and wrap it in a signed envelope.

    Returns
    -------
    dict
        The envelope; :func:`canonical_json` of it is the bytes to publish.

    Raises
    ------
    ProtocolRejected
        With every problem :func:`protocols.parse_link` finds, or one naming a value that has
        no canonical JSON form.
    """
    parse_link(doc, source)
    try:
        return _seal(doc, private_key)
    except CanonicalError as exc:
        raise ProtocolRejected([Problem(exc.path, exc.reason)], source) from None


def sign_link(link: Link, private_key: Ed25519PrivateKey) -> dict[str, Any]:
    """The signed envelope of ``link`` (its :func:`protocols.link_to_document`)."""
    return _seal(link_to_document(link), private_key)


class Signer:
    """A private key bound to its key id; what the ground station publishes with.

    ``Signer(key).encode`` has the shape ``Link -> bytes`` of the broadcaster's ``encode``.
    """

    def __init__(self, private_key: Ed25519PrivateKey) -> None:
        self._key = private_key
        self.key_id = key_id_of(private_key.public_key())

    def encode(self, link: Link) -> bytes:
        """Canonical bytes of the signed envelope of ``link``."""
        return canonical_json(sign_link(link, self._key))

    def sign_document(self, doc: Mapping[str, Any], source: str = "") -> bytes:
        """Validate ``doc`` and return the canonical bytes of its signed envelope."""
        return canonical_json(sign_document(doc, self._key, source))


# ---------------------------------------------------------------------------- verification


def _structure_problems(envelope: Any) -> list[Problem]:
    if not isinstance(envelope, Mapping):
        kind = "a list" if isinstance(envelope, list) else type(envelope).__name__
        return [Problem("", f"expected a JSON object ({SIGNED_SCHEMA} envelope), got {kind}")]
    problems: list[Problem] = []
    schema = envelope.get("schema")
    if "schema" in envelope and schema != SIGNED_SCHEMA:
        hint = " (an unsigned link document; sign it first)" if schema == LINK_SCHEMA else ""
        problems.append(Problem("schema", f"expected {SIGNED_SCHEMA}, got {schema!r}{hint}"))
        if schema == LINK_SCHEMA:
            return problems  # the missing envelope fields would only repeat the point
    for name in ENVELOPE_FIELDS:
        if name not in envelope:
            problems.append(Problem(name, "missing (required)"))
    problems += [
        Problem(str(k), "unknown field (not in the envelope)")
        for k in envelope
        if k not in ENVELOPE_FIELDS
    ]
    for name, pattern, what in (
        ("key_id", _KEY_ID, "16 lowercase hex digits"),
        ("payload_sha256", _SHA256, "64 lowercase hex digits"),
    ):
        value = envelope.get(name)
        if name in envelope and not (isinstance(value, str) and pattern.fullmatch(value)):
            problems.append(Problem(name, f"must be {what}, got {_shown(value)}"))
    if "signature" in envelope and not isinstance(envelope["signature"], str):
        problems.append(
            Problem("signature", f"must be a string, got {_shown(envelope['signature'])}")
        )
    if "payload" in envelope and not isinstance(envelope["payload"], Mapping):
        problems.append(Problem("payload", f"must be an object, got {_shown(envelope['payload'])}"))
    return problems


def _shown(value: Any) -> str:
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:37] + "...")
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return "null" if value is None else repr(value)


def _signature_bytes(text: str) -> bytes | Problem:
    try:
        raw = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError, ValueError):
        return Problem("signature", "is not valid base64")
    if len(raw) != SIGNATURE_BYTES:
        return Problem("signature", f"must be {SIGNATURE_BYTES} bytes (Ed25519), got {len(raw)}")
    if base64.b64encode(raw).decode("ascii") != text:
        return Problem("signature", "is not canonical base64 (padding bits set)")
    return raw


def open_envelope(
    envelope: Any, trusted: Mapping[str, Ed25519PublicKey]
) -> tuple[dict[str, Any] | None, list[Problem]]:
    """Check an envelope's structure, key and signature; return its payload if authentic.

    The payload is *not* validated as a link here (see :func:`verify_envelope`).

    Returns
    -------
    (dict or None, list of Problem)
        ``(payload, [])`` when the signature verifies with a trusted key, else
        ``(None, problems)``.
    """
    problems = _structure_problems(envelope)
    if problems:
        return None, problems
    key_id: str = envelope["key_id"]
    public_key = trusted.get(key_id)
    if public_key is None:
        return None, [Problem("key_id", f"unknown key {key_id!r} (not in the trust store)")]
    if key_id_of(public_key) != key_id:
        return None, [
            Problem("key_id", f"the trust store maps {key_id!r} to key {key_id_of(public_key)!r}")
        ]
    signature = _signature_bytes(envelope["signature"])
    if isinstance(signature, Problem):
        return None, [signature]
    try:
        payload_bytes = canonical_json(envelope["payload"])
        message = canonical_json(_unsigned(envelope))
    except CanonicalError as exc:
        field = f"payload.{exc.path}" if exc.path else "payload"
        return None, [Problem(field, exc.reason)]
    if hashlib.sha256(payload_bytes).hexdigest() != envelope["payload_sha256"]:
        return None, [
            Problem("payload_sha256", "does not match the payload: payload changed after signing")
        ]
    try:
        public_key.verify(signature, message)
    except InvalidSignature:
        return None, [
            Problem("signature", f"does not verify with key {key_id!r} (forged or corrupted)")
        ]
    return dict(envelope["payload"]), []


def envelope_verifier(
    trusted: Mapping[str, Ed25519PublicKey],
) -> Callable[[Mapping[str, Any]], tuple[Mapping[str, Any], list[Problem]]]:
    """A ``envelope -> (payload, problems)`` function over :func:`open_envelope`.

    The shape of ``onboard.protocol_cache.Verifier``; the cache then validates the payload and
    checks its version and expiry itself.
    """

    def verify(envelope: Mapping[str, Any]) -> tuple[Mapping[str, Any], list[Problem]]:
        payload, problems = open_envelope(envelope, trusted)
        return ({} if payload is None else payload), problems

    return verify


def freshness_problems(
    link: Link,
    *,
    now_unix_s: float,
    flown_version: int | None,
    skew_s: float = DEFAULT_SKEW_S,
    prefix: str = "payload.",
) -> list[Problem]:
    """Replay, expiry and not-yet-valid problems of an authentic link at ``now_unix_s``.

    A link is valid on ``[valid_from_unix_s, valid_until_unix_s)``; a ``valid_from`` up to
    ``skew_s`` ahead of ``now_unix_s`` is accepted (the ground's clock may run ahead).
    """
    problems = []
    if flown_version is not None and link.version <= flown_version:
        problems.append(
            Problem(
                f"{prefix}version",
                f"v{link.version} is not newer than the flown v{flown_version} (replay or stale)",
            )
        )
    if now_unix_s >= link.valid_until_unix_s:
        problems.append(
            Problem(
                f"{prefix}valid_until_unix_s",
                f"expired at {link.valid_until_unix_s:.3f} (now {now_unix_s:.3f}, "
                f"{now_unix_s - link.valid_until_unix_s:.3f} s later)",
            )
        )
    if link.valid_from_unix_s > now_unix_s + skew_s:
        problems.append(
            Problem(
                f"{prefix}valid_from_unix_s",
                f"starts {link.valid_from_unix_s - now_unix_s:.3f} s in the future, beyond the "
                f"{skew_s:g} s clock-skew tolerance",
            )
        )
    return problems


def verify_envelope(
    data: bytes | Mapping[str, Any],
    trusted: Mapping[str, Ed25519PublicKey],
    *,
    now_unix_s: float,
    flown_version: int | Mapping[str, int] | None,
    skew_s: float = DEFAULT_SKEW_S,
    source: str = "",
) -> Link:
    """Verify received bytes as a signed protocol and return the link it carries.

    Parameters
    ----------
    data : bytes or mapping
        The envelope as received (at most ``MAX_ENVELOPE_BYTES``, decoded strictly here:
        prefer the bytes, so that the size limit and duplicate keys are checked), or one
        already decoded.
    trusted : mapping of key id to Ed25519 public key
        Keys this receiver trusts, e.g. a :class:`protocols.wire.keys.TrustStore`.
    now_unix_s : float
        The receiver's clock, Unix seconds.
    flown_version : int, mapping of link id to int, or None
        Version of this link currently flown (None: none); a mapping is looked up by the
        payload's link id. Versions less than or equal to it are refused as replays.
    skew_s : float
        How far, in s, ``valid_from_unix_s`` may lie ahead of ``now_unix_s``.
    source : str
        Where the bytes came from, for error messages.

    Raises
    ------
    ProtocolRejected
        With a specific problem: size, JSON, envelope structure, unknown key, canonical form,
        payload changed, bad signature, every link validation problem (``payload.*``), replay,
        expiry, not yet valid.
    """
    envelope = decode_json(data, source) if isinstance(data, bytes) else data
    payload, problems = open_envelope(envelope, trusted)
    if payload is None:
        raise ProtocolRejected(problems, source)
    try:
        link = parse_link(payload)
    except ProtocolRejected as exc:
        raise ProtocolRejected(
            [
                Problem(f"payload.{p.field}" if p.field else "payload", p.reason)
                for p in exc.problems
            ],
            source,
        ) from None
    if isinstance(flown_version, Mapping):
        flown_version = flown_version.get(link.link_id)
    problems = freshness_problems(
        link, now_unix_s=now_unix_s, flown_version=flown_version, skew_s=skew_s
    )
    if problems:
        raise ProtocolRejected(problems, source)
    return link
