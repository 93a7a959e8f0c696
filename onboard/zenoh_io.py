"""Zenoh at the edge: protocols, route and neighbours in; own state, alerts, liveliness out.

Keys (design.md §4), with ``<net>`` the network and ``<id>`` this vehicle::

    skylane/<net>/link/<link>/protocol      subscribed per route link, and ``get`` at start
    skylane/<net>/route/<id>                subscribed and ``get`` at start
    skylane/<net>/vehicle/*/state           neighbours in (protocols.wire), own state out
    skylane/<net>/alert/<kind>/<id>         alerts out (JSON)
    skylane/<net>/alive/<id>                liveliness token

The session is a peer with multicast scouting off and explicit endpoints. Zenoh calls back
on its own threads; callbacks only append to lock-protected buffers that the runner drains
once per step (latest-value semantics for the route, every protocol document kept in order).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.errors import ProtocolRejected
from protocols.wire import VehicleState, decode

log = logging.getLogger("skylane.onboard.zenoh")


def make_config(connect: Sequence[str] = (), listen: Sequence[str] = ()) -> zenoh.Config:
    """A peer configuration with multicast scouting off and explicit endpoints."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def parse_route(
    payload: bytes, network: str | None = None, vehicle: str | None = None
) -> tuple[str, ...] | str:
    """A route: ``skylane.route/1`` ``{"network", "vehicle", "links": [...]}`` (the ground's
    format) or a bare JSON list of link ids. Returns the link ids, or why not."""
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, ValueError) as exc:
        return f"route is not JSON: {exc}"
    if isinstance(doc, dict):
        for key, mine in (("network", network), ("vehicle", vehicle)):
            if mine is not None and key in doc and doc[key] != mine:
                return f"route is for {key} {doc[key]!r}, not {mine!r}"
    links = doc.get("links") if isinstance(doc, dict) else doc
    if not isinstance(links, list) or not links or not all(isinstance(x, str) and x for x in links):
        return 'route must be a non-empty JSON list of link ids (or {"links": [...]})'
    return tuple(links)


@dataclass
class _Inbox:
    lock: threading.Lock = field(default_factory=threading.Lock)
    protocols: list[ProtocolOffer] = field(default_factory=list)
    neighbours: list[NeighbourObservation] = field(default_factory=list)
    route: tuple[str, ...] | None = None
    grants: dict[str, float] = field(default_factory=dict)  # link -> slot start, Unix s
    last_sample_s: float | None = None
    rejected: int = 0


