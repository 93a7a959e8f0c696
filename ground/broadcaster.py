"""What the ground broadcasts: every link's protocol document and every vehicle's route.

Pure bookkeeping, no transport: it holds the current version of each link, turns a link into
the bytes to publish (:func:`protocol_bytes`, the one place where signing will slot in), and
produces ``(key, payload)`` publications for ``zenoh_io`` to put. Versions only go up: a
swapped or reloaded link that changed gets ``max(its own version, current + 1)``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import replace
from typing import Any

from protocols import Link, Network, Problem, ProtocolRejected, link_to_document, parse_link
from protocols.document.geometry import junction_problems
from protocols.wire import topics
from protocols.wire.signing import Signer

from .network import route_document, route_problems

Publication = tuple[str, bytes]


def protocol_bytes(link: Link, signer: Signer | None = None) -> bytes:
    """The payload published for ``link``.

    Without a signer: its ``skylane.link/1`` document as JSON with sorted keys and no
    whitespace, so the bytes are a function of the link alone. With one (``skylane ground
    --key``): the canonical bytes of its signed ``skylane.signed/1`` envelope
    (:meth:`protocols.wire.signing.Signer.encode`, docs/signing.md).
    """
    if signer is not None:
        return signer.encode(link)
    doc = link_to_document(link)
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _with_version(link: Link, version: int) -> Link:
    doc = dict(link.document) or link_to_document(link)
    doc["version"] = version
    return replace(link, version=version, document=doc)


def content_digest(link: Link) -> str:
    """SHA-256 of a link's protocol less its version (equal digests: the same protocol)."""
    text = json.dumps(_comparable(link), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _comparable(link: Link) -> dict[str, Any]:
    doc = link_to_document(link)
    doc.pop("version")
    return doc


class Broadcaster:
    """Current protocols and routes of one network.

    Parameters
    ----------
    network : Network
        The validated network (its links at their file versions).
    routes : mapping of vehicle id to link ids, optional
        Validated routes (:func:`ground.network.parse_routes`).
    encode : callable, optional
        Link -> bytes to publish; :func:`protocol_bytes` (with ``signer``) if not given.
    signer : Signer, optional
        Sign every protocol published (``skylane ground --key``).
    serves : collection of link ids, optional
        A ground shard's links (default every link): only their protocols are published, and
        only the routes whose first link is one of them (every route is still checked
        against the whole network, and kept: a shard knows where its vehicles go next).
    """

    def __init__(
        self,
        network: Network,
        routes: Mapping[str, Sequence[str]] | None = None,
        *,
        encode: Callable[[Link], bytes] | None = None,
        signer: Signer | None = None,
        serves: Collection[str] | None = None,
    ) -> None:
        self._serves = None if serves is None else frozenset(serves)
        self._network = network
        self._links: dict[str, Link] = dict(network.links)
        self.signer = signer
        self._encode = encode or (lambda link: protocol_bytes(link, signer))
        self._payloads: dict[str, bytes] = {
            lid: self._encode(lk) for lid, lk in self._links.items()
        }
        self._routes: dict[str, tuple[tuple[str, ...], int]] = {}
        #: per link, the highest version ever published (a journal's, after a restart)
        self._floor: dict[str, int] = {lid: lk.version for lid, lk in self._links.items()}
        for vehicle, links in (routes or {}).items():
            self.set_route(vehicle, links)

    @property
    def name(self) -> str:
        """Network name (the ``<net>`` of every key)."""
        return self._network.name

    @property
    def links(self) -> dict[str, Link]:
        """Current link of each id (a copy)."""
        return dict(self._links)

    @property
    def network(self) -> Network:
        """The current links as a :class:`Network`."""
        return Network(name=self.name, links=dict(self._links), document=self._network.document)

    @property
    def routes(self) -> dict[str, tuple[str, ...]]:
        return {v: links for v, (links, _) in self._routes.items()}

    # -- publications -------------------------------------------------------------------

    def protocol_publication(self, link_id: str) -> Publication:
        """``(key, payload)`` of one link's current protocol."""
        return topics.protocol_key(self.name, link_id), self._payloads[link_id]

    def protocol_publications(self) -> list[Publication]:
        """Every served link's current protocol, in file order."""
        return [self.protocol_publication(lid) for lid in self._links if self.serves(lid)]

    def serves(self, link_id: str) -> bool:
        """Whether this ground publishes ``link_id`` (its shard owns it)."""
        return self._serves is None or link_id in self._serves

    def serves_route(self, vehicle: str) -> bool:
        """Whether this ground publishes ``vehicle``'s route: it serves its first link."""
        links = self._routes.get(vehicle, ((), 0))[0]
        return bool(links) and self.serves(links[0])

    def route_entry(self, vehicle: str) -> tuple[tuple[str, ...], int]:
        """A vehicle's route and its route version."""
        return self._routes[vehicle]

    def route_publication(self, vehicle: str) -> Publication:
        links, version = self._routes[vehicle]
        doc = route_document(self.name, vehicle, links, version)
        return topics.route_key(self.name, vehicle), json.dumps(doc, separators=(",", ":")).encode()

    def route_publications(self) -> list[Publication]:
        return [self.route_publication(v) for v in self._routes if self.serves_route(v)]

    # -- a restart ----------------------------------------------------------------------

    def resume(
        self, published: Mapping[str, tuple[Link, bytes]], keep: Collection[str] = ()
    ) -> list[str]:
        """Continue from what an earlier run published (link id -> (link, exact bytes)).

        For a link in ``keep`` the published protocol stands (an operator's swap survives a
        restart when the network file was not edited meanwhile); for the others the file's.
        One that equals the published protocol keeps its version and bytes; one that does not
        (or whose bytes would differ, e.g. another signing key) gets a version above the
        published one, never an older or repeated number. Returns the ids of links whose
        version is new (the caller records them).
        """
        fresh: list[str] = []
        for lid, (old, _) in published.items():
            self._floor[lid] = max(self._floor.get(lid, 0), old.version)
        for lid, link in list(self._links.items()):
            record = published.get(lid)
            if record is not None:
                old, payload = record
                if lid in keep:
                    link = old
                if _comparable(old) == _comparable(link) and self._encode(old) == payload:
                    self._links[lid], self._payloads[lid] = old, payload
                    continue
                if link.version <= old.version:
                    link = _with_version(link, old.version + 1)
            self._install(link)
            fresh.append(lid)
        return fresh

    def restore_routes(self, routes: Mapping[str, tuple[Sequence[str], int]]) -> list[str]:
        """Take back routes (vehicle -> (links, route version)); returns the vehicles whose
        route no longer fits the network and was dropped."""
        dropped = []
        for vehicle, (links, version) in routes.items():
            if route_problems(vehicle, links, self.network):
                dropped.append(vehicle)
                continue
            self._routes[vehicle] = (tuple(links), int(version))
        return dropped

    # -- changes ------------------------------------------------------------------------

    def set_route(self, vehicle: str, links: Sequence[str]) -> Publication:
        """Assign (or change) a vehicle's route; returns the publication to put.

        Raises
        ------
        ProtocolRejected
            If a link is unknown or a hand-over is not a junction of the network.
        """
        problems = route_problems(vehicle, links, self.network)
        if problems:
            raise ProtocolRejected(problems, f"route {vehicle}")
        _, version = self._routes.get(vehicle, ((), 0))
        self._routes[vehicle] = (tuple(links), version + 1)
        return self.route_publication(vehicle)

    def swap(self, doc: Mapping[str, Any], source: str = "swap") -> Link:
        """Replace one link's protocol by ``doc``; returns the link as now published.

        The document must name this network and an existing link, pass every check of
        :func:`protocols.parse_link`, and keep every junction with its neighbours non-empty.
        Its version is raised to ``current + 1`` if it is not already higher.

        Raises
        ------
        ProtocolRejected
            With every problem found; nothing changes then.
        """
        link = parse_link(doc, source)
        problems: list[Problem] = []
        if link.network != self.name:
            problems.append(
                Problem("network", f"is {link.network!r}; this ground serves {self.name!r}")
            )
        current = self._links.get(link.link_id)
        if current is None:
            known = ", ".join(self._links)
            problems.append(Problem("link", f"unknown link {link.link_id!r} (known: {known})"))
        if problems:
            raise ProtocolRejected(problems, source)
        assert current is not None
        problems += self._junction_problems(link)
        if problems:
            raise ProtocolRejected(problems, source)
        floor = max(current.version, self._floor.get(link.link_id, 0))
        if link.version <= floor:
            link = _with_version(link, floor + 1)
        self._install(link)
        return link

    def reload(self, network: Network) -> list[str]:
        """Adopt an edited network file; returns the ids whose protocol changed (or appeared).

        Unchanged links keep their current version (even if they were swapped); changed
        ones get ``max(file version, current + 1)``; links gone from the file are dropped.

        Raises
        ------
        ProtocolRejected
            If the file names another network (a ground serves one network).
        """
        if network.name != self.name:
            raise ProtocolRejected(
                [Problem("network", f"is {network.name!r}; this ground serves {self.name!r}")],
                "reload",
            )
        changed: list[str] = []
        links: dict[str, Link] = {}
        for lid, link in network.links.items():
            current = self._links.get(lid)
            if current is not None and _comparable(current) == _comparable(link):
                links[lid] = current
                continue
            floor = max(self._floor.get(lid, 0), -1 if current is None else current.version)
            if link.version <= floor:
                link = _with_version(link, floor + 1)
            links[lid] = link
            changed.append(lid)
        self._network = network
        self._links = links
        self._payloads = {lid: self._payloads[lid] for lid in links if lid not in changed}
        for lid in changed:
            self._payloads[lid] = self._encode(links[lid])
            self._floor[lid] = max(self._floor.get(lid, 0), links[lid].version)
        self._payloads = {lid: self._payloads[lid] for lid in links}
        return changed

    def _install(self, link: Link) -> None:
        self._links[link.link_id] = link
        self._payloads[link.link_id] = self._encode(link)
        self._floor[link.link_id] = max(self._floor.get(link.link_id, 0), link.version)

    def _junction_problems(self, link: Link) -> list[Problem]:
        problems: list[Problem] = []
        for j, nxt in enumerate(link.next_links):
            if nxt not in self._links or nxt == link.link_id:
                problems.append(
                    Problem(f"next[{j}]", f"unknown link {nxt!r} (not in this network)")
                )
            else:
                problems += [
                    Problem(f"next[{j}]", r) for r in junction_problems(link, self._links[nxt])
                ]
        for up in self._links.values():
            if up.link_id != link.link_id and link.link_id in up.next_links:
                problems += [Problem("", r) for r in junction_problems(up, link)]
        return problems
