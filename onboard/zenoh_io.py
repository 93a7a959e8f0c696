"""Zenoh at the edge: protocols, route and neighbours in; own state, alerts, liveliness out.

Keys (design.md §4), with ``<net>`` the network and ``<id>`` this vehicle::

    skylane/<net>/link/<link>/protocol      subscribed per route link, and ``get`` at start
    skylane/<net>/link/<link>/certificate   the same; the certificate hash is logged
    skylane/<net>/route/<id>                subscribed and ``get`` at start
    skylane/<net>/state/<tile>/<cell>/*     neighbours in (protocols.wire.state): one subscriber
                                            per cell within r* + 30 m (protocols.wire.cells)
    skylane/<net>/state/<tile>/<cell>/<id>  own state out, keyed by where it is ...
    skylane/<net>/vehicle/<id>/state        ... and on the legacy key (one release)
    skylane/<net>/alert/<kind>/<id>         alerts out (JSON)
    skylane/<net>/alive/<id>                liveliness token
    skylane/<net>/ground/link/*             the ground shards' tokens (onboard.ground_watch)
    skylane/<net>/ground/alive              an older ground's single token

The neighbourhood follows the vehicle at each own-state publication (:meth:`ZenohIO.follow`;
docs/wire.md says why that covers junctions, entrances and the free airspace).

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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from onboard.ground_watch import GroundWatch, parse_route
from onboard.neighbours import StateOrder
from onboard.ports import ZenohInbox
from onboard.protocol_cache import offer_from_bytes
from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.document.link import Link
from protocols.errors import ProtocolRejected, UserError
from protocols.wire import cells, topics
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


@dataclass
class _Inbox:
    lock: threading.Lock = field(default_factory=threading.Lock)
    protocols: list[ProtocolOffer] = field(default_factory=list)
    neighbours: list[NeighbourObservation] = field(default_factory=list)
    route: tuple[str, ...] | None = None
    grants: dict[str, float] = field(default_factory=dict)  # link -> slot start, Unix s
    last_sample_s: float | None = None
    rejected: int = 0
    ground: GroundWatch = field(default_factory=GroundWatch)  # the route's shards' tokens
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
        self._state_pub: Any = None  # the legacy key's publisher
        self._cell_pub: tuple[str, Any] | None = None  # (key, publisher) of the current cell
        self._cell_subs: dict[cells.Cell, Any] = {}  # the neighbourhood's subscribers
        #: R: the cells within it of the vehicle are subscribed, m (:meth:`hold_protocols`)
        self.neighbourhood_radius_m = cells.neighbourhood_radius_m(())
        self._refused_at: str = ""  # why the neighbourhood was last not followed (logged once)
        #: cell subscribers declared and undeclared so far (benchmarks/neighbourhood.py)
        self.declared = self.undeclared = 0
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
        self._state_pub = s.declare_publisher(self._own_state_key)
        self._entities.append(self._state_pub)
        for key, callback in ((topics.ground_links_selector(net), self._on_ground_link),
                              (topics.GROUND_ALIVE.key(net), self._on_ground)):  # fmt: skip
            self._entities.append(s.liveliness().declare_subscriber(key, callback, history=True))
        s.get(topics.route_key(net, self.vehicle), self._on_reply_route, timeout=5.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        cell_pub = [self._cell_pub[1]] if self._cell_pub is not None else []
        for entity in [*reversed(self._entities), *self._cell_subs.values(), *cell_pub]:
            try:
                entity.undeclare()
            except Exception as exc:  # closing must not fail on a half-closed session
                log.debug("undeclare: %s", exc)
        self._entities.clear()
        self._cell_subs.clear()
        self._state_pub = self._cell_pub = None
        self._session = None
        self._stack.close()  # closes the session opened in __enter__

    def watch_links(self, link_ids: Sequence[str]) -> None:
        """Subscribe to these links' protocols and ``get`` their current version (late joiner);
        they are the route whose ground shards must be up (:meth:`ground_seen`)."""
        with self._inbox.lock:
            self._ground_event(self._inbox.ground.follow(tuple(link_ids), self.clock()))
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
        """An older ground's single token appeared (PUT) or went (DELETE: stopped or died)."""
        up = sample.kind == zenoh.SampleKind.PUT
        with self._inbox.lock:
            self._ground_event(self._inbox.ground.ground_alive(up, self.clock()))

    def _on_ground_link(self, sample: Any) -> None:
        """A ground shard's token for one link appeared or went."""
        link_id = topics.last_segment(str(sample.key_expr), -1)
        up = sample.kind == zenoh.SampleKind.PUT
        with self._inbox.lock:
            self._ground_event(self._inbox.ground.link(link_id, up, self.clock()))

    def _ground_event(self, change: tuple[bool | None, bool | None]) -> None:
        """Log a change of the ground's state for this vehicle; ask again when it came back
        (the caller holds the inbox lock)."""
        was, up = change
        self._inbox.resync |= was is False and up is True
        if up is not None and up != was:
            missing = self._inbox.ground.missing()
            why = f" (no shard holds {', '.join(missing)})" if missing else " (token dropped)"
            log.log(logging.INFO if was is None else logging.WARNING, "%s: ground %s",
                    self.vehicle, "up" if up else "gone" + why)  # fmt: skip

    def ground_seen(self) -> tuple[tuple[str, float], ...]:
        """``(("ground", t),)``: now while the ground is up for this vehicle (every link of
        its route held by a shard; an older ground: its ``ground/alive`` token), else when it
        was last up; ``()`` if it was never up (no ground yet)."""
        with self._inbox.lock:
            seen = self._inbox.ground.seen_s(self.clock())
        return () if seen is None else (("ground", seen),)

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
        key = str(sample.key_expr)
        if key == self._own_state_key or key.endswith("/" + self.vehicle):  # own echo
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

    def hold_protocols(self, links: Iterable[Link]) -> None:
        """The protocols the executor holds: their largest r* sizes the neighbourhood
        (``protocols.wire.cells.neighbourhood_radius_m``). The runner calls it at each
        own-state publication."""
        self.neighbourhood_radius_m = cells.neighbourhood_radius_m(lk.r_star_m for lk in links)

    @property
    def subscribed_cells(self) -> frozenset[cells.Cell]:
        """The cells whose states this vehicle receives now."""
        return frozenset(self._cell_subs)

    def publish_state(self, state: VehicleState) -> None:
        """Put own state on its cell key and on the legacy key, then follow the neighbourhood
        to where it is (declare the cells now within R, undeclare those beyond R + 20 m)."""
        if self._state_pub is None or self._session is None:
            return
        payload = state.encode()
        key = cells.state_key_at(self.network, self.vehicle, state.lat_deg, state.lon_deg)
        if self._cell_pub is None or self._cell_pub[0] != key:
            if self._cell_pub is not None:
                self._cell_pub[1].undeclare()
            self._cell_pub = (key, self._session.declare_publisher(key))
        self._cell_pub[1].put(payload)
        self._state_pub.put(payload)
        self.follow(state.lat_deg, state.lon_deg)

    def follow(self, lat_deg: float, lon_deg: float) -> None:
        """Declare the cells within R of (lat, lon) not yet subscribed, undeclare those beyond
        R + 20 m (``protocols.wire.cells.resubscribe``)."""
        try:
            held, radius_m = frozenset(self._cell_subs), self.neighbourhood_radius_m
            add, drop = cells.resubscribe(held, lat_deg, lon_deg, radius_m)
        except ValueError as exc:  # near a pole: keep what is subscribed, say so once
            if str(exc) != self._refused_at:
                log.warning("%s: neighbourhood not followed: %s", self.vehicle, exc)
            self._refused_at = str(exc)
            return
        for cell in drop:
            self._cell_subs.pop(cell).undeclare()
        for cell in add:  # called on Zenoh's thread: a Python callback would get a thread each
            direct = zenoh.handlers.Callback(self._on_state, indirect=False)
            selector = cells.cell_selector(self.network, cell)
            self._cell_subs[cell] = self._session.declare_subscriber(selector, direct)
        self.declared += len(add)
        self.undeclared += len(drop)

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
