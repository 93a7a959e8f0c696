"""What a restarted ground takes back from its journal: the replay of the events, pure.

:func:`recover` folds the events in order into a :class:`Recovered`: per link the last
protocol published (its version, document and exact bytes), per vehicle the last route
(links and route version), every admission grant with the entry state it was decided on,
and the alert episodes still open. A ground that starts on it continues from there
(:mod:`ground.station`): versions above the last, grants honoured and their places taken,
routes kept, open alerts still open.

:class:`Recorder` is what the station writes to (``sqlite_io.JournalFile`` on disk,
:class:`MemoryJournal` in tests).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from . import events as ev
from .events import Event


class Recorder(Protocol):
    """A journal the station appends to; ``append`` returns only once the event is durable."""

    def append(self, event: Event) -> Event: ...

    def events(self) -> list[Event]: ...


class MemoryJournal:
    """A :class:`Recorder` in memory (tests)."""

    def __init__(self, events: Sequence[Event] = ()) -> None:
        self._events: list[Event] = list(events)

    def append(self, event: Event) -> Event:
        stored = replace(event, seq=len(self._events) + 1)
        self._events.append(stored)
        return stored

    def events(self) -> list[Event]:
        return list(self._events)


@dataclass(frozen=True)
class ProtocolRecord:
    """The last protocol journaled for one link."""

    link: str
    version: int
    document: dict[str, Any]
    payload: bytes
    seq: int


@dataclass(frozen=True)
class GrantRecord:
    """One granted admission and the entry state (link frame) it was decided on."""

    link: str
    vehicles: tuple[str, ...]
    slot_unix_s: float
    q_m: tuple[tuple[float, ...], ...]
    p_mps: tuple[tuple[float, ...], ...]
    decision: dict[str, Any]
    seq: int


@dataclass(frozen=True)
class Recovered:
    """The ground's durable state as of the journal's last event."""

    protocols: dict[str, ProtocolRecord] = field(default_factory=dict)
    routes: dict[str, tuple[tuple[str, ...], int]] = field(default_factory=dict)
    grants: tuple[GrantRecord, ...] = ()
    open_alerts: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    starts: int = 0
    clean_stop: bool = True  # the last start has its stop (False: the ground died)
    last_seq: int = 0
    network: str = ""
    #: per link, the digest of the network file's protocol at the last start
    file_digests: dict[str, str] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return self.last_seq == 0


def recover(events: Iterable[Event]) -> Recovered:
    """Fold ``events`` (journal order) into what a restarted ground resumes from."""
    protocols: dict[str, ProtocolRecord] = {}
    routes: dict[str, tuple[tuple[str, ...], int]] = {}
    requests: dict[int, Event] = {}
    grants: dict[tuple[str, tuple[str, ...], float], GrantRecord] = {}
    open_alerts: dict[tuple[str, str], dict[str, Any]] = {}
    starts, clean, last, network = 0, True, 0, ""
    digests: dict[str, str] = {}
    for e in events:
        last = max(last, e.seq)
        d = e.doc
        if e.kind == ev.GROUND_START:
            starts += 1
            clean = False
            network = str(d.get("network", network))
            digests = {str(k): str(v) for k, v in dict(d.get("file_links", {})).items()}
        elif e.kind == ev.GROUND_STOP:
            clean = True
        elif e.kind == ev.PROTOCOL and e.payload is not None:
            version = int(d["version"])
            prev = protocols.get(e.link)
            if prev is None or version > prev.version:
                protocols[e.link] = ProtocolRecord(
                    e.link, version, dict(d["document"]), e.payload, e.seq
                )
        elif e.kind == ev.ROUTE:
            routes[e.vehicle] = (tuple(d["links"]), int(d["version"]))
        elif e.kind == ev.ADMISSION_REQUEST:
            requests[e.seq] = e
        elif e.kind == ev.ADMISSION_DECISION and d.get("granted"):
            req = requests.get(int(d.get("request_seq", -1)))
            if req is None or d.get("slot_unix_s") is None:
                continue
            vehicles = tuple(str(v) for v in d.get("vehicles", ()))
            key = (e.link, vehicles, float(d["slot_unix_s"]))
            if key in grants:
                continue  # a retried request answered with the same grant
            grants[key] = GrantRecord(
                e.link,
                vehicles,
                float(d["slot_unix_s"]),
                tuple(tuple(map(float, row)) for row in req.doc["q_m"]),
                tuple(tuple(map(float, row)) for row in req.doc["p_mps"]),
                dict(d),
                e.seq,
            )
        elif e.kind == ev.ALERT:
            open_alerts[(str(d.get("kind", "")), e.vehicle)] = dict(d)
        elif e.kind == ev.ALERT_CLEARED:
            open_alerts.pop((str(d.get("kind", "")), e.vehicle), None)
    return Recovered(
        protocols,
        routes,
        tuple(sorted(grants.values(), key=lambda g: g.seq)),
        open_alerts,
        starts,
        clean,
        last,
        network,
        digests,
    )
