"""Zenoh at the edge: protocols, route and neighbours in; own state, alerts, liveliness out.

Keys (design.md §4), with ``<net>`` the network and ``<id>`` this vehicle::

    skylane/<net>/link/<link>/protocol      subscribed per route link, and ``get`` at start
    skylane/<net>/route/<id>                subscribed and ``get`` at start
    skylane/<net>/vehicle/*/state           neighbours in (protocols.wire.state), own state out
    skylane/<net>/alert/<kind>/<id>         alerts out (JSON)
    skylane/<net>/alive/<id>                liveliness token

The session is a peer with multicast scouting off and explicit endpoints. Zenoh calls back
on its own threads; callbacks only append to lock-protected buffers that the runner drains
once per step (latest-value semantics for the route, every protocol document kept in order).
"""

from __future__ import annotations

import heapq
import json
import logging
import threading
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from onboard.neighbours import StateOrder
from onboard.protocol_cache import offer_from_bytes
from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.errors import ProtocolRejected
from protocols.wire import topics
from protocols.wire.faults import FaultConfig, FaultCounters, FaultModel
from protocols.wire.state import VehicleState, decode
from protocols.wire.zenoh_config import zenoh_reason

log = logging.getLogger("skylane.onboard.zenoh")


class ZenohNotYetReachable(OSError):
    """A client session found nothing at its connect endpoints (the caller may retry)."""


class ZenohConfigError(OSError):
    """A ``--zenoh-config`` file that cannot be read or that Zenoh refuses (one line, exit 2)."""


def load_config_file(path: str) -> zenoh.Config:
    """A Zenoh config from a JSON5 (or JSON, YAML) file, or :class:`ZenohConfigError`."""
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"Zenoh config {path}: {zenoh_reason(str(exc))}") from None


def config_connect_endpoints(config: zenoh.Config) -> list[str]:
    """The connect endpoints a config holds for its mode (to wait for one of them)."""
    mode = json.loads(config.get_json("mode")) or "peer"
    value = json.loads(config.get_json("connect/endpoints"))
    if isinstance(value, dict):  # per-mode lists: {"peer": [...], "client": [...]}
        value = value.get(mode, [])
    return [str(v) for v in value] if isinstance(value, list) else []


