"""Zenoh at the edge: protocols, route and neighbours in; own state, alerts, liveliness out.

Keys (design.md §4), with ``<net>`` the network and ``<id>`` this vehicle::

    skylane/<net>/link/<link>/protocol      subscribed per route link, and ``get`` at start
    skylane/<net>/link/<link>/certificate   the same; the certificate hash is logged
    skylane/<net>/route/<id>                subscribed and ``get`` at start
    skylane/<net>/vehicle/*/state           neighbours in (protocols.wire.state), own state out
    skylane/<net>/alert/<kind>/<id>         alerts out (JSON)
    skylane/<net>/alive/<id>                liveliness token

The session (:func:`session_config`) is a client of the ground when the vehicle only
connects, a peer when it listens, with multicast scouting off and explicit endpoints; it is
opened as a context manager and closed with the :class:`ZenohIO`. Zenoh calls back
on its own threads; callbacks only append to lock-protected buffers that the runner drains
once per step (latest-value semantics for the route, every protocol document kept in order).
"""

from __future__ import annotations

import contextlib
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
from onboard.ports import ZenohInbox
from onboard.protocol_cache import offer_from_bytes
from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.errors import ProtocolRejected, UserError
from protocols.wire import topics
from protocols.wire.certificate import parse_certificate_ref
from protocols.wire.faults import FaultConfig, FaultCounters, FaultModel
from protocols.wire.state import VehicleState, decode
from protocols.wire.zenoh_config import (
    ZenohSettings,
    build_config,
    config_endpoints,
    executor_mode,
    zenoh_reason,
)

log = logging.getLogger("skylane.onboard.zenoh")


class ZenohSessionError(UserError, OSError):
    """The Zenoh session cannot be opened (one line naming Zenoh's reason, exit 2)."""


class ZenohNotYetReachable(ZenohSessionError):
    """A client session found nothing at its connect endpoints (the caller may retry)."""


def session_config(settings: ZenohSettings) -> zenoh.Config:
    """An executor's session configuration (:func:`protocols.wire.zenoh_config.build_config`).

    Without a file the mode is ``client`` when the vehicle only connects (the usual case: to
    the ground), so that the ground routes the other vehicles' states to it (a peer that
    connects to a peer gets that peer's own publications only, not what its other peers
    publish: tests/onboard/test_onboard_zenoh_io.py shows both), and ``peer`` when it listens
    (:func:`~protocols.wire.zenoh_config.executor_mode`); its endpoints are exactly the given
    ones (a peer does not listen on Zenoh's default ``tcp/[::]:0``). With a file
    (``--zenoh-config``: TLS, a client of the ground, docs/zenoh-security.md) the file's mode
    and endpoints stand unless endpoints are given. Multicast scouting is off either way.

    Raises
    ------
    ZenohConfigError
        The file cannot be read or Zenoh refuses it.
    EndpointError
        Zenoh refuses an endpoint.
    """
    config: zenoh.Config = build_config(settings, zenoh, default_mode=executor_mode(settings))
    if settings.config_file is None:
        for key, given in (("connect/endpoints", settings.connect),
                           ("listen/endpoints", settings.listen)):  # fmt: skip
            if not given:
                config.insert_json5(key, "[]")
    return config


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
    ground_up: bool | None = None  # the ground's liveliness token; None: never seen
    ground_seen_s: float | None = None  # when it was last known to be up
    resync: bool = False  # the ground came back: ask for protocols and route again


