"""skylane protocols: the link model, its validation and the paper's math (pure, vectorised).

Only the model, the errors and the loader are imported here, so that ``import protocols``
stays light; the math (``protocols.control``), the documents (``protocols.document``) and
trust and wire (``protocols.wire``) are imported by module name where they are used.
"""

from protocols.document.link import Faces, Link, Network, Origin
from protocols.document.loader import (
    link_to_document,
    load_document,
    load_link,
    load_network,
    parse_document,
    parse_link,
    parse_network,
)
from protocols.errors import LinkInfeasible, Problem, ProtocolRejected

__all__ = [
    "Faces",
    "Link",
    "LinkInfeasible",
    "Network",
    "Origin",
    "Problem",
    "ProtocolRejected",
    "link_to_document",
    "load_document",
    "load_link",
    "load_network",
    "parse_document",
    "parse_link",
    "parse_network",
]
