"""Entry admission for one link: slots of at most M vehicles per T, certified by Prop. 3.

Entry events follow the paper (section "Entry Condition Design"): a group of at most
M = ``entries_per_period`` vehicles enters together at an event time t_k, and events are at
least T = ``entry_period_s`` apart, so no window of length T sees more than M entries. Each
event is admitted only if

* Prop. 3 holds for the event's group on its own: ``M κ + M(M-1) γ <= c* (1 - λ/T)``
  (κ, γ from :func:`protocols.control.entry.group_kappa_gamma` of the group's entry states), else
  the
  request is **denied** with the two numbers in the reason; and
* the link's live Hamiltonian, carried forward with Prop. 1 (``H(t) <= λ H(t0) / (t - t0)``,
  never above H(t0)) through the events already granted, plus the event's entry energy
  ``M κ + M(M-1) γ`` stays at or below c* at the event; if not, the event is **delayed** to
  the first time at which it does (``t >= t_prev + λ h / (c* - E)``).

Adaptive admission (:mod:`ground.adaptive`, off by default) calls :meth:`Admission.adapt`
before a request: a larger λ than the certified one, a floor under every request's κ, and
the entry period stretched to the shortest ``T' >= T`` at which Prop. 3 admits the group
(:func:`protocols.control.observed.stretched_period`), so it never grants more than above.

A request for a place in a full event, or too early after the last one, is delayed to the
next event time. Pure logic: the clock and the live H are injected.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols import Link, Problem, ProtocolRejected
from protocols.control.entry import group_kappa_gamma, m_max
from protocols.control.observed import stretched_period
from protocols.document.link import FloatArray
from protocols.document.strict_json import decode_json

ADMISSION_SCHEMA = "skylane.admission/1"
KappaGamma = Callable[[FloatArray, FloatArray, Link], tuple[float, float]]


def _default_kappa_gamma(q_m: FloatArray, p_mps: FloatArray, link: Link) -> tuple[float, float]:
    kappa, gamma = group_kappa_gamma(q_m, p_mps, link)
    return float(kappa), float(gamma)


@dataclass(frozen=True)
class EntryRequest:
    """A vehicle (or a group that wants to enter together) asking to enter a link.

    Attributes
    ----------
    vehicles : tuple of str
        Ids of the group; the first is the requester.
    q_m, p_mps : ndarray, shape (k, 3)
        Predicted entry positions (m) and velocities (m/s) of the group, link frame.
    earliest_unix_s : float or None
        Earliest time the group can be at the entrance (e.g. its ETA), Unix s.
    """

    vehicles: tuple[str, ...]
    q_m: FloatArray
    p_mps: FloatArray
    earliest_unix_s: float | None = None


@dataclass(frozen=True)
class Decision:
    """The ground's answer; :meth:`to_json` is the reply payload."""

    granted: bool
    slot_unix_s: float
    reason: str
    link: str
    vehicles: tuple[str, ...]
    kappa: float = math.nan
    gamma: float = math.nan
    entry_energy: float = math.nan
    predicted_h: float = math.nan
    c_star: float = math.nan

    def to_document(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "schema": ADMISSION_SCHEMA,
            "granted": self.granted,
            "slot_unix_s": num(self.slot_unix_s),
            "reason": self.reason,
            "link": self.link,
            "vehicles": list(self.vehicles),
            "kappa": num(self.kappa),
            "gamma": num(self.gamma),
            "entry_energy": num(self.entry_energy),
            "predicted_h": num(self.predicted_h),
            "c_star": num(self.c_star),
        }

    def to_json(self) -> bytes:
        return json.dumps(self.to_document(), separators=(",", ":")).encode()

    @classmethod
    def from_document(cls, doc: dict[str, Any]) -> Decision:
        """The decision :meth:`to_document` wrote (the journal keeps it)."""

        def num(key: str) -> float:
            x = doc.get(key)
            return math.nan if x is None else float(x)

        return cls(
            bool(doc["granted"]),
            num("slot_unix_s"),
            str(doc.get("reason", "")),
            str(doc.get("link", "")),
            tuple(str(v) for v in doc.get("vehicles", ())),
            num("kappa"),
            num("gamma"),
            num("entry_energy"),
            num("predicted_h"),
            num("c_star"),
        )


@dataclass
class _Event:
    t_unix_s: float
    vehicles: list[str] = field(default_factory=list)
    q_m: list[FloatArray] = field(default_factory=list)
    p_mps: list[FloatArray] = field(default_factory=list)
    energy: float = 0.0