class ZenohIO:
    """One vehicle's Zenoh session (a context manager)."""

    def __init__(
        self,
        network: str,
        vehicle: str,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        clock: Callable[[], float],
    ) -> None:
        self.network = network
        self.vehicle = vehicle
        self.clock = clock
        self._config = make_config(connect, listen)
        self._inbox = _Inbox()
        self._session: Any = None
        self._entities: list[Any] = []
        self._watched: set[str] = set()
        self._state_pub: Any = None

    def key(self, *parts: str) -> str:
        return "/".join(("skylane", self.network, *parts))

    def __enter__(self) -> ZenohIO:
        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as exc:
            raise OSError(f"cannot open the Zenoh session: {exc}") from None
        s = self._session
        self._entities.append(s.liveliness().declare_token(self.key("alive", self.vehicle)))
        self._entities.append(s.declare_subscriber(self.key("route", self.vehicle), self._on_route))
        self._entities.append(
            s.declare_subscriber(self.key("vehicle", "*", "state"), self._on_state)
        )
        self._state_pub = s.declare_publisher(self.key("vehicle", self.vehicle, "state"))
        self._entities.append(self._state_pub)
        s.get(self.key("route", self.vehicle), self._on_reply_route, timeout=5.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # closing must not fail on a half-closed session
                log.debug("undeclare: %s", exc)
        self._entities.clear()
        self._state_pub = None
        if self._session is not None:
            self._session.close()
            self._session = None

    def watch_links(self, link_ids: Sequence[str]) -> None:
        """Subscribe to these links' protocols and ``get`` their current version (late joiner)."""
        for link_id in link_ids:
            if link_id in self._watched or self._session is None:
                continue
            self._watched.add(link_id)
            key = self.key("link", link_id, "protocol")
            self._entities.append(self._session.declare_subscriber(key, self._on_protocol))
            self._session.get(key, self._on_reply_protocol, timeout=5.0)

    # ------------------------------------------------------------------ callbacks (zenoh threads)

    def _seen(self) -> None:
        self._inbox.last_sample_s = self.clock()

    def _on_protocol(self, sample: Any) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        try:
            doc: object = json.loads(data)
        except (UnicodeDecodeError, ValueError) as exc:
            doc = f"not JSON: {exc}"  # the cache rejects non-objects with a logged reason
        with self._inbox.lock:
            self._inbox.protocols.append(ProtocolOffer(self.clock(), key, doc))
            self._seen()

    def _on_reply_protocol(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_protocol(reply.ok)

    def _on_route(self, sample: Any) -> None:
        route = parse_route(sample.payload.to_bytes(), self.network, self.vehicle)
        with self._inbox.lock:
            if isinstance(route, str):
                log.warning("route for %s rejected: %s", self.vehicle, route)
                self._inbox.rejected += 1
            else:
                self._inbox.route = route
            self._seen()

    def _on_reply_route(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_route(reply.ok)

    def _on_state(self, sample: Any) -> None:
        try:
            state = decode(sample.payload.to_bytes())
        except ProtocolRejected as exc:
            with self._inbox.lock:
                self._inbox.rejected += 1
            log.debug("state on %s rejected: %s", sample.key_expr, exc)
            return
        if state.vehicle == self.vehicle or state.network != self.network:
            return
        obs = NeighbourObservation(
            "zenoh",
            state.vehicle,
            self.clock(),
            lat_deg=state.lat_deg,
            lon_deg=state.lon_deg,
            alt_m=state.alt_m,
            vel_ned_mps=state.vel_ned_mps,
        )
        with self._inbox.lock:
            self._inbox.neighbours.append(obs)
            self._seen()

    def request_admission(self, request: AdmissionRequest) -> None:
        """``get`` on ``admission/<link>`` with the entry state; the reply is a
        ``skylane.admission/1`` decision (the ground's format)."""
        if self._session is None:
            return
        body = {
            "vehicle": self.vehicle,
            "q_m": [list(request.q_m)],
            "p_mps": [list(request.p_mps)],
        }
        link_id = request.link_id

        def on_reply(reply: Any) -> None:
            sample = reply.ok
            if sample is None:
                log.warning("admission to %s: error reply", link_id)
                return
            try:
                doc = json.loads(sample.payload.to_bytes())
                granted = doc["granted"] is True and self.vehicle in doc.get("vehicles", [])
                slot = float(doc.get("slot_unix_s") or 0.0)
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                log.warning("admission to %s: bad reply: %s", link_id, exc)
                return
            if granted:
                with self._inbox.lock:
                    self._inbox.grants[link_id] = slot
                log.info("admission to %s granted from %.1f", link_id, slot)
            else:
                log.info("admission to %s not granted: %s", link_id, doc.get("reason", ""))

        self._session.get(
            self.key("admission", link_id), on_reply, payload=json.dumps(body), timeout=5.0
        )

    # ------------------------------------------------------------------ runner side

    def granted(self, now_unix_s: float) -> frozenset[str]:
        """Links whose granted slot has begun."""
        with self._inbox.lock:
            return frozenset(k for k, slot in self._inbox.grants.items() if slot <= now_unix_s)

    def drain(
        self,
    ) -> tuple[
        list[ProtocolOffer], list[NeighbourObservation], tuple[str, ...] | None, float | None
    ]:
        """(protocol offers, neighbour sightings, latest route or None, last sample time)."""
        inbox = self._inbox
        with inbox.lock:
            protocols, neighbours = inbox.protocols, inbox.neighbours
            inbox.protocols, inbox.neighbours = [], []
            route, inbox.route = inbox.route, None
            seen = inbox.last_sample_s
        if self._session is not None and list(self._session.info.peers_zid()):
            seen = self.clock()  # connected to a peer: the source is alive even if quiet
        return protocols, neighbours, route, seen

    def connected(self) -> bool:
        """Whether the session has at least one peer or router right now."""
        info = self._session.info if self._session is not None else None
        return info is not None and bool(list(info.peers_zid()) or list(info.routers_zid()))

    def publish_state(self, state: VehicleState) -> None:
        if self._state_pub is not None:
            self._state_pub.put(state.encode())

    def publish_alert(self, alert: Alert) -> None:
        """Put an alert as a ``skylane.alert/1`` document (the ground monitor's format)."""
        if self._session is None:
            return
        body = {
            "schema": "skylane.alert/1",
            "network": self.network,
            "kind": alert.kind,
            "vehicle": self.vehicle,
            "link": alert.link,
            "t_unix_s": alert.t_s,
            "reason": alert.reason,
            "value": None,
            "limit": None,
            "other": "",
        }
        self._session.put(self.key("alert", alert.kind, self.vehicle), json.dumps(body))
