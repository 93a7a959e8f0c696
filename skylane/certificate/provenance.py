"""Which document a certificate is about: its canonical hash and its signature status.

``link check`` reads a link document, a network document or a signed link
(``skylane.signed/1``, docs/signing.md); :func:`load_document` takes any of them (a signed
one by its payload, the signature unchecked: checking is :func:`describe`'s with a trust
store). :func:`describe` says what the certificate prints: the canonical SHA-256 of the
document (of the payload for a signed file: the envelope's ``payload_sha256``), the file's
own SHA-256, and "unsigned", "signed, not verified" or "signed, verified" with the key id.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from protocols.document.link import Link, Network
from protocols.document.loader import parse_document
from protocols.document.schema import MAX_NETWORK_DOCUMENT_BYTES
from protocols.document.strict_json import decode_json
from protocols.errors import Problem, ProtocolRejected, read_document
from protocols.wire.certificate import protocol_sha256
from protocols.wire.keys import TrustStore
from protocols.wire.signing import SIGNED_SCHEMA, open_envelope

from .model import Provenance

#: A network document is the largest thing `link check` reads.
MAX_BYTES = MAX_NETWORK_DOCUMENT_BYTES


def _decoded(path: Path) -> tuple[bytes, Any]:
    data = read_document(path, MAX_BYTES)
    return data, decode_json(data, str(path), limit_bytes=MAX_BYTES)


def _payload(envelope: Mapping[str, Any], source: str) -> Mapping[str, Any]:
    payload = envelope.get("payload")
    if not isinstance(payload, Mapping):
        raise ProtocolRejected([Problem("payload", "must be an object")], source)
    claimed = envelope.get("payload_sha256")
    if claimed != protocol_sha256(payload):
        raise ProtocolRejected(
            [
                Problem(
                    "payload_sha256", "does not match the payload: payload changed after signing"
                )
            ],
            source,
        )
    return payload


def load_document(path: str | Path) -> Link | Network:
    """A link, a network, or the link inside a signed envelope (signature not checked here).

    Raises
    ------
    ProtocolRejected
        Unreadable, not JSON, invalid, or an envelope whose payload changed after signing.
    """
    path = Path(path)
    _, doc = _decoded(path)
    if isinstance(doc, Mapping) and doc.get("schema") == SIGNED_SCHEMA:
        doc = _payload(doc, str(path))
    return parse_document(doc, str(path))


def describe(path: str | Path, trust_dir: str | Path | None = None) -> Provenance:
    """The provenance of the document in ``path`` (see the module docstring).

    Raises
    ------
    ProtocolRejected
        With a trust store: the envelope does not verify (unknown key, bad signature...).
    KeyFileError
        ``trust_dir`` is not a directory.
    """
    path = Path(path)
    data, doc = _decoded(path)
    file_sha = hashlib.sha256(data).hexdigest()
    if not (isinstance(doc, Mapping) and doc.get("schema") == SIGNED_SCHEMA):
        kind = "network" if isinstance(parse_document(doc, str(path)), Network) else "link"
        return Provenance(path.name, kind, protocol_sha256(doc), file_sha, "unsigned")
    payload = _payload(doc, str(path))
    key_id = str(doc.get("key_id"))
    if trust_dir is None:
        return Provenance(
            path.name, "signed link", protocol_sha256(payload), file_sha,
            "signed, not verified", key_id,
        )  # fmt: skip
    store = TrustStore(trust_dir)
    _, problems = open_envelope(doc, store)
    if problems:
        raise ProtocolRejected(problems, str(path))
    return Provenance(
        path.name, "signed link", protocol_sha256(payload), file_sha, "signed, verified",
        key_id, str(trust_dir),
    )  # fmt: skip
