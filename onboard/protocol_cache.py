"""The protocol cache: which version of each link's protocol the executor flies.

Pure. Offers (documents as received) are validated with
:func:`protocols.document.loader.parse_link`;
a newer valid version replaces the old one, an invalid, foreign, expired, older or equal one
is rejected with a logged reason and the old one kept (design.md §3). A document whose
validity starts more than the clock-skew tolerance (:data:`protocols.wire.signing.DEFAULT_SKEW_S`,
2 s) in the future is rejected too, as ``skylane protocol verify`` does (issue 6); one within
the tolerance is flown at once (the ground's clock may run a little ahead of ours).

Received bytes become offers through :func:`offer_from_bytes`, which applies the same decoding
rules as the verifier (64 KiB limit, strict UTF-8, no duplicate keys, bounded nesting), so a
document the CLI refuses is refused in flight for the same reason.

Signatures: a :data:`Verifier` takes the received document and returns the inner link
document and the problems found. With ``skylane onboard --trust DIR`` it is
:func:`protocols.wire.signing.envelope_verifier` over a :class:`protocols.wire.keys.TrustStore`
(only
``skylane.signed/1`` envelopes signed by a key in DIR pass); without, :func:`accept_unsigned`
takes link documents as they are and envelopes' payloads unchecked (the runner warns once).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from onboard.types import Alert, LogLine, ProtocolOffer
from protocols.document.link import Link
from protocols.document.loader import parse_link
from protocols.document.strict_json import decode_json
from protocols.errors import Problem, ProtocolRejected
from protocols.wire.signing import DEFAULT_SKEW_S, SIGNED_SCHEMA, freshness_problems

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


def offer_from_bytes(t_s: float, key: str, data: bytes) -> ProtocolOffer:
    """A received document as an offer, decoded as the verifier decodes (never raises).

    Undecodable bytes (too large, not UTF-8, bad JSON, a duplicate key, nested too deeply)
    become an offer whose document is the reason, a ``str``, which :func:`offer` rejects
    with that reason and the previous protocol kept.
    """
    try:
        doc: object = decode_json(data, source=key)
    except ProtocolRejected as exc:
        doc = "; ".join(p.reason for p in exc.problems)
    return ProtocolOffer(t_s, key, doc)


@dataclass(frozen=True)
class ProtocolCache:
    """The protocol flown per link id."""

    links: Mapping[str, Link] = field(default_factory=lambda: MappingProxyType({}))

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
    skew_s: float = DEFAULT_SKEW_S,
) -> tuple[ProtocolCache, CacheReport]:
    """Apply received documents.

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
    skew_s : float
        How far ``valid_from_unix_s`` may lie ahead of ``now_unix_s``, s.

    Returns
    -------
    (ProtocolCache, CacheReport)
    """
    offers = list(offers)
    if not offers:
        return cache, CacheReport()  # the common step: nothing arrived
    links = dict(cache.links)
    log: list[LogLine] = []
    alerts: list[Alert] = []
    replaced: list[str] = []

    def reject(offer: ProtocolOffer, reason: str) -> None:
        text = f"protocol from {offer.key} rejected, previous kept: {reason}"
        log.append(LogLine(offer.t_s, "warning", text))
        alerts.append(Alert(offer.t_s, "protocol", text))

    for item in offers:
        doc = item.document
        if isinstance(doc, str):  # offer_from_bytes could not decode it: doc is the reason
            reject(item, doc)
            continue
        if not isinstance(doc, Mapping):
            reject(item, f"expected a JSON object, got {type(doc).__name__}")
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
        current = links.get(link.link_id)
        if current is not None and current.document == link.document:
            continue  # the same document again (a get reply and a put): nothing to do
        # replay, expiry, not yet valid: the same rules and words as `skylane protocol verify`
        problems = freshness_problems(
            link,
            now_unix_s=now_unix_s,
            flown_version=None if current is None else current.version,
            skew_s=skew_s,
            prefix="",
        )
        if problems:
            reject(item, f"{link.link_id} v{link.version}: " + "; ".join(map(str, problems)))
            continue
        links[link.link_id] = link
        replaced.append(link.link_id)
        old = "" if current is None else f" (was v{current.version})"
        log.append(LogLine(item.t_s, "info", f"protocol {link.link_id} v{link.version}{old}"))

    new = ProtocolCache(MappingProxyType(links))
    return new, CacheReport(tuple(log), tuple(alerts), tuple(replaced))
