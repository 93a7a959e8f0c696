"""A ground shard's load figures: the ``skylane.ground-stats/1`` object it puts every second.

Put on ``skylane/<net>/ground/stats/<shard>`` (benchmarks/city.py and operators read it), and
logged every 10 s with the same figures:

``{"schema": "skylane.ground-stats/1", "shard", "links", "t_unix_s", "states_received"
(total ingested, each state once), "states_rejected" (total malformed or of another
network), "vehicles" (sending now: a state within stale_after_s), "tick_s_p50", "tick_s_max"
(the monitor ticks of the last second), "monitor_load" (tick time / tick period, the max of
the last second; >= 1: the monitor falls behind), "alerts" (total published)}``, plus
``states_duplicate`` (heard on both keys), ``states_downsampled`` (dropped by the
``--monitor-rate-hz`` gate) and ``states_unheard`` (legacy-key states outside its tiles).

Pure: the caller gives the times.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA = "skylane.ground-stats/1"
WINDOW_S = 1.0


@dataclass
class TickTimes:
    """The monitor's tick durations over the last ``WINDOW_S`` (monotonic seconds)."""

    period_s: float
    _ticks: deque[tuple[float, float]] = field(default_factory=deque)

    def add(self, at_s: float, took_s: float) -> None:
        self._ticks.append((at_s, took_s))
        while self._ticks and self._ticks[0][0] < at_s - WINDOW_S:
            self._ticks.popleft()

    def figures(self) -> dict[str, float]:
        """``tick_s_p50``, ``tick_s_max`` and ``monitor_load`` of the window (0 if empty)."""
        took = np.array([t for _, t in self._ticks], dtype=np.float64)
        if len(took) == 0:
            return {"tick_s_p50": 0.0, "tick_s_max": 0.0, "monitor_load": 0.0}
        worst = float(took.max())
        return {
            "tick_s_p50": float(np.median(took)),
            "tick_s_max": worst,
            "monitor_load": worst / self.period_s,
        }


def stats_document(
    shard: str, links: Sequence[str], t_unix_s: float, counts: dict[str, int], ticks: TickTimes
) -> dict[str, Any]:
    """The stats object (``counts``: states_* totals, vehicles, alerts)."""
    return {
        "schema": SCHEMA,
        "shard": shard,
        "links": list(links),
        "t_unix_s": t_unix_s,
        **counts,
        **ticks.figures(),
    }


def stats_bytes(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()


def stats_line(doc: dict[str, Any]) -> str:
    """The log line of the same figures."""
    return (
        f"shard {doc['shard']}: {doc['vehicles']} vehicle(s) in view, "
        f"{doc['states_received']} state(s) ingested ({doc.get('states_downsampled', 0)} "
        f"downsampled, {doc.get('states_duplicate', 0)} duplicate, {doc['states_rejected']} "
        f"rejected), tick p50 {doc['tick_s_p50'] * 1e3:.1f} ms max {doc['tick_s_max'] * 1e3:.1f}"
        f" ms, monitor load {doc['monitor_load']:.2f}, {doc['alerts']} alert(s)"
    )
