"""The city run's observer: a Zenoh client of region A's router that records every ground
shard's stats (``skylane/<net>/ground/stats/*``, spec B) and every alert
(``skylane/<net>/alert/**``) with its arrival time (this machine's clock, the publishers'
too). benchmarks/city.py reads what it recorded."""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols.wire import topics  # noqa: E402
from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402


@dataclass
class Watch:
    """Stats and alerts as they arrive (thread-safe appends; read after the run)."""

    stats: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    #: (arrival unix s, kind, vehicle) of every alert
    alerts: list[tuple[float, str, str]] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_stats(self, sample: zenoh.Sample) -> None:
        now = time.time()
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.stats.append((now, doc))

    def on_alert(self, sample: zenoh.Sample) -> None:
        now = time.time()
        parts = str(sample.key_expr).split("/")
        with self._lock:
            self.alerts.append((now, parts[-2], parts[-1]))

    def shards_seen(self) -> set[str]:
        with self._lock:
            return {str(d.get("shard")) for _, d in self.stats}

    def last_stats(self, shard: str) -> dict[str, Any] | None:
        with self._lock:
            docs = [d for _, d in self.stats if d.get("shard") == shard]
        return docs[-1] if docs else None

    def stats_of(self, shard: str) -> list[dict[str, Any]]:
        with self._lock:
            return [d for _, d in self.stats if d.get("shard") == shard]


class Observer:
    """A client session on ``endpoint`` subscribed to the stats and the alerts of ``net``
    (a context manager)."""

    def __init__(self, endpoint: str, net: str) -> None:
        self.endpoint, self.net = endpoint, net
        self.watch = Watch()

    def __enter__(self) -> Watch:
        cfg = build_config(ZenohSettings(connect=(self.endpoint,)), zenoh, default_mode="client")
        self.session = zenoh.open(cfg)
        self.subs = [
            self.session.declare_subscriber(
                topics.GROUND_STATS.selector(self.net), self.watch.on_stats
            ),
            self.session.declare_subscriber(topics.alerts_selector(self.net), self.watch.on_alert),
        ]
        return self.watch

    def __exit__(self, *_: object) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()
