"""Read, validate and build links and networks; write a link back to its document.

Everything a user can get wrong becomes a :class:`~protocols.errors.Problem`; all of them are
collected and raised at once as one :class:`~protocols.errors.ProtocolRejected`. Structural
problems (types, missing and unknown fields, shapes) come first; the semantic checks
(:func:`protocols.document.schema.scalar_problems`,
:func:`protocols.document.geometry.geometry_problems`)
run only on a structurally sound document, because they need its numbers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from protocols.document.geometry import geometry_problems, junction_problems
from protocols.document.link import Faces, Link, Network, Origin, frozen_array
from protocols.document.schema import (
    LINK_SCHEMA,
    MAX_LINK_DOCUMENT_BYTES,
    MAX_NETWORK_DOCUMENT_BYTES,
    NETWORK_SCHEMA,
    FacesModel,
    LinkDocument,
    scalar_problems,
    validate_link_document,
    validate_network_document,
)
from protocols.document.strict_json import decode_json
from protocols.errors import Problem, ProtocolRejected, read_document


def _read_json(path: str | Path, limit_bytes: int) -> Any:
    return decode_json(read_document(path, limit_bytes), str(path), limit_bytes)


def _expect_object(raw: Any, expected_schema: str, source: str) -> Mapping[str, Any]:
    """Refuse a document that is not an object or carries the other (or an unknown) schema."""
    if not isinstance(raw, Mapping):
        kind = "a list" if isinstance(raw, list) else type(raw).__name__
        raise ProtocolRejected(
            [Problem("", f"expected a JSON object ({expected_schema}), got {kind}")], source
        )
    doc: dict[str, Any] = dict(raw)  # pydantic's strict mode wants a dict, not any Mapping
    schema = doc.get("schema")
    if isinstance(schema, str) and schema != expected_schema:
        hint = {
            LINK_SCHEMA: " (this is a single link file; load it with load_link)",
            NETWORK_SCHEMA: " (this is a network file; load it with load_network)",
        }.get(schema, " (unknown schema)")
        raise ProtocolRejected(
            [Problem("schema", f"expected {expected_schema}, got {schema!r}{hint}")], source
        )
    return doc


def _faces(model: FacesModel) -> Faces:
    return Faces(
        A=frozen_array(model.A, (len(model.A), 3)),
        b_m=frozen_array(model.b_m, (len(model.b_m),)),
    )


def _build(doc: LinkDocument, raw: Mapping[str, Any]) -> Link:
    return Link(
        network=doc.network,
        link_id=doc.link,
        version=doc.version,
        valid_from_unix_s=doc.valid_from_unix_s,
        valid_until_unix_s=doc.valid_until_unix_s,
        origin=Origin(doc.origin.lat_deg, doc.origin.lon_deg, doc.origin.alt_m),
        yaw_deg=doc.yaw_deg,
        walls=_faces(doc.walls),
        entrance=_faces(doc.entrance),
        exit=_faces(doc.exit),
        v_hat_mps=frozen_array(doc.v_hat_mps, (3,)),
        v_max_mps=doc.v_max_mps,
        v_min_mps=doc.v_min_mps,
        d_min_m=doc.d_min_m,
        d_hat_m=doc.d_hat_m,
        d_b_min_m=doc.d_b_min_m,
        d_hat_b_m=doc.d_hat_b_m,
        K_per_s=doc.K_per_s,
        eps=doc.eps,
        entry_period_s=doc.entry_period_s,
        entries_per_period=doc.entries_per_period,
        next_links=tuple(doc.next),
        document=json.loads(json.dumps(dict(raw))),
    )


def link_problems(link: Link) -> list[Problem]:
    """Semantic problems of a structurally valid link: its numbers, then its geometry."""
    problems = scalar_problems(link)
    # The geometric checks need positive distances and a non-zero v_hat to say anything useful.
    bad_inputs = any(p.field in {"d_hat_b_m", "v_min_mps", "v_max_mps"} for p in problems)
    if not bad_inputs and link.speed_hat_mps > 0.0:
        problems += geometry_problems(link)
    return problems


def _size_problems(raw: Mapping[str, Any], prefix: str) -> list[Problem]:
    try:
        size = len(json.dumps(raw, separators=(",", ":"), allow_nan=True).encode())
    except (TypeError, ValueError):
        return []  # not JSON-serialisable: the structural check names the offending field
    except RecursionError:
        return [Problem(prefix, "document is nested too deeply")]
    if size <= MAX_LINK_DOCUMENT_BYTES:
        return []
    return [
        Problem(prefix, f"link document is {size} bytes; the limit is {MAX_LINK_DOCUMENT_BYTES}")
    ]


def parse_link(doc: Mapping[str, Any], source: str = "") -> Link:
    """Validate one link document and build its :class:`Link`.

    Parameters
    ----------
    doc : Mapping
        The decoded JSON object (design.md section 3, unsigned form).
    source : str
        Where it came from, for error messages.

    Raises
    ------
    ProtocolRejected
        With every problem found.
    """
    raw = _expect_object(doc, LINK_SCHEMA, source)
    problems = _size_problems(raw, "")
    typed, structural = validate_link_document(raw)
    problems += structural
    if typed is None or problems:
        raise ProtocolRejected(problems, source)
    link = _build(typed, raw)
    problems = link_problems(link)
    if problems:
        raise ProtocolRejected(problems, source)
    return link


def parse_network(doc: Mapping[str, Any], source: str = "") -> Network:
    """Validate a network document (every link, names, ``next`` references, junctions).

    Raises
    ------
    ProtocolRejected
        With every problem found; link problems are prefixed ``links[i].``.
    """
    raw = _expect_object(doc, NETWORK_SCHEMA, source)
    raw_links = raw.get("links")
    problems: list[Problem] = []
    if isinstance(raw_links, list):
        for i, item in enumerate(raw_links):
            if isinstance(item, Mapping):
                problems += _size_problems(item, f"links[{i}]")
    typed, structural = validate_network_document(raw)
    problems += structural
    if typed is None or problems:
        raise ProtocolRejected(problems, source)
    links: dict[str, Link] = {}
    first_index: dict[str, int] = {}
    invalid: set[str] = set()
    for i, link_doc in enumerate(typed.links):
        prefix = f"links[{i}]"
        if link_doc.network != typed.network:
            problems.append(
                Problem(
                    f"{prefix}.network",
                    f"is {link_doc.network!r} but the network file is {typed.network!r}",
                )
            )
        if link_doc.link in first_index:
            problems.append(
                Problem(
                    f"{prefix}.link",
                    f"duplicate link id {link_doc.link!r} "
                    f"(also links[{first_index[link_doc.link]}])",
                )
            )
            continue
        first_index[link_doc.link] = i
        link = _build(link_doc, raw_links[i])  # type: ignore[index]
        own = link_problems(link)
        if own:
            invalid.add(link.link_id)
        problems += [Problem(_join(prefix, p.field), p.reason) for p in own]
        links[link.link_id] = link
    problems += _next_problems(links, first_index, invalid)
    if problems:
        raise ProtocolRejected(problems, source)
    return Network(name=typed.network, links=links, document=json.loads(json.dumps(dict(raw))))


def _join(prefix: str, field: str) -> str:
    return f"{prefix}.{field}" if field else prefix


def _next_problems(
    links: Mapping[str, Link], index: Mapping[str, int], invalid: set[str]
) -> list[Problem]:
    """Problems of every ``next`` entry; junctions are checked only between valid links."""
    problems = []
    for lid, link in links.items():
        seen: set[str] = set()
        for j, nxt in enumerate(link.next_links):
            where = f"links[{index[lid]}].next[{j}]"
            if nxt in seen:
                problems.append(Problem(where, f"{nxt!r} is listed twice"))
            elif nxt == lid:
                problems.append(Problem(where, f"link {lid!r} cannot follow itself"))
            elif nxt not in links:
                problems.append(Problem(where, f"unknown link {nxt!r} (not in this network)"))
            elif lid not in invalid and nxt not in invalid:
                problems += [Problem(where, r) for r in junction_problems(link, links[nxt])]
            seen.add(nxt)
    return problems


def load_link(path: str | Path) -> Link:
    """Read and validate a link file (``skylane.link/1``); see :func:`parse_link`."""
    return parse_link(_read_json(path, MAX_LINK_DOCUMENT_BYTES), str(path))


def load_network(path: str | Path) -> Network:
    """Read and validate a network file (``skylane.network/1``); see :func:`parse_network`."""
    return parse_network(_read_json(path, MAX_NETWORK_DOCUMENT_BYTES), str(path))


def parse_document(doc: Any, source: str = "") -> Link | Network:
    """Parse a link or a network document, chosen by its ``schema`` field."""
    if isinstance(doc, Mapping) and doc.get("schema") == NETWORK_SCHEMA:
        return parse_network(doc, source)
    return parse_link(doc, source)


def load_document(path: str | Path) -> Link | Network:
    """Read a link or a network file, chosen by its ``schema`` field (for ``link check``)."""
    return parse_document(_read_json(path, MAX_NETWORK_DOCUMENT_BYTES), str(path))


def _num(x: float) -> float | int:
    # Keep integral values integral so the document reads like the hand-written one.
    return int(x) if math.isfinite(x) and float(x).is_integer() and abs(x) < 2**53 else float(x)


def _faces_doc(faces: Faces) -> dict[str, Any]:
    return {
        "A": [[_num(v) for v in row] for row in faces.A.tolist()],
        "b_m": [_num(v) for v in faces.b_m.tolist()],
    }


def link_to_document(link: Link) -> dict[str, Any]:
    """The unsigned ``skylane.link/1`` document of ``link``; :func:`parse_link` inverts it."""
    axes: Any = "ENU" if link.yaw_deg == 90.0 else {"yaw_deg": _num(link.yaw_deg)}
    return {
        "schema": LINK_SCHEMA,
        "network": link.network,
        "link": link.link_id,
        "version": link.version,
        "valid_from_unix_s": _num(link.valid_from_unix_s),
        "valid_until_unix_s": _num(link.valid_until_unix_s),
        "origin": {
            "lat_deg": link.origin.lat_deg,
            "lon_deg": link.origin.lon_deg,
            "alt_m": _num(link.origin.alt_m),
        },
        "axes": axes,
        "walls": _faces_doc(link.walls),
        "entrance": _faces_doc(link.entrance),
        "exit": _faces_doc(link.exit),
        "v_hat_mps": [_num(v) for v in link.v_hat_mps.tolist()],
        "v_max_mps": _num(link.v_max_mps),
        "v_min_mps": _num(link.v_min_mps),
        "d_min_m": _num(link.d_min_m),
        "d_hat_m": _num(link.d_hat_m),
        "d_b_min_m": _num(link.d_b_min_m),
        "d_hat_b_m": _num(link.d_hat_b_m),
        "K_per_s": _num(link.K_per_s),
        "eps": _num(link.eps),
        "entry_period_s": _num(link.entry_period_s),
        "entries_per_period": link.entries_per_period,
        "next": list(link.next_links),
    }
