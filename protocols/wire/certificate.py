"""The link certificate on the wire: its manifest in the page, its reference beside a protocol.

Pure. ``skylane link check FILE --report DIR`` writes a certificate (an HTML page and its
Markdown twin, docs/certificate.md) that carries a machine-readable *manifest*: which network,
which links, and the canonical SHA-256 of each link's protocol document it analysed. The
ground (``skylane ground --certificate FILE``) publishes, next to each link's protocol, a
*reference*: the SHA-256 of the certificate file's bytes and the protocol hash it covers, so an
executor or an auditor can tell which analysis a protocol was flown under::

    skylane/<net>/link/<link>/certificate
    {"schema": "skylane.certificate-ref/1", "network": "...", "link": "L1", "version": 1,
     "protocol_sha256": "<64 hex>", "certificate_sha256": "<64 hex>" | null,
     "certificate": "paper-link.html" | null}

``certificate_sha256`` is null when no certificate given to the ground covers the protocol
now published (another version, a swap): the earlier one no longer applies.

The protocol hash of a link is SHA-256 over the canonical JSON (RFC 8785) of its
``skylane.link/1`` document: for a signed protocol it equals the envelope's
``payload_sha256`` (docs/signing.md).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from typing import Any

from protocols.document.strict_json import decode_json
from protocols.errors import ProtocolRejected, UserError
from protocols.wire.canonical import CanonicalError, canonical_json

__all__ = [
    "MANIFEST_SCHEMA",
    "MAX_CERTIFICATE_BYTES",
    "REF_SCHEMA",
    "CertificateError",
    "certificate_ref",
    "embed_html",
    "embed_markdown",
    "extract_manifest",
    "parse_certificate_ref",
    "protocol_sha256",
    "published_protocol_sha256",
]

MANIFEST_SCHEMA = "skylane.certificate/1"
REF_SCHEMA = "skylane.certificate-ref/1"
#: A certificate page with its inline figures is well under this.
MAX_CERTIFICATE_BYTES = 32 * 1024 * 1024
_HTML_OPEN = '<script type="application/json" id="skylane-certificate">'
_MD_OPEN = "```json skylane-certificate"
_BLOCK = re.compile(
    re.escape(_HTML_OPEN) + r"\n(?P<html>.*?)\n</script>"
    r"|^" + re.escape(_MD_OPEN) + r"\n(?P<md>.*?)\n```$",
    re.DOTALL | re.MULTILINE,
)
_SHA256 = re.compile(r"[0-9a-f]{64}")
_SIGNED_SCHEMA = "skylane.signed/1"


class CertificateError(UserError, ValueError):
    """A certificate file or reference that cannot be used (one line naming why)."""


def protocol_sha256(document: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of a protocol document."""
    return hashlib.sha256(canonical_json(document)).hexdigest()


def published_protocol_sha256(payload: bytes) -> str | None:
    """The protocol hash of what the ground published on ``link/<id>/protocol``.

    The bytes are a ``skylane.link/1`` document or a ``skylane.signed/1`` envelope; for the
    envelope the hash is of its payload. None if the bytes are neither.
    """
    try:
        doc = decode_json(payload)
    except ProtocolRejected:
        return None
    if not isinstance(doc, Mapping):
        return None
    if doc.get("schema") == _SIGNED_SCHEMA:
        doc = doc.get("payload")
        if not isinstance(doc, Mapping):
            return None
    try:
        return protocol_sha256(doc)
    except CanonicalError:
        return None


def _manifest_text(manifest: Mapping[str, Any]) -> str:
    # no "<", ">" or "&" inside a <script> block, none of which JSON needs literally
    text = json.dumps(manifest, indent=1, sort_keys=True, allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def embed_html(manifest: Mapping[str, Any]) -> str:
    """The manifest as the page's ``<script type="application/json">`` block."""
    return f"{_HTML_OPEN}\n{_manifest_text(manifest)}\n</script>"


def embed_markdown(manifest: Mapping[str, Any]) -> str:
    """The manifest as the Markdown twin's fenced ``json skylane-certificate`` block."""
    return f"{_MD_OPEN}\n{_manifest_text(manifest)}\n```"


def extract_manifest(text: str, source: str = "") -> dict[str, Any]:
    """The manifest of a certificate page (HTML or Markdown), checked for its shape.

    Raises
    ------
    CertificateError
        No manifest block, bad JSON, another schema, or a link entry without a link id,
        a version or a 64-hex protocol hash.
    """
    where = f"{source}: " if source else ""
    found = _BLOCK.search(text)
    if found is None:
        raise CertificateError(
            f"{where}no skylane-certificate block (not written by `skylane link check --report`?)"
        )
    body = found.group("html") if found.group("html") is not None else found.group("md")
    try:
        manifest = json.loads(body)
    except ValueError as exc:
        raise CertificateError(f"{where}the certificate block is not JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != MANIFEST_SCHEMA:
        got = manifest.get("schema") if isinstance(manifest, dict) else type(manifest).__name__
        raise CertificateError(f"{where}schema: expected {MANIFEST_SCHEMA}, got {got!r}")
    links = manifest.get("links")
    if not isinstance(manifest.get("network"), str) or not isinstance(links, list) or not links:
        raise CertificateError(f"{where}the manifest needs a network and a non-empty links list")
    for k, entry in enumerate(links):
        ok = (
            isinstance(entry, dict)
            and isinstance(entry.get("link"), str)
            and isinstance(entry.get("version"), int)
            and isinstance(entry.get("protocol_sha256"), str)
            and _SHA256.fullmatch(entry["protocol_sha256"]) is not None
        )
        if not ok:
            raise CertificateError(
                f"{where}links[{k}]: needs link, version and a 64-hex protocol_sha256"
            )
    return manifest


def certificate_ref(
    network: str,
    link_id: str,
    version: int,
    protocol_hash: str,
    certificate_hash: str | None,
    certificate_name: str | None,
) -> dict[str, Any]:
    """The reference published beside a protocol (``certificate_hash`` None: none covers it)."""
    return {
        "schema": REF_SCHEMA,
        "network": network,
        "link": link_id,
        "version": version,
        "protocol_sha256": protocol_hash,
        "certificate_sha256": certificate_hash,
        "certificate": certificate_name if certificate_hash is not None else None,
    }


def parse_certificate_ref(payload: bytes, network: str | None = None) -> dict[str, Any] | str:
    """A received reference, or the reason it is refused (never raises)."""
    try:
        doc = decode_json(payload)
    except ProtocolRejected as exc:
        return "; ".join(p.reason for p in exc.problems)
    if not isinstance(doc, dict) or doc.get("schema") != REF_SCHEMA:
        return f"expected a {REF_SCHEMA} object"
    if network is not None and doc.get("network") != network:
        return f"reference is for network {doc.get('network')!r}, not {network!r}"
    cert = doc.get("certificate_sha256")
    proto = doc.get("protocol_sha256")
    if not (isinstance(proto, str) and _SHA256.fullmatch(proto)):
        return "protocol_sha256 must be 64 lowercase hex digits"
    if cert is not None and not (isinstance(cert, str) and _SHA256.fullmatch(cert)):
        return "certificate_sha256 must be 64 lowercase hex digits or null"
    if not isinstance(doc.get("link"), str) or not isinstance(doc.get("version"), int):
        return "reference needs a link id and an integer version"
    return doc