class ZenohIO:
    """One vehicle's Zenoh session (a context manager)."""

    def __init__(
        self,
        network: str,
        vehicle: str,
        *,
        clock: Callable[[], float],
        settings: ZenohSettings | None = None,
        faults: FaultConfig | None = None,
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
        self._config = session_config(settings or ZenohSettings())
        self._inbox = _Inbox()
        self._stack = contextlib.ExitStack()
        self._session: Any = None
        self._entities: list[Any] = []
        self._watched: set[str] = set()
        self._state_pub: Any = None
        #: link id -> the last skylane.certificate-ref/1 the ground published for it
        self.certificates: dict[str, dict[str, Any]] = {}

    @property
    def connect_endpoints(self) -> list[str]:
        """Where the session connects (the given endpoints, or the config file's)."""
        return config_endpoints(self._config.get_json)[1]

    def __enter__(self) -> ZenohIO:
        try:
            self._session = self._stack.enter_context(zenoh.open(self._config))
        except zenoh.ZError as exc:
            reason = zenoh_reason(str(exc))
            if reason.startswith("Unable to connect"):  # a client with no router or peer up yet
                raise ZenohNotYetReachable(f"cannot open the Zenoh session: {reason}") from None
            raise ZenohSessionError(f"cannot open the Zenoh session: {reason}") from None
        s, net = self._session, self.network
        self._entities.append(s.liveliness().declare_token(topics.alive_key(net, self.vehicle)))
        self._entities.append(
            s.declare_subscriber(topics.route_key(net, self.vehicle), self._on_route)
        )
        self._entities.append(s.declare_subscriber(topics.states_selector(net), self._on_state))
        self._state_pub = s.declare_publisher(self._own_state_key)
        self._entities.append(self._state_pub)
        self._entities.append(
            s.liveliness().declare_subscriber(
                topics.GROUND_ALIVE.key(net), self._on_ground, history=True
            )
        )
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
        self._session = None
        self._stack.close()  # closes the session opened in __enter__

    def watch_links(self, link_ids: Sequence[str]) -> None:
        """Subscribe to these links' protocols and ``get`` their current version (late joiner)."""
        for link_id in link_ids:
            if link_id in self._watched or self._session is None:
                continue
            self._watched.add(link_id)
            key = topics.protocol_key(self.network, link_id)
            self._entities.append(self._session.declare_subscriber(key, self._on_protocol))
            self._session.get(key, self._on_reply_protocol, timeout=5.0)
            cert_key = topics.certificate_key(self.network, link_id)
            self._entities.append(self._session.declare_subscriber(cert_key, self._on_certificate))
            self._session.get(cert_key, self._on_reply_certificate, timeout=5.0)

    # ------------------------------------------------------------------ callbacks (zenoh threads)

    def _seen(self) -> None:
        self._inbox.last_sample_s = self.clock()

    def _on_ground(self, sample: Any) -> None:
        """The ground's token appeared (PUT) or went (DELETE: the ground stopped or died)."""
        up = sample.kind == zenoh.SampleKind.PUT
        now = self.clock()
        with self._inbox.lock:
            was = self._inbox.ground_up
            self._inbox.ground_up = up
            self._inbox.ground_seen_s = now
            if up and was is False:
                self._inbox.resync = True
        if up != was:
            level = logging.INFO if was is None else logging.WARNING
            log.log(level, "%s: ground %s", self.vehicle, "up" if up else "gone (token dropped)")

    def ground_seen(self) -> tuple[tuple[str, float], ...]:
        """``(("ground", t),)``: now while the ground is up, else when it was last up;
        ``()`` if it was never seen (a ground of an older version, or none yet)."""
        with self._inbox.lock:
            up, seen = self._inbox.ground_up, self._inbox.ground_seen_s
        if up is None or seen is None:
            return ()
        return (("ground", self.clock() if up else seen),)

    def _resync(self) -> None:
        """A late joiner again: ``get`` the watched links' protocols and the route."""
        if self._session is None:
            return
        for link_id in sorted(self._watched):
            key = topics.protocol_key(self.network, link_id)
            self._session.get(key, self._on_reply_protocol, timeout=5.0)
        self._session.get(
            topics.route_key(self.network, self.vehicle), self._on_reply_route, timeout=5.0
        )
        log.warning("%s: ground back: protocols and route asked again", self.vehicle)

    def _on_protocol(self, sample: Any) -> None:
        key = str(sample.key_expr)
        item = offer_from_bytes(self.clock(), key, sample.payload.to_bytes())
        with self._inbox.lock:
            self._inbox.protocols.append(item)
            self._seen()

    def _on_reply_protocol(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_protocol(reply.ok)

    def _on_certificate(self, sample: Any) -> None:
        """The certificate a link's protocol was analysed in: logged (docs/certificate.md)."""
        ref = parse_certificate_ref(sample.payload.to_bytes(), self.network)
        if isinstance(ref, str):
            log.warning("%s: certificate reference on %s refused: %s", self.vehicle,
                        sample.key_expr, ref)  # fmt: skip
            return
        with self._inbox.lock:
            if self.certificates.get(ref["link"]) == ref:
                return
            self.certificates[ref["link"]] = ref
        log.info(
            "%s: %s v%d (protocol sha256 %s) flown under certificate %s",
            self.vehicle, ref["link"], ref["version"], ref["protocol_sha256"],
            "none" if ref["certificate_sha256"] is None
            else f"{ref['certificate']} sha256 {ref['certificate_sha256']}",
        )  # fmt: skip

    def _on_reply_certificate(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_certificate(reply.ok)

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

    def drain(self) -> ZenohInbox:
        """Protocol offers, neighbour sightings, the latest route or None, and the last time
        the source showed it is alive."""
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
            resync, inbox.resync = inbox.resync, False
        if resync:
            self._resync()
        if self._session is not None and list(self._session.info.peers_zid()):
            seen = self.clock()  # connected to a peer: the source is alive even if quiet
        return ZenohInbox(protocols, neighbours, route, seen)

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
