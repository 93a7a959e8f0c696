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
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from protocols.wire import topics
from protocols.wire.endpoints import EndpointError
from protocols.wire.zenoh_config import ZenohSettings, build_config, zenoh_reason

from .broadcaster import Publication
from .certificates import Certificates
from .station import GroundStation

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


class GroundNode:
    """Wires a :class:`GroundStation` to a Zenoh session (a context manager).

    Entering it declares every queryable and the state subscriber and puts the current
    protocols and routes; leaving undeclares them (the session stays the caller's).
    """

    def __init__(
        self,
        station: GroundStation,
        session: zenoh.Session,
        certificates: Certificates | None = None,
    ) -> None:
        self.station = station
        self.session = session
        self.certificates = certificates
        self._entities: list[Any] = []

    def __enter__(self) -> GroundNode:
        net = self.station.name
        s = self.session
        self._entities = [
            s.declare_queryable(topics.protocols_selector(net), self._on_protocol_query),
            s.declare_queryable(topics.routes_selector(net), self._on_route_query),
            s.declare_queryable(topics.admissions_selector(net), self._on_admission),
            s.declare_queryable(topics.swaps_selector(net), self._on_swap),
            s.declare_queryable(topics.route_commands_selector(net), self._on_route_command),
            s.declare_subscriber(topics.states_selector(net), self._on_state),
            # executors see the ground go (kill -9 included: the session's link drops) and
            # come back, and then ask for protocols and routes again
            s.liveliness().declare_token(topics.GROUND_ALIVE.key(net)),
        ]
        if self.certificates is not None:
            self._entities.append(
                s.declare_queryable(topics.certificates_selector(net), self._on_certificate_query)
            )
        self.publish(self.station.protocol_publications())
        self.publish(self.station.route_publications())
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
        """One monitor tick: compute and put the alerts."""
        self.publish(self.station.tick())

    def run(
        self,
        stop: threading.Event,
        period_s: float = 0.1,
        on_tick: Callable[[], None] | None = None,
    ) -> None:
        """Tick every ``period_s`` until ``stop`` is set."""
        while not stop.wait(period_s):
            self.step()
            if on_tick is not None:
                on_tick()

    # -- callbacks (Zenoh threads) --------------------------------------------------------

    @staticmethod
    def _reply_matching(query: zenoh.Query, publications: Sequence[Publication]) -> None:
        for key, payload in publications:
            if zenoh.KeyExpr(key).intersects(query.key_expr):
                query.reply(key, payload, encoding="application/json")

    def _guard(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception:  # a callback must never take the ground down
            log.exception("error while handling %s", what)

    def _on_protocol_query(self, query: zenoh.Query) -> None:
        self._guard(
            "a protocol query",
            lambda: self._reply_matching(query, self.station.protocol_publications()),
        )

    def _on_certificate_query(self, query: zenoh.Query) -> None:
        certificates = self.certificates
        if certificates is not None:
            self._guard(
                "a certificate query", lambda: self._reply_matching(query, certificates.current())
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

    def _on_admission(self, query: zenoh.Query) -> None:
        def handle(link_id: str, payload: bytes) -> tuple[bytes, list[Publication]]:
            return self.station.on_admission(link_id, payload), []

        def answer() -> None:
            if any(c in topics.last_segment(str(query.key_expr), -1) for c in "*$"):
                query.reply_err(b'{"granted":false,"reason":"ask for one link"}')
            else:
                self._answer(query, topics.ADMISSION, handle)

        self._guard("an admission request", answer)

    def _on_swap(self, query: zenoh.Query) -> None:
        self._guard("a swap", lambda: self._answer(query, topics.SWAP, self.station.on_swap))

    def _on_route_command(self, query: zenoh.Query) -> None:
        self._guard(
            "a route command",
            lambda: self._answer(query, topics.ROUTE_COMMAND, self.station.on_route),
        )

    def _on_state(self, sample: zenoh.Sample) -> None:
        self._guard("a state", lambda: self.station.on_state(sample.payload.to_bytes()))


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