class Admission:
    """Grants entry slots for one link.

    Parameters
    ----------
    link : Link
        The link (T, M from its entry schedule).
    c_star : float
        Energy level c* below which C1-C3 hold (protocols.control.safety).
    lambda_s : float
        Prop. 1's λ for this link (protocols.control.lam.estimate_lambda, its max), s.
    clock : callable
        Returns the current Unix time, s.
    lead_s : float
        Least time between a decision and the slot it grants (time to reach the entrance).
    max_delay_s : float
        Requests that could only be served later than this are denied (retry later).
    """

    def __init__(
        self,
        link: Link,
        *,
        c_star: float,
        lambda_s: float,
        clock: Callable[[], float],
        lead_s: float = 0.0,
        max_delay_s: float | None = None,
        kappa_gamma: KappaGamma = _default_kappa_gamma,
    ) -> None:
        self.link = link
        self.c_star = float(c_star)
        self.lambda_s = self.certified_lambda_s = float(lambda_s)
        self.kappa_floor = 0.0  # raised by adapt(): the observed entry kappa
        self.stretch = False  # adapt(): stretch T to what Prop. 3 needs instead of denying
        self._spacing_s: float | None = None  # this request's stretched period, if any
        self._clock = clock
        self.lead_s = float(lead_s)
        self.max_delay_s = (
            float(max_delay_s) if max_delay_s is not None else 10.0 * link.entry_period_s
        )
        self._kappa_gamma = kappa_gamma
        self._events: list[_Event] = []
        self._granted: dict[str, Decision] = {}

    @property
    def period_s(self) -> float:
        """T, s (during an adaptive request: its stretched period)."""
        return self._spacing_s if self._spacing_s is not None else float(self.link.entry_period_s)

    def adapt(self, *, lambda_s: float, kappa_floor: float) -> None:
        """Judge from now on with ``max(certified λ, lambda_s)``, every request's κ at least
        ``kappa_floor``, and the entry period stretched as Prop. 3 needs
        (:mod:`ground.adaptive`); never more permissive than the certified numbers."""
        self.lambda_s = max(self.certified_lambda_s, float(lambda_s))
        self.kappa_floor = max(0.0, float(kappa_floor))
        self.stretch = True

    @property
    def per_period(self) -> int:
        return int(self.link.entries_per_period)

    @property
    def prop3_bound(self) -> float:
        """c* (1 - λ/T): the most entry energy an event may bring (Prop. 3)."""
        return self.c_star * (1.0 - self.lambda_s / self.period_s)

    def slots(self) -> list[tuple[float, tuple[str, ...]]]:
        """Granted entry events still kept: (time, vehicles)."""
        return [(e.t_unix_s, tuple(e.vehicles)) for e in self._events]

    def adopt_bookings(self, other: Admission) -> None:
        """Keep the entry events and grants of ``other`` (the same link before a swap)."""
        self._events, self._granted = other._events, other._granted

    def restore(self, q_m: FloatArray, p_mps: FloatArray, decision: Decision) -> None:
        """Book again a grant made before a restart (the journal's): its vehicles hold their
        places in its entry event, which no later request can take, and a retried request
        gets this same decision."""
        if not decision.granted or any(v in self._granted for v in decision.vehicles):
            return
        event = next((e for e in self._events if e.t_unix_s == decision.slot_unix_s), None)
        if event is None:
            event = _Event(decision.slot_unix_s)
            self._events.append(event)
            self._events.sort(key=lambda e: e.t_unix_s)
        event.vehicles += list(decision.vehicles)
        event.q_m += [np.asarray(q, dtype=np.float64) for q in q_m]
        event.p_mps += [np.asarray(p, dtype=np.float64) for p in p_mps]
        event.energy = decision.entry_energy if math.isfinite(decision.entry_energy) else 0.0
        for v in decision.vehicles:
            self._granted[v] = decision

    def grant_of(self, vehicle: str) -> Decision | None:
        """The latest grant to ``vehicle``, if any."""
        return self._granted.get(vehicle)

    def _energy(
        self, q: Sequence[FloatArray], p: Sequence[FloatArray]
    ) -> tuple[float, float, float]:
        qa, pa = np.asarray(q, dtype=np.float64), np.asarray(p, dtype=np.float64)
        kappa, gamma = self._kappa_gamma(qa, pa, self.link)
        kappa = max(kappa, self.kappa_floor)
        m = len(qa)
        return kappa, gamma, m * kappa + m * (m - 1) * gamma

    def _m_max(self, kappa: float, gamma: float) -> int:
        """Prop. 3's largest group for these entry energies (protocols.control.entry.m_max)."""
        return m_max(kappa, gamma, self.c_star, self.lambda_s, self.period_s)

    def _decay(self, h: float, dt_s: float) -> float:
        # Prop. 1 bound, and H never increases between entries (dH/dt <= 0).
        if dt_s <= self.lambda_s:
            return h
        return h * self.lambda_s / dt_s

    def _chain_ok(self, events: Sequence[_Event], now: float, h_now: float) -> tuple[bool, float]:
        """Carry H through ``events``; (every event stays <= c*, H just after the last)."""
        h, t_prev = h_now, now
        for e in events:
            h = self._decay(h, e.t_unix_s - t_prev) + e.energy
            t_prev = e.t_unix_s
            if h > self.c_star * (1.0 + 1e-12):
                return False, h
        return True, h

    def request(self, req: EntryRequest, h_live: float) -> Decision:
        """Decide on ``req`` given the link's live Hamiltonian ``h_live``; may book a slot."""
        now = self._clock()
        self._spacing_s = None
        lid = self.link.link_id
        vehicles = tuple(req.vehicles)
        previous = self._granted.get(vehicles[0])
        if previous is not None and previous.slot_unix_s >= now - self.period_s:
            return previous  # a retried request gets the same answer
        self._events = [e for e in self._events if e.t_unix_s >= now - self.period_s]
        m = len(vehicles)
        if m > self.per_period:
            return Decision(
                False,
                math.nan,
                f"a group of {m} is more than the {self.per_period} "
                f"vehicles per {self.period_s:g} s this link admits",
                lid,
                vehicles,
            )
        if self.lambda_s >= self.period_s and not self.stretch:
            return Decision(
                False,
                math.nan,
                f"T = {self.period_s:g} s <= lambda = "
                f"{self.lambda_s:.3g} s: Prop. 3 certifies no entry on this link",
                lid,
                vehicles,
                c_star=self.c_star,
            )
        kappa, gamma, energy = self._energy(list(req.q_m), list(req.p_mps))
        stretched = ""
        if self.stretch:
            t_need = stretched_period(m, kappa, gamma, self.c_star, self.lambda_s, self.period_s)
            if math.isfinite(t_need) and t_need > self.period_s:
                self._spacing_s = t_need
                stretched = (
                    f"adaptive: lambda {self.lambda_s:.3g} s, kappa >= {self.kappa_floor:.3g}: "
                    f"period {t_need:.3g} s; "
                )
        allowed = self._m_max(kappa, gamma)
        if allowed < m:
            return Decision(
                False,
                math.nan,
                f"Prop. 3: M kappa + M(M-1) gamma = {energy:.4g} > c*(1 - lambda/T) = "
                f"{self.prop3_bound:.4g} (M = {m}, kappa = {kappa:.4g}, gamma = {gamma:.4g}: "
                f"M_max = {allowed}); enter closer to v_hat, away from the walls and further "
                "apart",
                lid,
                vehicles,
                kappa,
                gamma,
                energy,
                c_star=self.c_star,
            )
        t0 = max(now + self.lead_s, req.earliest_unix_s or 0.0)
        h_now = max(float(h_live), 0.0)
        # 1. join a future event that still has room, if Prop. 3 and the live H allow it.
        for i, e in enumerate(self._events):
            if e.t_unix_s < t0 or len(e.vehicles) + m > self.per_period:
                continue
            k2, g2, e2 = self._energy(e.q_m + list(req.q_m), e.p_mps + list(req.p_mps))
            if self._m_max(k2, g2) < len(e.vehicles) + m:
                continue
            gap = e.t_unix_s - (self._events[i - 1].t_unix_s if i else -math.inf)
            if self.stretch and gap < stretched_period(
                len(e.vehicles) + m, k2, g2, self.c_star, self.lambda_s, self.link.entry_period_s
            ):
                continue  # the bigger group needs a longer period after the event before
            trial = [*self._events[:i], _Event(e.t_unix_s, energy=e2), *self._events[i + 1 :]]
            future = [x for x in trial if x.t_unix_s > now]
            ok, _ = self._chain_ok(future, now, h_now)
            if ok:
                what = "joins the entry event"
                if e.t_unix_s > t0:
                    what = f"delayed {e.t_unix_s - t0:.3g} s: {what}"
                return self._book(e, req, k2, g2, e2, now, h_now, stretched + what)
        # 2. a new event after the last one, delayed until the live H has room for it.
        last = max((e.t_unix_s for e in self._events), default=-math.inf)
        t_new = max(t0, last + self.period_s)
        why = (
            ""
            if t_new <= t0
            else f"the {self.per_period} places per {self.period_s:g} s before then are taken"
        )
        future = [e for e in self._events if e.t_unix_s > now]
        ok, h_before = self._chain_ok(future, now, h_now)
        t_prev = max([now] + [e.t_unix_s for e in future])
        if h_before + energy > self.c_star:
            room = self.c_star - energy
            t_h = t_prev + self.lambda_s * h_before / room if room > 0 else math.inf
            if t_h > t_new:
                t_new = t_h
                why = (
                    f"predicted H {h_before:.4g} + entry energy {energy:.4g} > c* = "
                    f"{self.c_star:.4g} until then"
                )
        if not ok or t_new - now > self.max_delay_s:
            return Decision(
                False,
                t_new if math.isfinite(t_new) else math.nan,
                f"no slot within {self.max_delay_s:g} s ({why or 'live H too high'}); "
                "ask again later",
                lid,
                vehicles,
                kappa,
                gamma,
                energy,
                h_before,
                self.c_star,
            )
        event = _Event(t_new)
        self._events.append(event)
        return self._book(
            event,
            req,
            kappa,
            gamma,
            energy,
            now,
            h_now,
            stretched + (f"delayed {t_new - t0:.3g} s: {why}" if why else "new entry event"),
        )

    def _book(
        self,
        event: _Event,
        req: EntryRequest,
        kappa: float,
        gamma: float,
        energy: float,
        now: float,
        h_now: float,
        what: str,
    ) -> Decision:
        event.vehicles += list(req.vehicles)
        event.q_m += [np.asarray(q, dtype=np.float64) for q in req.q_m]
        event.p_mps += [np.asarray(p, dtype=np.float64) for p in req.p_mps]
        event.energy = energy
        future = [e for e in self._events if now < e.t_unix_s <= event.t_unix_s]
        _, h_at = self._chain_ok(future, now, h_now)
        decision = Decision(
            True,
            event.t_unix_s,
            f"{what} at +{event.t_unix_s - now:.3g} s ({len(event.vehicles)}/{self.per_period}); "
            f"predicted H there {h_at:.4g} <= c* = {self.c_star:.4g}",
            self.link.link_id,
            tuple(req.vehicles),
            kappa,
            gamma,
            energy,
            h_at,
            self.c_star,
        )
        for v in req.vehicles:
            self._granted[v] = decision
        return decision


