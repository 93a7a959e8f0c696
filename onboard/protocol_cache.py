"""The protocol cache: which version of each link's protocol the executor flies.

Pure. Offers (documents as received) are validated with :func:`protocols.loader.parse_link`;
a newer valid version replaces the old one, an invalid, foreign, expired, older or equal one
is rejected with a logged reason and the old one kept (design.md §3). A document whose
validity starts in the future waits in ``pending`` and is promoted when it starts.

Signatures: a :data:`Verifier` takes the received document and returns the inner link
document and the problems found. With ``skylane onboard --trust DIR`` it is
:func:`protocols.signing.envelope_verifier` over a :class:`protocols.keys.TrustStore` (only
``skylane.signed/1`` envelopes signed by a key in DIR pass); without, :func:`accept_unsigned`
takes link documents as they are and envelopes' payloads unchecked (the runner warns once).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from onboard.types import Alert, LogLine, ProtocolOffer
from protocols.errors import Problem, ProtocolRejected
from protocols.link import Link
from protocols.loader import parse_link
from protocols.signing import SIGNED_SCHEMA

ENVELOPE_KEYS = ("key_id", "signature")

Verifier = Callable[[Mapping[str, Any]], tuple[Mapping[str, Any], list[Problem]]]


def accept_unsigned(envelope: Mapping[str, Any]) -> tuple[Mapping[str, Any], list[Problem]]:
    """The verifier without a trust store: accepts every document, unverified.

    A ``skylane.signed/1`` envelope yields its payload (the signature is not checked); any
    other document is taken as the link document itself, less stray envelope fields.
    """
    payload = envelope.get("payload")
    if envelope.get("schema") == SIGNED_SCHEMA and isinstance(payload, Mapping):
        return payload, []
    return {k: v for k, v in envelope.items() if k not in ENVELOPE_KEYS}, []


@dataclass(frozen=True)
class ProtocolCache:
    """Active and pending protocol per link id."""

    links: Mapping[str, Link] = field(default_factory=lambda: MappingProxyType({}))
    pending: Mapping[str, Link] = field(default_factory=lambda: MappingProxyType({}))

    def active(self, link_id: str, now_unix_s: float) -> Link | None:
        """The link's protocol if present and not expired at ``now_unix_s``."""
        link = self.links.get(link_id)
        if link is None or link.valid_until_unix_s <= now_unix_s:
            return None
        return link

    def version(self, link_id: str) -> int | None:
        link = self.links.get(link_id)
        return None if link is None else link.version


@dataclass(frozen=True)
class CacheReport:
    """What happened while offering documents: log lines and alerts to raise."""

    log: tuple[LogLine, ...] = ()
    alerts: tuple[Alert, ...] = ()
    replaced: tuple[str, ...] = ()


def offer(
    cache: ProtocolCache,
    offers: Iterable[ProtocolOffer],
    now_unix_s: float,
    network: str,
    *,
    verify: Verifier = accept_unsigned,
) -> tuple[ProtocolCache, CacheReport]:
    """Apply received documents and promote pending ones whose validity has started.

    Parameters
    ----------
    cache : ProtocolCache
    offers : iterable of ProtocolOffer
        Documents received since the last step, in arrival order.
    now_unix_s : float
        Current time, Unix seconds.
    network : str
        The network this vehicle flies in; documents for another are rejected.
    verify : Verifier
        Signature check (placeholder accepts unsigned documents).

    Returns
    -------
    (ProtocolCache, CacheReport)
    """
    offers = list(offers)
    if not offers and not cache.pending:
        return cache, CacheReport()  # the common step: nothing arrived, nothing waiting
    links = dict(cache.links)
    pending = dict(cache.pending)
    log: list[LogLine] = []
    alerts: list[Alert] = []
    replaced: list[str] = []

    def reject(offer: ProtocolOffer, reason: str) -> None:
        text = f"protocol from {offer.key} rejected, previous kept: {reason}"
        log.append(LogLine(offer.t_s, "warning", text))
        alerts.append(Alert(offer.t_s, "protocol", text))

    for item in offers:
        doc = item.document
        if not isinstance(doc, Mapping):
            reject(item, "not a JSON object")
            continue
        inner, problems = verify(doc)
        if problems:
            reject(item, "; ".join(str(p) for p in problems))
            continue
        try:
            link = parse_link(inner, source=item.key)
        except ProtocolRejected as exc:
            reject(item, "; ".join(str(p) for p in exc.problems))
            continue
        if link.network != network:
            reject(item, f"network {link.network!r} is not {network!r}")
            continue
        if link.valid_until_unix_s <= now_unix_s:
            reject(item, f"{link.link_id} v{link.version} expired at {link.valid_until_unix_s}")
            continue
        current = links.get(link.link_id)
        newest = max(
            (x.version for x in (current, pending.get(link.link_id)) if x is not None),
            default=None,
        )
        if newest is not None and link.version <= newest:
            same = current is not None and current.version == link.version
            if same and current is not None and current.document == link.document:
                continue  # the same document again (a get reply and a put): nothing to do
            reject(item, f"{link.link_id} v{link.version} is not newer than v{newest}")
            continue
        if link.valid_from_unix_s > now_unix_s:
            pending[link.link_id] = link
            log.append(LogLine(item.t_s, "info", f"{link.link_id} v{link.version} pending"))
            continue
        links[link.link_id] = link
        replaced.append(link.link_id)
        old = "" if current is None else f" (was v{current.version})"
        log.append(LogLine(item.t_s, "info", f"protocol {link.link_id} v{link.version}{old}"))

    for link_id, link in list(pending.items()):
        if link.valid_from_unix_s <= now_unix_s:
            del pending[link_id]
            if link.valid_until_unix_s > now_unix_s:
                links[link_id] = link
                replaced.append(link_id)
                log.append(
                    LogLine(now_unix_s, "info", f"protocol {link_id} v{link.version} now valid")
                )
    new = ProtocolCache(MappingProxyType(links), MappingProxyType(pending))
    return new, CacheReport(tuple(log), tuple(alerts), tuple(replaced))
