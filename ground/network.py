"""The ground's view of a network file: links to broadcast and the operator's routes.

``skylane ground --network FILE`` accepts a network file (``skylane.network/1``) or a single
link file (``skylane.link/1``, e.g. the paper's link), which becomes a one-link network.
The network schema has no routes; they come from a ``--routes FILE`` JSON object
``{"vehicle": ["L1", "L2"], ...}`` or from ``skylane ground route VEHICLE L1,L2``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from protocols import Link, Network, Problem, ProtocolRejected, load_document
from protocols.document.schema import MAX_NETWORK_DOCUMENT_BYTES, NAME_PATTERN
from protocols.document.strict_json import decode_json
from protocols.errors import read_document

ROUTE_SCHEMA = "skylane.route/1"
_NAME = re.compile(NAME_PATTERN)


def load_network_file(path: str | Path) -> Network:
    """Read and validate a network or single-link file.

    Raises
    ------
    ProtocolRejected
        With every problem, source = ``str(path)`` (the command line prints one
        ``FILE: field: reason`` line each).
    """
    doc = load_document(path)
    if isinstance(doc, Network):
        return doc
    return single_link_network(doc)


def single_link_network(link: Link) -> Network:
    """A one-link :class:`Network` around ``link``."""
    return Network(name=link.network, links={link.link_id: link}, document={})


def route_problems(vehicle: str, links: Sequence[str], network: Network) -> list[Problem]:
    """Every reason ``links`` is not a flyable route for ``vehicle`` in ``network``.

    A route is a non-empty sequence of known links in which each link is in the ``next`` of
    the one before (so every hand-over is a junction the network checked).
    """
    problems: list[Problem] = []
    where = f"routes.{vehicle}"
    if not isinstance(vehicle, str) or not _NAME.match(vehicle):
        problems.append(Problem(where, f"vehicle id {vehicle!r} is not a valid name"))
    if isinstance(links, str) or not isinstance(links, Sequence) or not links:
        problems.append(Problem(where, "must be a non-empty list of link ids"))
        return problems
    for i, lid in enumerate(links):
        if not isinstance(lid, str) or lid not in network.links:
            known = ", ".join(sorted(network.links))
            problems.append(Problem(f"{where}[{i}]", f"unknown link {lid!r} (known: {known})"))
    if problems:
        return problems
    for i, (a, b) in enumerate(itertools.pairwise(links)):
        if b not in network.links[a].next_links:
            problems.append(
                Problem(
                    f"{where}[{i + 1}]",
                    f"{b!r} does not follow {a!r} (its next: {list(network.links[a].next_links)})",
                )
            )
    return problems


def parse_routes(doc: Any, network: Network, source: str = "") -> dict[str, tuple[str, ...]]:
    """Validate a ``{vehicle: [link, ...]}`` object against ``network``.

    Raises
    ------
    ProtocolRejected
        With every problem found.
    """
    if not isinstance(doc, Mapping):
        raise ProtocolRejected(
            [Problem("", 'expected a JSON object {"vehicle": ["L1", ...]}')], source
        )
    problems: list[Problem] = []
    routes: dict[str, tuple[str, ...]] = {}
    for vehicle, links in doc.items():
        own = route_problems(vehicle, links, network)
        problems += own
        if not own:
            routes[vehicle] = tuple(links)
    if problems:
        raise ProtocolRejected(problems, source)
    return routes


def load_routes(path: str | Path, network: Network) -> dict[str, tuple[str, ...]]:
    """Read a routes file (see :func:`parse_routes`); problems carry ``source = str(path)``."""
    source, limit = str(path), MAX_NETWORK_DOCUMENT_BYTES
    doc = decode_json(read_document(path, limit), source, limit)
    return parse_routes(doc, network, source)


def route_document(
    network: str, vehicle: str, links: Sequence[str], version: int
) -> dict[str, Any]:
    """The ``skylane.route/1`` object published on ``skylane/<net>/route/<vehicle>``."""
    return {
        "schema": ROUTE_SCHEMA,
        "network": network,
        "vehicle": vehicle,
        "version": version,
        "links": list(links),
    }