def make_config(
    connect: Sequence[str] = (), listen: Sequence[str] = (), config_file: str | None = None
) -> zenoh.Config:
    """A session configuration with multicast scouting off and explicit endpoints.

    Without a file the mode is ``client`` when the vehicle only connects (the usual case: to
    the ground), so that the ground routes the other vehicles' states to it (a peer that
    connects to a peer gets that peer's own publications only, not what its other peers
    publish: tests/onboard/test_onboard_zenoh_io.py shows both), and ``peer`` when it listens.

    With ``config_file`` (``--zenoh-config``: TLS, a client of the ground, see
    docs/zenoh-security.md) the file is the base: its mode and endpoints stand unless
    ``connect`` / ``listen`` are given, which replace the file's lists; multicast scouting
    is turned off whatever the file says.
    """
    if config_file is None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"' if connect and not listen else '"peer"')
    else:
        conf = load_config_file(config_file)
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, endpoints in (("connect/endpoints", connect), ("listen/endpoints", listen)):
        if endpoints or config_file is None:
            try:
                conf.insert_json5(key, json.dumps(list(endpoints)))
            except zenoh.ZError as exc:
                raise ZenohConfigError(
                    f"bad Zenoh endpoint in {list(endpoints)}: {zenoh_reason(str(exc))}"
                ) from None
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
        faults: FaultConfig | None = None,
        config_file: str | None = None,
    ) -> None:
        self.network = network
        self.vehicle = vehicle
        self.clock = clock
        # fault injection on the received vehicle states (the demo's --loss ...): payloads
        # wait in a due-time heap until drain() finds them due; one seeded stream per vehicle
        self._faults: FaultModel[bytes] | None = None
        if faults is not None and faults.active:
            self._faults = FaultModel(faults, (zlib.crc32(vehicle.encode()),))
        self._held: list[tuple[float, int, bytes]] = []  # (due, arrival order, payload)
        self._held_n = 0
        self._order = StateOrder()  # duplicates and overtaken states dropped, by sender
        self._own_state_key = topics.state_key(network, vehicle)
        self._config = make_config(connect, listen, config_file)
        self._inbox = _Inbox()
        self._session: Any = None
        self._entities: list[Any] = []
        self._watched: set[str] = set()
        self._state_pub: Any = None

    def __enter__(self) -> ZenohIO:
        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as exc:
            reason = zenoh_reason(str(exc))
            if reason.startswith("Unable to connect"):  # a client with no router or peer up yet
                raise ZenohNotYetReachable(f"cannot open the Zenoh session: {reason}") from None
            raise OSError(f"cannot open the Zenoh session: {reason}") from None
        s, net = self._session, self.network
        self._entities.append(s.liveliness().declare_token(topics.alive_key(net, self.vehicle)))
        self._entities.append(
            s.declare_subscriber(topics.route_key(net, self.vehicle), self._on_route)
        )
        self._entities.append(s.declare_subscriber(topics.states_selector(net), self._on_state))
        self._state_pub = s.declare_publisher(self._own_state_key)
        self._entities.append(self._state_pub)
        s.get(topics.route_key(net, self.vehicle), self._on_reply_route, timeout=5.0)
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
            key = topics.protocol_key(self.network, link_id)
            self._entities.append(self._session.declare_subscriber(key, self._on_protocol))
            self._session.get(key, self._on_reply_protocol, timeout=5.0)

    # ------------------------------------------------------------------ callbacks (zenoh threads)

    def _seen(self) -> None:
        self._inbox.last_sample_s = self.clock()

    def _on_protocol(self, sample: Any) -> None:
        key = str(sample.key_expr)
        item = offer_from_bytes(self.clock(), key, sample.payload.to_bytes())
        with self._inbox.lock:
            self._inbox.protocols.append(item)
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
        if str(sample.key_expr) == self._own_state_key:  # own state echoed: not a neighbour
            return
        payload = sample.payload.to_bytes()
        if self._faults is not None:
            with self._inbox.lock:
                self._hold(self._faults.admit(self.clock(), payload))
            return
        self._state(payload, self.clock())

    def _hold(self, deliveries: list[tuple[float, bytes]]) -> None:
        for at, payload in deliveries:  # the caller holds the inbox lock
            self._held_n += 1
            heapq.heappush(self._held, (at, self._held_n, payload))

    def _state(self, payload: bytes, rx_s: float) -> None:
        """A vehicle state that arrived at ``rx_s``: a neighbour sighting, unless it is this
        vehicle's own, another network's, or not newer than its sender's last one."""
        try:
            state = decode(payload)
        except ProtocolRejected as exc:
            with self._inbox.lock:
                self._inbox.rejected += 1
            log.debug("state rejected: %s", exc)
            return
        if state.vehicle == self.vehicle or state.network != self.network:
            return
        with self._inbox.lock:
            t_s = self._order.accept(state.vehicle, state.t_unix_s, state.seq, rx_s)
            if t_s is None:
                return
            obs = NeighbourObservation(
                "zenoh",
                state.vehicle,
                t_s,
                lat_deg=state.lat_deg,
                lon_deg=state.lon_deg,
                alt_m=state.alt_m,
                vel_ned_mps=state.vel_ned_mps,
            )
            self._inbox.neighbours.append(obs)
            self._seen()

    def fault_counters(self) -> FaultCounters | None:
        """What the fault injection did to received states (None without it)."""
        return None if self._faults is None else self._faults.counters

    @property
    def stale_states(self) -> int:
        """States dropped as duplicates or overtaken (received out of order)."""
        return self._order.stale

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
            topics.admission_key(self.network, link_id),
            on_reply,
            payload=json.dumps(body),
            timeout=5.0,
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
        if self._faults is not None:  # delayed states now due arrive now (at their due time)
            now = self.clock()
            due: list[tuple[float, int, bytes]] = []
            with inbox.lock:
                self._hold(self._faults.release(now))
                while self._held and self._held[0][0] <= now:
                    due.append(heapq.heappop(self._held))
            for at, _, payload in due:
                self._state(payload, at)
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
        self._session.put(
            topics.alert_key(self.network, alert.kind, self.vehicle), json.dumps(body)
        )
