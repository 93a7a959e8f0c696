"""Monitor alerts and their de-duplication: one alert per episode, not one per message.

An episode of ``(kind, vehicle)`` starts the first time its condition is seen and ends
after the condition has been absent for ``clear_after_s``; only the start is published.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

ALERT_SCHEMA = "skylane.alert/1"
KINDS = ("separation", "speed", "boundary", "rogue", "malfunction", "stale")


@dataclass(frozen=True)
class Alert:
    """One alert, published on ``skylane/<net>/alert/<kind>/<vehicle>``.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    vehicle : str
        The vehicle it is about.
    link : str
        The link it happened in (``""`` when none).
    t_unix_s : float
        When the monitor saw it (ground clock), Unix s.
    reason : str
        One readable sentence with the numbers.
    value, limit : float
        The measured quantity and the bound it broke (NaN when not applicable).
    other : str
        The other vehicle of a separation alert, else ``""``.
    """

    kind: str
    vehicle: str
    link: str
    t_unix_s: float
    reason: str
    value: float = math.nan
    limit: float = math.nan
    other: str = ""

    def to_document(self, network: str) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "schema": ALERT_SCHEMA,
            "network": network,
            "kind": self.kind,
            "vehicle": self.vehicle,
            "link": self.link,
            "t_unix_s": self.t_unix_s,
            "reason": self.reason,
            "value": num(self.value),
            "limit": num(self.limit),
            "other": self.other,
        }

    def to_json(self, network: str) -> bytes:
        return json.dumps(self.to_document(network), separators=(",", ":")).encode()


class AlertBook:
    """Tracks open episodes; :meth:`observe` returns only the alerts that open one."""

    def __init__(self, clear_after_s: float = 2.0) -> None:
        self.clear_after_s = float(clear_after_s)
        self._last_seen: dict[tuple[str, str], float] = {}
        self.history: list[Alert] = []
        #: (kind, vehicle) of the episodes the last :meth:`observe` closed
        self.closed: list[tuple[str, str]] = []

    def observe(self, alerts: list[Alert], now: float) -> list[Alert]:
        """Record the conditions seen at ``now``; return the alerts that start an episode."""
        new: list[Alert] = []
        for alert in alerts:
            key = (alert.kind, alert.vehicle)
            last = self._last_seen.get(key)
            if last is None or now - last > self.clear_after_s:
                new.append(alert)
            self._last_seen[key] = now
        self.closed = []
        for key, last in list(self._last_seen.items()):
            if now - last > self.clear_after_s:
                del self._last_seen[key]
                self.closed.append(key)
        self.history += new
        del self.history[:-1000]
        return new

    def reopen(self, alert: Alert, now: float) -> None:
        """Take back an episode that was open when the ground stopped (its journal): it
        stays open, unpublished again, until its condition has been absent for
        ``clear_after_s`` from ``now``."""
        self._last_seen[(alert.kind, alert.vehicle)] = now
        self.history.append(alert)

    def active(self) -> list[tuple[str, str]]:
        """(kind, vehicle) of every open episode."""
        return sorted(self._last_seen)
