"""Which certificate covers each published protocol: ``skylane ground --certificate FILE``.

Pure bookkeeping beside the broadcaster. Each certificate file (a page written by ``skylane
link check --report``) is read once at start: its SHA-256 and its manifest (which links, and
the protocol hash of each, protocols/wire/certificate.py). Whenever a protocol goes out, the
reference published next to it (``skylane/<net>/link/<link>/certificate``) names the
certificate whose protocol hash equals the hash of what went out, or none (null) when no
certificate covers it, so a swapped or reloaded protocol never appears to carry the analysis
of its predecessor.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from protocols import Network
from protocols.errors import read_bounded, unreadable
from protocols.wire import topics
from protocols.wire.certificate import (
    MAX_CERTIFICATE_BYTES,
    CertificateError,
    certificate_ref,
    extract_manifest,
    published_protocol_sha256,
)

from .broadcaster import Publication

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Certificate:
    """One certificate file: its name, the SHA-256 of its bytes, link id -> protocol hash."""

    name: str
    sha256: str
    protocols: dict[str, str]
    versions: dict[str, int]


def read_certificate(path: Path, network: Network) -> Certificate:
    """Read and check one certificate file against the network the ground serves.

    Raises
    ------
    CertificateError
        Unreadable, no manifest, another network, or a link the network does not have.
    """
    try:
        data = read_bounded(path, MAX_CERTIFICATE_BYTES, "certificate")
    except OSError as exc:
        raise CertificateError(f"{path}: {unreadable(exc, 'certificate')}") from None
    manifest = extract_manifest(data.decode("utf-8", errors="replace"), str(path))
    if manifest["network"] != network.name:
        raise CertificateError(
            f"{path}: the certificate is for network {manifest['network']!r}; this ground "
            f"serves {network.name!r}"
        )
    unknown = [e["link"] for e in manifest["links"] if e["link"] not in network.links]
    if unknown:
        raise CertificateError(
            f"{path}: the certificate covers link(s) {', '.join(unknown)} that "
            f"{network.name!r} does not have"
        )
    return Certificate(
        path.name,
        hashlib.sha256(data).hexdigest(),
        {e["link"]: e["protocol_sha256"] for e in manifest["links"]},
        {e["link"]: e["version"] for e in manifest["links"]},
    )


class Certificates:
    """The certificates given to the ground and the reference current for each link."""

    def __init__(self, network: str, certificates: Sequence[Certificate]) -> None:
        self.network = network
        self.certificates = tuple(certificates)
        self._current: dict[str, bytes] = {}
        self._lock = threading.Lock()  # publications come from the tick and Zenoh callbacks

    @classmethod
    def load(cls, paths: Iterable[Path], network: Network) -> Certificates:
        """Read every file (:func:`read_certificate`)."""
        return cls(network.name, [read_certificate(Path(p), network) for p in paths])

    def describe(self) -> list[str]:
        """One line per certificate: its name, hash and links."""
        return [
            f"certificate {c.name} (sha256 {c.sha256}) for {', '.join(c.protocols)}"
            for c in self.certificates
        ]

    def _covering(self, link_id: str, protocol_hash: str) -> Certificate | None:
        for cert in self.certificates:
            if cert.protocols.get(link_id) == protocol_hash:
                return cert
        return None

    def follow(self, publications: Sequence[Publication]) -> list[Publication]:
        """The references to put after ``publications``: one per protocol among them whose
        reference changed (a certificate now covers it, or no longer does)."""
        out: list[Publication] = []
        for key, payload in publications:
            parts = key.split("/")
            if len(parts) != 5 or parts[2] != "link" or parts[4] != "protocol":
                continue
            link_id = parts[3]
            proto = published_protocol_sha256(payload)
            if proto is None:
                continue
            version = _version(payload)
            cert = self._covering(link_id, proto)
            ref = certificate_ref(
                self.network, link_id, version, proto,
                None if cert is None else cert.sha256, None if cert is None else cert.name,
            )  # fmt: skip
            data = json.dumps(ref, sort_keys=True, separators=(",", ":")).encode()
            with self._lock:
                if self._current.get(link_id) == data:
                    continue
                self._current[link_id] = data
            out.append((topics.certificate_key(self.network, link_id), data))
            if cert is not None:
                log.info("%s v%d: certificate %s (sha256 %s)", link_id, version, cert.name,
                         cert.sha256)  # fmt: skip
            elif any(link_id in c.protocols for c in self.certificates):
                log.warning(
                    "%s v%d: no certificate given covers this protocol (sha256 %s); its "
                    "reference says none", link_id, version, proto,
                )  # fmt: skip
        return out

    def current(self) -> list[Publication]:
        """Every link's current reference (a late joiner's query)."""
        with self._lock:
            items = list(self._current.items())
        return [(topics.certificate_key(self.network, k), v) for k, v in items]


def _version(payload: bytes) -> int:
    doc = json.loads(payload)
    inner = doc.get("payload", doc) if doc.get("schema") == "skylane.signed/1" else doc
    return int(inner.get("version", 0))
