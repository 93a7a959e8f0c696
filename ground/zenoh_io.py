"""Zenoh at the edge of the ground station: sessions, queryables, subscriptions, puts.

Keys (design.md section 4, plus the operator's channel under ``ground/``):

* ``skylane/<net>/link/<id>/protocol`` - put at start and on every new version; a queryable
  on ``link/*/protocol`` answers late joiners with every matching current protocol.
* ``skylane/<net>/route/<vehicle>`` - ``skylane.route/1`` objects, put and queryable.
* ``skylane/<net>/vehicle/*/state`` - subscribed (``skylane.state/1``, docs/wire.md).
* ``skylane/<net>/admission/<link>`` - queryable; the query payload is the JSON request of
  :func:`ground.admission.parse_request`, the reply ``{"granted", "slot_unix_s", "reason",
  ...}``.
* ``skylane/<net>/alert/<kind>/<vehicle>`` - put, ``skylane.alert/1``.
* ``skylane/<net>/ground/swap/<link>`` - queryable; payload a link document, reply
  ``{"ok": true, "version": n}`` or ``{"ok": false, "problems": [...]}``.
* ``skylane/<net>/ground/route/<vehicle>`` - queryable; payload ``{"links": [...]}``.
* ``skylane/<net>/link/<id>/certificate`` - with ``--certificate``: put after each protocol
  and queryable, the ``skylane.certificate-ref/1`` of :mod:`ground.certificates`.

A ground shard (:mod:`ground.shard`) declares the protocol, certificate, admission and swap
queryables of each link it owns (``link/<L>/protocol``...: a query for a link reaches only
its owner), holds the liveliness token ``ground/link/<L>`` of each (and ``ground/alive``, for
one release), answers route queries and commands for the routes whose first link it owns,
subscribes to the state tiles of :attr:`~ground.shard.Shard.tiles`
(``state/<tile>/*/*``) and, for one release, to the legacy ``vehicle/*/state``, and puts its
load on ``ground/stats/<shard>`` every second (:mod:`ground.stats`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from protocols.errors import ProtocolRejected
from protocols.wire import topics
from protocols.wire.cells import tile_chunk
from protocols.wire.endpoints import EndpointError
from protocols.wire.state import decode
from protocols.wire.zenoh_config import ZenohSettings, build_config, zenoh_reason

from .broadcaster import Publication
from .certificates import Certificates
from .shard import RateGate, Shard, ShardError, shard_of
from .station import GroundStation
from .stats import TickTimes, stats_bytes, stats_document, stats_line

log = logging.getLogger(__name__)
#: an operator command: (name in the key, payload) -> (reply, publications to put)
Handler = Callable[[str, bytes], tuple[bytes, list[Publication]]]


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh peer session (a context manager: ``with open_session(...) as s``).

    Raises
    ------
    EndpointError
        An endpoint is malformed or cannot be used (one line naming it).
    ZenohConfigError
        ``settings.config_file`` cannot be read or Zenoh refuses it.
    """
    config = build_config(settings, zenoh, default_mode="peer")
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        eps = ", ".join([*settings.listen, *settings.connect])
        where = f" with config {settings.config_file}" if settings.config_file is not None else ""
        where += f" on {eps}" if eps else ("" if where else " on the default endpoints")
        raise EndpointError(f"cannot open Zenoh{where}: {zenoh_reason(str(exc))}") from None


def served_links(session: zenoh.Session, net: str, window_s: float = 0.0) -> set[str]:
    """The links some ground shard of ``net`` serves now: the ``ground/link/<L>`` liveliness
    tokens held on the network (this session's own included).

    A session just opened learns its router's or peers' tokens a moment later (measured by
    benchmarks/zenoh_liveliness_io.py: up to ~25 ms on loopback; a ``get`` before that
    answers nothing), so with ``window_s`` > 0 and someone connected it asks again every
    50 ms for ``window_s`` and takes every token seen.
    """
    held: set[str] = set()
    selector = topics.ground_links_selector(net)
    connected = bool(list(session.info.routers_zid()) or list(session.info.peers_zid()))
    deadline = time.monotonic() + (window_s if connected else 0.0)
    while True:
        for reply in session.liveliness().get(selector, timeout=1.0):
            if reply.ok is not None:
                held.add(topics.last_segment(str(reply.ok.key_expr), -1))
        if time.monotonic() >= deadline:
            return held
        time.sleep(0.05)


