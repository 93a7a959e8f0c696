"""The ground station's logic in one object: broadcaster, admission per link and monitor.

Transport-free and thread-safe (one lock): ``zenoh_io`` calls the ``on_*`` methods from
Zenoh's callback threads and :meth:`GroundStation.tick` from its loop, and puts the
``(key, payload)`` publications they return. Payloads in and out are bytes.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from protocols import Link, Network, Problem, ProtocolRejected, link_to_document, parse_link
from protocols.control.lam import estimate_lambda
from protocols.control.safety import safety_constants
from protocols.document.strict_json import decode_json
from protocols.wire import topics
from protocols.wire.signing import Signer
from protocols.wire.state import decode

from .admission import Admission, Decision, parse_request
from .broadcaster import Broadcaster, Publication
from .monitor import Monitor, MonitorConfig, Snapshot

log = logging.getLogger(__name__)


def estimate_lambda_s(link: Link, trials: int = 8, seed: int = 0) -> float:
    """Prop. 1's λ for ``link``: the max of protocols.control.lam.estimate_lambda over
    ``trials``."""
    return float(estimate_lambda(link, trials=trials, seed=seed).max_s)


def c_star_of(link: Link) -> float:
    """c* of ``link`` (protocols.control.safety)."""
    return float(safety_constants(link).c_star)


def _reply(doc: Mapping[str, Any]) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()


def _problem_lines(exc: ProtocolRejected) -> list[str]:
    return [str(p) for p in exc.problems]


class GroundStation:
    """Everything the ground decides, for one network.

    Parameters
    ----------
    network : Network
    routes : mapping vehicle -> link ids, optional
    clock : callable
        Unix time now, s (ground time: admission slots and staleness).
    lambda_for, c_star_for : callables, optional
        λ (s) and c* of a link; λ is computed once per distinct protocol and cached.
    monitor_config : MonitorConfig, optional
    lead_s : float
        Least time from a grant to its slot.
    signer : Signer, optional
        Signs every protocol the ground publishes (``skylane ground --key``).
    """

    def __init__(
        self,
        network: Network,
        *,
        clock: Callable[[], float],
        routes: Mapping[str, Sequence[str]] | None = None,
        lambda_for: Callable[[Link], float] = estimate_lambda_s,
        c_star_for: Callable[[Link], float] = c_star_of,
        monitor_config: MonitorConfig | None = None,
        lead_s: float = 0.0,
        signer: Signer | None = None,
    ) -> None:
        self._lock = threading.RLock()
        self._clock = clock
        self._lambda_for = lambda_for
        self._c_star_for = c_star_for
        self._cache: dict[str, tuple[float, float]] = {}
        self.lead_s = lead_s
        self.broadcaster = Broadcaster(network, routes, signer=signer)
        self.monitor = Monitor(network.links, monitor_config)
        self.admissions: dict[str, Admission] = {}
        self.dropped_states = 0
        for link in network.links.values():
            self._install_admission(link)

    @property
    def name(self) -> str:
        return self.broadcaster.name

    def constants(self, link: Link) -> tuple[float, float]:
        """(c*, λ) of ``link``, cached by protocol content (the version does not matter)."""
        doc = link_to_document(link)
        doc.pop("version")
        key = json.dumps(doc, sort_keys=True)
        if key not in self._cache:
            self._cache[key] = (self._c_star_for(link), self._lambda_for(link))
        return self._cache[key]

    def _install_admission(self, link: Link) -> None:
        c_star, lam = self.constants(link)
        adm = self.admissions.get(link.link_id)
        new = Admission(link, c_star=c_star, lambda_s=lam, clock=self._clock, lead_s=self.lead_s)
        if adm is not None:  # keep the slots already granted
            new.adopt_bookings(adm)
        self.admissions[link.link_id] = new

    # -- broadcast ----------------------------------------------------------------------

    def protocol_publications(self) -> list[Publication]:
        with self._lock:
            return self.broadcaster.protocol_publications()

    def route_publications(self) -> list[Publication]:
        with self._lock:
            return self.broadcaster.route_publications()

    def on_swap(self, link_id: str, payload: bytes | None) -> tuple[bytes, list[Publication]]:
        """Operator swap of ``link_id``'s protocol; (reply, publications)."""
        source = f"swap {link_id}"
        try:
            doc = decode_json(bytes(payload or b""), source)
            if isinstance(doc, dict) and doc.get("link") != link_id:
                raise ProtocolRejected(
                    [Problem("link", f"is {doc.get('link')!r} but the swap is for {link_id!r}")],
                    source,
                )
            link = parse_link(doc, source)
            self.constants(link)  # λ outside the lock: it may take a while
            with self._lock:
                link = self.broadcaster.swap(doc, source)
                self.monitor.set_links(self.broadcaster.links)
                self._install_admission(link)
                pubs = [self.broadcaster.protocol_publication(link.link_id)]
        except (UnicodeDecodeError, ValueError) as exc:
            lines = (
                _problem_lines(exc) if isinstance(exc, ProtocolRejected) else [f"bad JSON: {exc}"]
            )
            log.warning("swap of %s refused: %s", link_id, "; ".join(lines))
            return _reply({"ok": False, "link": link_id, "problems": lines}), []
        log.warning("swapped %s: now version %d", link_id, link.version)
        return _reply({"ok": True, "link": link_id, "version": link.version}), pubs

    def reload(self, network: Network) -> list[Publication]:
        """Adopt an edited network file; publications of the links that changed."""
        for link in network.links.values():
            self.constants(link)
        with self._lock:
            changed = self.broadcaster.reload(network)
            links = self.broadcaster.links
            self.monitor.set_links(links)
            for lid in list(self.admissions):
                if lid not in links:
                    del self.admissions[lid]
            for lid in changed:
                self._install_admission(links[lid])
            return [self.broadcaster.protocol_publication(lid) for lid in changed]

    def on_route(self, vehicle: str, payload: bytes | None) -> tuple[bytes, list[Publication]]:
        """Operator route assignment; payload ``{"links": [...]}``; (reply, publications)."""
        try:
            doc = decode_json(bytes(payload or b""), f"route {vehicle}")
            links = doc.get("links") if isinstance(doc, dict) else None
            with self._lock:
                pub = self.broadcaster.set_route(vehicle, links)  # type: ignore[arg-type]
        except (UnicodeDecodeError, ValueError) as exc:
            lines = (
                _problem_lines(exc) if isinstance(exc, ProtocolRejected) else [f"bad JSON: {exc}"]
            )
            return _reply({"ok": False, "vehicle": vehicle, "problems": lines}), []
        return _reply({"ok": True, "vehicle": vehicle, "links": list(links or [])}), [pub]

    # -- admission ----------------------------------------------------------------------

    def on_admission(self, link_id: str, payload: bytes | None) -> bytes:
        """Answer an entry request for ``link_id`` (JSON reply of :class:`Decision`)."""
        with self._lock:
            adm = self.admissions.get(link_id)
            if adm is None:
                known = ", ".join(self.admissions)
                return Decision(
                    False, float("nan"), f"unknown link {link_id!r} (known: {known})", link_id, ()
                ).to_json()
            try:
                req = parse_request(payload, adm.link, lambda v: self.monitor.state_in(v, link_id))
            except ProtocolRejected as exc:
                return Decision(
                    False,
                    float("nan"),
                    "bad request: " + "; ".join(_problem_lines(exc)),
                    link_id,
                    (),
                ).to_json()
            decision = adm.request(req, self.monitor.hamiltonian(link_id))
            if decision.granted:
                for v in decision.vehicles:
                    self.monitor.authorise(v, link_id, decision.slot_unix_s)
            log.info("admission %s %s: %s", link_id, decision.vehicles, decision.reason)
            return decision.to_json()

    # -- monitor ------------------------------------------------------------------------

    def on_state(self, payload: bytes) -> None:
        """One vehicle state from the wire; malformed or foreign ones are dropped."""
        try:
            state = decode(payload)
        except ProtocolRejected as exc:
            self.dropped_states += 1
            log.debug("dropped a state: %s", exc)
            return
        if state.network != self.name:
            self.dropped_states += 1
            return
        with self._lock:
            self.monitor.ingest(state, self._clock())

    def tick(self) -> list[Publication]:
        """Run the monitor now; the alert publications that open episodes."""
        with self._lock:
            alerts = self.monitor.tick(self._clock())
        for a in alerts:
            log.warning("alert %s: %s", a.kind, a.reason)
        return [
            (topics.alert_key(self.name, a.kind, a.vehicle), a.to_json(self.name)) for a in alerts
        ]

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self.monitor.snapshot()

    def upcoming_entries(self) -> dict[str, list[tuple[float, tuple[str, ...]]]]:
        """Per link, the granted entry events not yet past: (slot time, vehicles)."""
        now = self._clock()
        with self._lock:
            return {
                lid: [(t, v) for t, v in adm.slots() if t >= now]
                for lid, adm in self.admissions.items()
            }
