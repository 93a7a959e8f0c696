"""The ground station's logic in one object: broadcaster, admission per link and monitor.

Transport-free and thread-safe (one lock): ``zenoh_io`` calls the ``on_*`` methods from
Zenoh's callback threads and :meth:`GroundStation.tick` from its loop, and puts the
``(key, payload)`` publications they return. Payloads in and out are bytes.
A station given a :class:`~ground.shard.Shard` serves its links only (docs/deploy.md).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any

import numpy as np

from protocols import Link, Network, Problem, ProtocolRejected, link_to_document, parse_link
from protocols.control.lam import estimate_lambda
from protocols.control.safety import safety_constants
from protocols.document.strict_json import decode_json
from protocols.wire import topics
from protocols.wire.signing import Signer
from protocols.wire.state import VehicleState, decode

from .adaptive import ADMISSION_MODES, AdaptiveConfig, Estimate, LinkObserver
from .admission import Admission, Decision, EntryRequest, parse_request
from .alerts import Alert
from .broadcaster import Broadcaster, Publication, content_digest
from .journal import events as ev
from .journal.recovery import Recorder, Recovered, recover
from .monitor import Monitor, MonitorConfig, Snapshot
from .shard import Shard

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
    journal : Recorder, optional
        Where every protocol version, route, admission request and decision, alert and
        operator action is appended before it is acted on or answered; a journal that holds
        events already is resumed from (:mod:`ground.journal.recovery`).
    start_doc : mapping, optional
        More for the ``ground_start`` event (the command's pid, the journal path...).
    admission : "fixed" or "adaptive"
        ``adaptive``: each link's admission also judges by the λ and κ its traffic shows
        (:mod:`ground.adaptive`; ``adaptive_config`` its window and percentile).
    shard : Shard, optional
        The links this station serves (:mod:`ground.shard`); default every link.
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
        journal: Recorder | None = None,
        start_doc: Mapping[str, Any] | None = None,
        admission: str = "fixed",
        adaptive_config: AdaptiveConfig | None = None,
        shard: Shard | None = None,
    ) -> None:
        if admission not in ADMISSION_MODES:
            raise ValueError(f"admission must be one of {ADMISSION_MODES}, got {admission!r}")
        self._lock = threading.RLock()
        self.adaptive = admission == "adaptive"
        self._adaptive_config = adaptive_config
        self.observers: dict[str, LinkObserver] = {}
        self._clock = clock
        self._lambda_for = lambda_for
        self._c_star_for = c_star_for
        self._cache: dict[str, tuple[float, float]] = {}
        self.lead_s = lead_s
        self.shard = shard
        owned = shard.links if shard is not None and not shard.every_link else None
        self.broadcaster = Broadcaster(network, routes, signer=signer, serves=owned)
        self.monitor = Monitor(network.links, monitor_config, owned)
        self.admissions: dict[str, Admission] = {}
        self.dropped_states = 0  # malformed or of another network
        self.received_states = self.duplicate_states = 0
        for link in network.links.values():
            self._install_admission(link)
        self.journal = journal
        #: why the journal could not be written (the ground must stop), else None
        self.journal_failure: str | None = None
        self.recovered = Recovered()
        if journal is not None:
            self._resume(journal, network, dict(routes or {}), dict(start_doc or {}))

    # -- the journal --------------------------------------------------------------------

    def _record(
        self,
        kind: str,
        vehicle: str = "",
        link: str = "",
        doc: Mapping[str, Any] | None = None,
        payload: bytes | None = None,
    ) -> int:
        """Append one event (durable when this returns); its seq, 0 without a journal.

        A journal that cannot be written stops the ground (``journal_failure``): it must
        not grant, publish or acknowledge what it could not record.
        """  # fmt: skip
        if self.journal is None:
            return 0
        event = ev.Event(0, self._clock(), kind, vehicle, link, dict(doc or {}), payload)
        try:
            return self.journal.append(event).seq
        except Exception as exc:
            self.journal_failure = str(exc)
            raise

    def _record_protocol(self, link_id: str, why: str) -> None:
        link = self.broadcaster.links[link_id]
        payload = self.broadcaster.protocol_publication(link_id)[1]
        self._record(ev.PROTOCOL, link=link_id, payload=payload, doc={
            "version": link.version,
            "valid_until_unix_s": ev.finite(link.valid_until_unix_s),
            "sha256": ev.sha256_hex(payload),
            "document": dict(link.document) or link_to_document(link),
            "why": why,
        })  # fmt: skip

    def _record_route(self, vehicle: str) -> None:
        links, version = self.broadcaster.route_entry(vehicle)
        self._record(ev.ROUTE, vehicle=vehicle, doc={"links": list(links), "version": version})

    def _resume(
        self,
        journal: Recorder,
        network: Network,
        routes: dict[str, Sequence[str]],
        start_doc: dict[str, Any],
    ) -> None:
        rec = self.recovered = recover(journal.events())
        now = self._clock()
        digests = {lid: content_digest(lk) for lid, lk in network.links.items()}
        # the journal's protocol stands where the file is as it was at the last start
        keep = {lid for lid, d in digests.items() if rec.file_digests.get(lid) == d}
        published = {
            lid: (parse_link(r.document, f"journal: {lid} v{r.version}"), r.payload)
            for lid, r in rec.protocols.items()
        }
        fresh = [
            lid for lid in self.broadcaster.resume(published, keep) if self.broadcaster.serves(lid)
        ]
        dropped = self.broadcaster.restore_routes(rec.routes)
        for vehicle in dropped:
            log.warning("journal: route of %s no longer fits the network: dropped", vehicle)
        links = self.broadcaster.links
        self.monitor.set_links(links)
        for link in links.values():
            self._install_admission(link)
        for g in rec.grants:
            adm = self.admissions.get(g.link)
            if adm is None:
                continue
            decision = Decision.from_document(g.decision)
            adm.restore(np.array(g.q_m), np.array(g.p_mps), decision)
            for v in decision.vehicles:
                self.monitor.authorise(v, g.link, decision.slot_unix_s, resumed=True)
        for (kind, vehicle), d in rec.open_alerts.items():
            self.monitor.book.reopen(
                Alert(kind, vehicle, str(d.get("link", "")), float(d.get("t_unix_s") or now),
                      str(d.get("reason", ""))),
                now,
            )  # fmt: skip
        self._record(ev.GROUND_START, doc={
            **start_doc,
            "network": self.name,
            "resumed": not rec.empty,
            "previous_stop_clean": rec.clean_stop,
            "file_links": digests,
            "versions": {lid: lk.version for lid, lk in links.items()},
            "grants_kept": len(rec.grants),
            "open_alerts": len(rec.open_alerts),
        })  # fmt: skip
        for lid in fresh:
            self._record_protocol(lid, "start" if lid not in rec.protocols else "file changed")
        for vehicle in self.broadcaster.routes:
            if vehicle not in rec.routes or vehicle in dropped:
                self._record_route(vehicle)
        if not rec.empty:
            log.warning(
                "journal: resumed after %d event(s): versions %s, %d grant(s), %d route(s), "
                "%d open alert(s)%s", rec.last_seq,
                ", ".join(f"{lid} v{lk.version}" for lid, lk in links.items()),
                len(rec.grants), len(rec.routes), len(rec.open_alerts),
                "" if rec.clean_stop else " (the last run did not stop cleanly)",
            )  # fmt: skip

    def close(self, reason: str = "stopped") -> None:
        """Record the ground's stop (a clean one; a crash leaves none)."""
        with self._lock:
            if self.journal is not None and self.journal_failure is None:
                self._record(ev.GROUND_STOP, doc={"reason": reason})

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
        if not self.broadcaster.serves(link.link_id):
            return
        c_star, lam = self.constants(link)
        adm = self.admissions.get(link.link_id)
        new = Admission(link, c_star=c_star, lambda_s=lam, clock=self._clock, lead_s=self.lead_s)
        if adm is not None:  # keep the slots already granted
            new.adopt_bookings(adm)
        self.admissions[link.link_id] = new
        if self.adaptive:
            obs = self.observers.get(link.link_id)
            if obs is None:
                self.observers[link.link_id] = LinkObserver(
                    link, c_star=c_star, lambda_s=lam, config=self._adaptive_config
                )
            else:
                obs.set_link(link, c_star=c_star, lambda_s=lam)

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
        if not self.broadcaster.serves(link_id):
            why = f"{link_id} is not served by this ground shard"
            return _reply({"ok": False, "link": link_id, "problems": [why]}), []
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
                self._record_protocol(link.link_id, "swap")
                pubs = [self.broadcaster.protocol_publication(link.link_id)]
        except (UnicodeDecodeError, ValueError) as exc:
            lines = (
                _problem_lines(exc) if isinstance(exc, ProtocolRejected) else [f"bad JSON: {exc}"]
            )
            log.warning("swap of %s refused: %s", link_id, "; ".join(lines))
            reply = {"ok": False, "link": link_id, "problems": lines}
            self._record_operator("swap", link_id, "", reply)
            return _reply(reply), []
        log.warning("swapped %s: now version %d", link_id, link.version)
        reply = {"ok": True, "link": link_id, "version": link.version}
        self._record_operator("swap", link_id, "", reply)
        return _reply(reply), pubs

    def _record_operator(
        self, action: str, link: str, vehicle: str, reply: Mapping[str, Any], request: Any = None
    ) -> None:
        with self._lock:
            self._record(ev.OPERATOR, vehicle=vehicle, link=link, doc={
                "action": action, "ok": bool(reply.get("ok")), "reply": dict(reply),
                "request": request,
            })  # fmt: skip

    def reload(self, network: Network) -> list[Publication]:
        """Adopt an edited network file; publications of the links that changed."""
        for link in network.links.values():
            if self.broadcaster.serves(link.link_id):
                self.constants(link)
        with self._lock:
            changed = self.broadcaster.reload(network)
            links = self.broadcaster.links
            self.monitor.set_links(links)
            for lid in list(self.admissions):
                if lid not in links:
                    del self.admissions[lid]
                    self.observers.pop(lid, None)
            served = [lid for lid in changed if self.broadcaster.serves(lid)]
            for lid in served:
                self._install_admission(links[lid])
                self._record_protocol(lid, "reload")
            self._record_operator("reload", "", "", {"ok": True, "changed": served})
            return [self.broadcaster.protocol_publication(lid) for lid in served]

    def on_route(self, vehicle: str, payload: bytes | None) -> tuple[bytes, list[Publication]]:
        """Operator route assignment; payload ``{"links": [...]}``; (reply, publications)."""
        try:
            doc = decode_json(bytes(payload or b""), f"route {vehicle}")
            links = doc.get("links") if isinstance(doc, dict) else None
            with self._lock:
                pub = self.broadcaster.set_route(vehicle, links)  # type: ignore[arg-type]
                self._record_route(vehicle)
        except (UnicodeDecodeError, ValueError) as exc:
            lines = (
                _problem_lines(exc) if isinstance(exc, ProtocolRejected) else [f"bad JSON: {exc}"]
            )
            reply: dict[str, Any] = {"ok": False, "vehicle": vehicle, "problems": lines}
            self._record_operator("route", "", vehicle, reply)
            return _reply(reply), []
        reply = {"ok": True, "vehicle": vehicle, "links": list(links or [])}
        self._record_operator("route", "", vehicle, reply)
        return _reply(reply), [pub]

    # -- admission ----------------------------------------------------------------------

    def on_admission(self, link_id: str, payload: bytes | None) -> bytes:
        """Answer an entry request for ``link_id`` (JSON reply of :class:`Decision`).

        The request (as decoded, with the entry state it is judged on) and the decision are
        journaled before the reply is returned: a grant the vehicle hears of is never lost.
        """
        with self._lock:
            adm = self.admissions.get(link_id)
            req: EntryRequest | None = None
            if adm is None:
                known = ", ".join(self.admissions)
                decision = Decision(
                    False, float("nan"), f"unknown link {link_id!r} (known: {known})", link_id, ()
                )
            else:
                try:
                    req = parse_request(
                        payload, adm.link, lambda v: self.monitor.state_in(v, link_id)
                    )
                except ProtocolRejected as exc:
                    decision = Decision(
                        False,
                        float("nan"),
                        "bad request: " + "; ".join(_problem_lines(exc)),
                        link_id,
                        (),
                    )
            if req is None:
                seq = self._record(ev.ADMISSION_REQUEST, link=link_id, doc={
                    "raw": bytes(payload or b"")[:4096].decode(errors="replace")})  # fmt: skip
            else:
                seq = self._record(ev.ADMISSION_REQUEST, vehicle=req.vehicles[0], link=link_id,
                                   doc={"vehicles": list(req.vehicles),
                                        "q_m": np.asarray(req.q_m).tolist(),
                                        "p_mps": np.asarray(req.p_mps).tolist(),
                                        "earliest_unix_s": req.earliest_unix_s})  # fmt: skip
                assert adm is not None
                standing = adm.grant_of(req.vehicles[0])
                if (
                    standing is not None
                    and standing.granted
                    and all(self.monitor.flying_in(v) == link_id for v in req.vehicles)
                ):
                    decision = standing  # already inside on it: a restarted executor asks
                else:
                    observer = self.observers.get(link_id)
                    if observer is not None:
                        observer.adapt(adm, self._clock())
                    decision = adm.request(req, self.monitor.hamiltonian(link_id))
                    if observer is not None and decision.granted:
                        observer.granted(req.vehicles, req.q_m, req.p_mps)
            self._record(
                ev.ADMISSION_DECISION,
                vehicle=(decision.vehicles or ("",))[0],
                link=link_id,
                doc={**decision.to_document(), "request_seq": seq},
            )
            if decision.granted:
                for v in decision.vehicles:
                    self.monitor.authorise(v, link_id, decision.slot_unix_s)
            if req is not None:
                log.info("admission %s %s: %s", link_id, decision.vehicles, decision.reason)
            return decision.to_json()

    # -- monitor ------------------------------------------------------------------------

    def on_state(self, payload: bytes) -> None:
        """One vehicle state from the wire; malformed or foreign ones are dropped. A state
        heard twice (on its tile key and the legacy key) is ingested once."""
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
            if self.monitor.ingest(state, self._clock()):
                self.received_states += 1
            else:  # (vehicle, seq) already ingested: the same state on the other key
                self.duplicate_states += 1

    def tick(self) -> list[Publication]:
        """Run the monitor now; the alert publications that open episodes."""
        with self._lock:
            now = self._clock()
            alerts = self.monitor.tick(now)
            for lid, obs in self.observers.items():
                m = self.monitor.metrics(lid)
                state_of = partial(self.monitor.state_in, link_id=lid)
                obs.observe(now, m.hamiltonian, m.vehicles, state_of)
            for a in alerts:
                self._record(ev.ALERT, vehicle=a.vehicle, link=a.link,
                             doc=a.to_document(self.name))  # fmt: skip
            for kind, vehicle in self.monitor.book.closed:
                self._record(ev.ALERT_CLEARED, vehicle=vehicle, doc={"kind": kind})
        for a in alerts:
            log.warning("alert %s: %s", a.kind, a.reason)
        return [
            (topics.alert_key(self.name, a.kind, a.vehicle), a.to_json(self.name)) for a in alerts
        ]

    def estimates(self) -> dict[str, Estimate]:
        """Per link, what adaptive admission reads from the traffic now (empty when fixed)."""
        with self._lock:
            now = self._clock()
            return {lid: obs.estimate(now) for lid, obs in self.observers.items()}

    def vehicles_in_view(self) -> int:
        with self._lock:
            return self.monitor.in_view()

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self.monitor.snapshot()

    def picture(self) -> tuple[Snapshot, dict[str, VehicleState]]:
        """The monitor's snapshot and every vehicle's last state, read under one lock
        (read-only copies, for the web map: :mod:`ground.web`)."""
        with self._lock:
            states = self.monitor.states()
            return self.monitor.snapshot(), states

    def upcoming_entries(self) -> dict[str, list[tuple[float, tuple[str, ...]]]]:
        """Per link, the granted entry events not yet past: (slot time, vehicles)."""
        now = self._clock()
        with self._lock:
            return {
                lid: [(t, v) for t, v in adm.slots() if t >= now]
                for lid, adm in self.admissions.items()
            }