def parse_request(
    payload: bytes | None,
    link: Link,
    known_state: Callable[[str], tuple[FloatArray, FloatArray] | None],
) -> EntryRequest:
    """Decode an admission request (JSON object) for ``link``.

    Keys: ``vehicle`` (required), ``group`` (ids entering together, default ``[vehicle]``),
    ``q_m`` and ``p_mps`` (one ``[x, y, z]`` per group member: predicted entry position and
    velocity in the link frame; default: each member's last published state as the monitor
    sees it in this link's frame), ``earliest_unix_s`` (optional).

    Raises
    ------
    ProtocolRejected
        Bad JSON, a missing vehicle, shapes that do not match the group, or a member with
        neither given nor known state.
    """
    source = f"admission request for {link.link_id}"
    doc = decode_json(bytes(payload or b""), source)
    if not isinstance(doc, dict):
        raise ProtocolRejected([Problem("", "not a JSON object")], source)
    problems: list[Problem] = []
    vehicle = doc.get("vehicle")
    if not isinstance(vehicle, str) or not vehicle:
        raise ProtocolRejected([Problem("vehicle", "required, a vehicle id")], source)
    group = doc.get("group", [vehicle])
    if not isinstance(group, list) or not all(isinstance(g, str) and g for g in group):
        raise ProtocolRejected([Problem("group", "must be a list of vehicle ids")], source)
    members = tuple(dict.fromkeys([vehicle, *group]))
    q: list[FloatArray] = []
    p: list[FloatArray] = []
    if "q_m" in doc or "p_mps" in doc:
        for key, out in (("q_m", q), ("p_mps", p)):
            try:
                arr = np.asarray(doc.get(key), dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.zeros((0,))
            if arr.shape != (len(members), 3) or not np.all(np.isfinite(arr)):
                problems.append(Problem(key, f"must be {len(members)} finite [x, y, z] rows"))
            else:
                out += list(arr)
    else:
        for member in members:
            state = known_state(member)
            if state is None:
                problems.append(
                    Problem(
                        "q_m",
                        f"no state known for {member!r}: publish its state or send q_m and p_mps",
                    )
                )
            else:
                q.append(state[0])
                p.append(state[1])
    earliest = doc.get("earliest_unix_s")
    if earliest is not None and (
        isinstance(earliest, bool)
        or not isinstance(earliest, int | float)
        or not math.isfinite(earliest)
    ):
        problems.append(Problem("earliest_unix_s", "must be a finite number"))
    if problems:
        raise ProtocolRejected(problems, source)
    return EntryRequest(
        members, np.array(q), np.array(p), None if earliest is None else float(earliest)
    )