def claim_links(
    session: zenoh.Session, net: str, links: Sequence[str], window_s: float = 0.5
) -> set[str]:
    """Check that none of ``links`` is served yet; the links served by other shards.

    Raises
    ------
    ShardError
        Some of ``links`` are held by a running shard (named, one line).
    """
    held = served_links(session, net, window_s)
    taken = [lid for lid in links if lid in held]
    if taken:
        raise ShardError(
            f"ground: link(s) {', '.join(taken)} of {net!r} already served by another ground "
            "shard (its ground/link/<link> token is held); stop it or serve other --links"
        )
    return held


class GroundNode:
    """Wires a :class:`GroundStation` to a Zenoh session (a context manager).

    Entering it checks that no other shard serves its links (:func:`claim_links`), declares
    every queryable, subscriber and liveliness token and puts the current protocols and
    routes; leaving undeclares them (the session stays the caller's).

    Parameters
    ----------
    station : GroundStation
    session : zenoh.Session
    certificates : Certificates, optional
    period_s : float
        The monitor's tick period (:meth:`run`; the stats' ``monitor_load`` is per it).
    monitor_rate_hz : float
        At most this many states per vehicle per second into the monitor (0: every state;
        :class:`ground.shard.RateGate`).
    legacy_states : bool
        Also subscribe to the legacy ``vehicle/*/state`` key (one release; a state heard on
        both keys is ingested once).
    claim_window_s : float
        How long the start-up check listens for the network's ground/link tokens
        (:func:`served_links`; only when the session is connected to someone).
    """

    def __init__(
        self,
        station: GroundStation,
        session: zenoh.Session,
        certificates: Certificates | None = None,
        *,
        period_s: float = 0.1,
        monitor_rate_hz: float = 0.0,
        legacy_states: bool = True,
        claim_window_s: float = 0.5,
    ) -> None:
        self.station = station
        self.session = session
        self.certificates = certificates
        self.shard: Shard = station.shard or shard_of(station.broadcaster.network)
        self.period_s = period_s
        self.gate = RateGate(monitor_rate_hz)
        self.legacy_states = legacy_states
        self.claim_window_s = claim_window_s
        self.ticks = TickTimes(period_s)
        self.alerts_published = 0
        self.unheard_states = 0  # legacy-key states outside the shard's tiles
        self.stats_every_s = 1.0
        self.log_every_s = 10.0
        self._next_stats = self._next_log = 0.0
        self.last_stats: dict[str, Any] | None = None
        self._entities: list[Any] = []

    def __enter__(self) -> GroundNode:
        net = self.station.name
        s = self.session
        shard = self.shard
        others = claim_links(s, net, shard.links, self.claim_window_s)
        ents: list[Any] = []
        self._entities = ents
        try:
            # routes first: Zenoh carries one session's declarations in order, so a late
            # joiner that is answered its protocols can already get its route (declared
            # after them, a get in between found no route queryable and ended at once)
            ents += [
                s.declare_queryable(topics.routes_selector(net), self._on_route_query),
                s.declare_queryable(topics.route_commands_selector(net), self._on_route_command),
            ]
            for lid in shard.links:
                bound = (lid,)
                ents += [
                    s.declare_queryable(topics.protocol_key(net, lid),
                                        lambda q, b=bound: self._on_protocol_query(q, b)),
                    s.declare_queryable(topics.admission_key(net, lid),
                                        lambda q, b=bound: self._on_admission(q, b)),
                    s.declare_queryable(topics.swap_key(net, lid), self._on_swap),
                ]  # fmt: skip
                if self.certificates is not None:
                    ents.append(s.declare_queryable(
                        topics.certificate_key(net, lid),
                        lambda q, b=bound: self._on_certificate_query(q, b)))  # fmt: skip
            tiles = [topics.tile_states_selector(net, tile_chunk(t)) for t in sorted(shard.tiles)]
            ents += [s.declare_subscriber(key, self._on_state) for key in tiles]
            if self.legacy_states:
                legacy = topics.states_selector(net)
                ents.append(s.declare_subscriber(legacy, self._on_legacy_state))
            # executors see a link's owner go (kill -9 included: the session's link drops)
            # and come back, and then ask for its protocols and routes again
            ents += [s.liveliness().declare_token(topics.ground_link_key(net, lid))
                     for lid in shard.links]  # fmt: skip
            ents.append(s.liveliness().declare_token(topics.GROUND_ALIVE.key(net)))  # one release
            ents.append(s.liveliness().declare_subscriber(
                topics.ground_links_selector(net), self._on_ownership))  # fmt: skip
        except BaseException:
            self.__exit__()
            raise
        self.publish(self.station.protocol_publications())
        self.publish(self.station.route_publications())
        unserved = [lid for lid in self.station.broadcaster.links
                    if lid not in others and not shard.owns(lid)]  # fmt: skip
        log.warning(
            "ground shard %s serves %s (%d state tile(s), margin %.0f m); not yet served by "
            "any shard: %s", shard.name, ", ".join(shard.links), len(shard.tiles),
            shard.margin_m, ", ".join(unserved) or "none",
        )  # fmt: skip
        return self

    def __exit__(self, *_exc: object) -> None:
        for entity in reversed(self._entities):
            with contextlib.suppress(zenoh.ZError):  # the session may be closed first
                entity.undeclare()
        self._entities = []

    def publish(self, publications: Sequence[Publication]) -> None:
        if self.certificates is not None:  # each protocol's certificate reference after it
            publications = [*publications, *self.certificates.follow(publications)]
        for key, payload in publications:
            self.session.put(key, payload, encoding="application/json")

    def step(self) -> None:
        """One monitor tick: compute and put the alerts; the stats when they are due."""
        t0 = time.perf_counter()
        alerts = self.station.tick()
        took = time.perf_counter() - t0
        self.publish(alerts)
        self.alerts_published += len(alerts)
        now = time.monotonic()
        self.ticks.add(now, took)
        if now >= self._next_stats:
            self._next_stats = now + self.stats_every_s
            doc = self.stats()
            self.session.put(topics.ground_stats_key(self.station.name, self.shard.name),
                             stats_bytes(doc), encoding="application/json")  # fmt: skip
            if now >= self._next_log:
                self._next_log = now + self.log_every_s
                log.warning("%s", stats_line(doc))

    def stats(self) -> dict[str, Any]:
        """The ``skylane.ground-stats/1`` object now (:mod:`ground.stats`)."""
        st = self.station
        counts = {
            "states_received": st.received_states,
            "states_rejected": st.dropped_states,
            "states_duplicate": st.duplicate_states,
            "states_downsampled": self.gate.dropped,
            "states_unheard": self.unheard_states,
            "vehicles": st.vehicles_in_view(),
            "alerts": self.alerts_published,
        }
        doc = stats_document(self.shard.name, self.shard.links, time.time(), counts, self.ticks)
        self.last_stats = doc
        return doc

    def run(
        self,
        stop: threading.Event,
        period_s: float | None = None,
        on_tick: Callable[[], None] | None = None,
    ) -> None:
        """Tick every ``period_s`` (default the node's) until ``stop`` is set."""
        if period_s is not None:
            self.period_s = self.ticks.period_s = period_s
        while not stop.wait(self.period_s):
            self.step()
            if on_tick is not None:
                on_tick()

    # -- callbacks (Zenoh threads) --------------------------------------------------------

    @staticmethod
    def _reply_matching(
        query: zenoh.Query, publications: Sequence[Publication], links: tuple[str, ...] = ()
    ) -> None:
        for key, payload in publications:
            if links and topics.last_segment(key, -2) not in links:
                continue  # another link's queryable answers for it
            if zenoh.KeyExpr(key).intersects(query.key_expr):
                query.reply(key, payload, encoding="application/json")

    def _guard(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception:  # a callback must never take the ground down
            log.exception("error while handling %s", what)

    def _on_protocol_query(self, query: zenoh.Query, links: tuple[str, ...]) -> None:
        self._guard(
            "a protocol query",
            lambda: self._reply_matching(query, self.station.protocol_publications(), links),
        )

    def _on_certificate_query(self, query: zenoh.Query, links: tuple[str, ...]) -> None:
        certificates = self.certificates
        if certificates is not None:
            self._guard(
                "a certificate query",
                lambda: self._reply_matching(query, certificates.current(), links),
            )

    def _on_route_query(self, query: zenoh.Query) -> None:
        self._guard(
            "a route query", lambda: self._reply_matching(query, self.station.route_publications())
        )

    def _answer(self, query: zenoh.Query, topic: topics.Topic, handle: Handler) -> None:
        """Reply on the query's own key of ``topic`` with what ``handle(name, payload)``
        answers, after putting the publications it returns (a swap's new version...)."""
        name = topics.last_segment(str(query.key_expr), -1)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply, pubs = handle(name, payload)
        self.publish(pubs)
        query.reply(topic.key(self.station.name, name), reply, encoding="application/json")

    def _on_admission(self, query: zenoh.Query, link: tuple[str, ...]) -> None:
        def handle(link_id: str, payload: bytes) -> tuple[bytes, list[Publication]]:
            return self.station.on_admission(link_id, payload), []

        def answer() -> None:
            if any(c in topics.last_segment(str(query.key_expr), -1) for c in "*$"):
                if link[0] == self.shard.links[0]:  # one refusal per shard, not per link
                    query.reply_err(b'{"granted":false,"reason":"ask for one link"}')
            else:
                self._answer(query, topics.ADMISSION, handle)

        self._guard("an admission request", answer)

    def _on_swap(self, query: zenoh.Query) -> None:
        self._guard("a swap", lambda: self._answer(query, topics.SWAP, self.station.on_swap))

    def _on_route_command(self, query: zenoh.Query) -> None:
        def answer() -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if self._routes_elsewhere(payload):
                return  # the owner of the route's first link answers it
            self._answer(query, topics.ROUTE_COMMAND, self.station.on_route)

        self._guard("a route command", answer)

    def _routes_elsewhere(self, payload: bytes) -> bool:
        """A route command whose first link another shard serves (a malformed one, or one
        whose first link is not in the network, is refused alike by every shard)."""
        try:
            first = json.loads(payload)["links"][0]
        except (ValueError, KeyError, IndexError, TypeError):
            return False
        known = first in self.station.broadcaster.links if isinstance(first, str) else False
        return known and not self.shard.owns(first)

    def _on_state(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)  # skylane/<net>/state/<tile>/<cell>/<vehicle>
        if self.gate.admit(topics.last_segment(key, -1), time.monotonic()):
            self._guard("a state", lambda: self.station.on_state(sample.payload.to_bytes()))

    def _on_legacy_state(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)  # skylane/<net>/vehicle/<vehicle>/state
        if self.gate.admit(topics.last_segment(key, -2), time.monotonic()):
            self._guard("a state", lambda: self._legacy_state(sample.payload.to_bytes()))

    def _legacy_state(self, payload: bytes) -> None:
        """A shard of some links takes a legacy-key state only inside its tiles, as if it
        had come on a tile key (the ground of every link takes every state)."""
        if not self.shard.every_link:
            try:
                state = decode(payload)
            except ProtocolRejected:
                state = None  # the station counts it
            if state is not None and self.shard.unheard(state.lat_deg, state.lon_deg):
                self.unheard_states += 1
                return
        self.station.on_state(payload)

    def _on_ownership(self, sample: zenoh.Sample) -> None:
        lid = topics.last_segment(str(sample.key_expr), -1)
        if self.shard.owns(lid):
            return
        if sample.kind == zenoh.SampleKind.PUT:
            log.warning("link %s is now served by another ground shard", lid)
        else:
            log.warning("link %s is no longer served by any ground shard", lid)


def query_json(
    session: zenoh.Session, key: str, payload: bytes | None = None, timeout_s: float = 2.0
) -> list[tuple[str, Any]]:
    """``get`` on ``key`` and decode every ok reply as JSON: [(key, document)]."""
    out: list[tuple[str, Any]] = []
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if payload is not None:
        kwargs["payload"] = payload
    for reply in session.get(key, **kwargs):
        if reply.ok is None:
            continue
        try:
            out.append((str(reply.ok.key_expr), json.loads(reply.ok.payload.to_bytes())))
        except ValueError:
            continue
    return out


def send_swap(
    session: zenoh.Session, net: str, link_id: str, document: bytes, timeout_s: float = 5.0
) -> dict[str, Any] | None:
    """Ask the running ground to swap ``link_id``; its reply, or None if none answered."""
    replies = query_json(session, topics.swap_key(net, link_id), document, timeout_s)
    return replies[0][1] if replies else None


def send_route(
    session: zenoh.Session, net: str, vehicle: str, links: Sequence[str], timeout_s: float = 5.0
) -> dict[str, Any] | None:
    """Ask the running ground to assign a route; its reply, or None if none answered."""
    payload = json.dumps({"links": list(links)}).encode()
    replies = query_json(session, topics.route_command_key(net, vehicle), payload, timeout_s)
    return replies[0][1] if replies else None
