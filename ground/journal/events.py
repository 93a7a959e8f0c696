"""The journal's event model: what the ground records, one immutable event per fact.

Pure (no file, no clock). An :class:`Event` is one row of the journal: a sequence number
given by the store, the ground time it happened, its kind (:data:`KINDS`), the vehicle and
link it is about (``""`` when none), a JSON object with the details and, for a protocol, the
exact bytes that were published (the signed envelope when the ground signs).

Kinds and their ``doc`` (docs/reliability.md has the full table):

* ``ground_start`` / ``ground_stop``: ``{"network", "pid", "resumed"}`` / ``{"reason"}``;
* ``protocol``: ``{"version", "valid_until_unix_s", "sha256", "document", "why"}``, and the
  published bytes in ``payload``;
* ``route``: ``{"links", "version"}``;
* ``admission_request``: ``{"vehicles", "q_m", "p_mps", "earliest_unix_s"}`` (the request
  as decoded, with the entry state the decision is based on);
* ``admission_decision``: the ``skylane.admission/1`` reply (:meth:`Decision.to_document`);
* ``alert``: the ``skylane.alert/1`` document of an episode that opened;
  ``alert_cleared``: ``{"kind"}`` of one that closed;
* ``operator``: ``{"action", "ok", "request", "reply"}`` (a swap, a route command, a reload).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

#: bumped when a column or a kind's ``doc`` changes meaning (sqlite_io refuses newer files)
SCHEMA_VERSION = 1
JOURNAL_SCHEMA = f"skylane.journal/{SCHEMA_VERSION}"

GROUND_START = "ground_start"
GROUND_STOP = "ground_stop"
PROTOCOL = "protocol"
ROUTE = "route"
ADMISSION_REQUEST = "admission_request"
ADMISSION_DECISION = "admission_decision"
ALERT = "alert"
ALERT_CLEARED = "alert_cleared"
OPERATOR = "operator"
KINDS = (
    GROUND_START,
    GROUND_STOP,
    PROTOCOL,
    ROUTE,
    ADMISSION_REQUEST,
    ADMISSION_DECISION,
    ALERT,
    ALERT_CLEARED,
    OPERATOR,
)


@dataclass(frozen=True)
class Event:
    """One journal entry.

    Attributes
    ----------
    seq : int
        Position in the journal (1, 2, ...; 0 before the store gives one).
    t_unix_s : float
        Ground time it was recorded, Unix s.
    kind : str
        One of :data:`KINDS`.
    vehicle, link : str
        What it is about (``""`` when nothing in particular).
    doc : dict
        The details (JSON-serialisable, finite numbers or None).
    payload : bytes or None
        A protocol's published bytes.
    """

    seq: int
    t_unix_s: float
    kind: str
    vehicle: str = ""
    link: str = ""
    doc: dict[str, Any] = field(default_factory=dict)
    payload: bytes | None = None

    def doc_json(self) -> str:
        """``doc`` as compact JSON with sorted keys (what the store keeps)."""
        return json.dumps(self.doc, sort_keys=True, separators=(",", ":"), allow_nan=False)

    def to_record(self) -> dict[str, Any]:
        """A flat JSON object for export: payload as UTF-8 text when it is, else hex."""
        payload: str | None = None
        if self.payload is not None:
            try:
                payload = self.payload.decode()
            except UnicodeDecodeError:
                payload = "hex:" + self.payload.hex()
        return {
            "seq": self.seq,
            "t_unix_s": self.t_unix_s,
            "kind": self.kind,
            "vehicle": self.vehicle,
            "link": self.link,
            "doc": self.doc,
            "payload": payload,
        }


def finite(x: float | None) -> float | None:
    """JSON-safe number: NaN and infinities become None."""
    return None if x is None or not math.isfinite(x) else float(x)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class EventFilter:
    """Which events to list or export (every field optional; all given must match)."""

    vehicle: str | None = None
    link: str | None = None
    kinds: tuple[str, ...] = ()
    since_unix_s: float | None = None
    until_unix_s: float | None = None

    def matches(self, e: Event) -> bool:
        if self.vehicle is not None and not _about_vehicle(e, self.vehicle):
            return False
        if self.link is not None and e.link != self.link:
            return False
        if self.kinds and e.kind not in self.kinds:
            return False
        if self.since_unix_s is not None and e.t_unix_s < self.since_unix_s:
            return False
        return self.until_unix_s is None or e.t_unix_s <= self.until_unix_s


def _about_vehicle(e: Event, vehicle: str) -> bool:
    """The event names ``vehicle``: its own column, or a member of an admitted group."""
    if e.vehicle == vehicle:
        return True
    members = e.doc.get("vehicles")
    return isinstance(members, list) and vehicle in members
