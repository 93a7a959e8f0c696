"""Judge a finished demo run again: today's ground monitor over the states its ground received.

A demo's ground records every vehicle state it received with its arrival time
(``RUN_DIR/ground-states.jsonl``); :func:`rejudge` feeds them, in arrival order, to a fresh
:class:`ground.monitor.Monitor` for the run's link (``RUN_DIR/link.json``), ticking it every
``tick_s`` of ground time as the station does, and returns the alerts it raises. Every
vehicle is taken as admitted to the link, its slot the arrival of the first state that names
the link (this judges the
monitor's checks of flight — separation, speed, boundary, the law, staleness — not
admission). For a run recorded before a monitor change, and to compare monitors on the same
inputs (``skylane replay RUN_DIR --judge``).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from ground.alerts import Alert
from ground.monitor import Monitor
from protocols import load_link
from protocols.errors import UserError
from protocols.wire.state import decode


class RunUnreadable(UserError):
    """The run folder lacks what the judgement needs, or it is malformed."""


@dataclass(frozen=True)
class Judgement:
    states: int
    span_s: float
    alerts: tuple[Alert, ...]

    def counts(self) -> Counter[str]:
        return Counter(a.kind for a in self.alerts)


def run_folder(run_dir: Path) -> Path:
    """The folder that holds ``ground-states.jsonl``: RUN_DIR or its ``run/``."""
    for d in (run_dir, run_dir / "run"):
        if (d / "ground-states.jsonl").is_file() and (d / "link.json").is_file():
            return d
    raise RunUnreadable(f"{run_dir}: no ground-states.jsonl and link.json (a `skylane demo` "
                        "run folder, --out or its run/)")  # fmt: skip


def rejudge(run_dir: Path, tick_s: float = 0.1) -> Judgement:
    folder = run_folder(run_dir)
    link = load_link(folder / "link.json")
    mon = Monitor({link.link_id: link})
    alerts: list[Alert] = []
    admitted: set[str] = set()
    tick = None
    n = 0
    t0 = 0.0
    with (folder / "ground-states.jsonl").open() as f:
        for lineno, line in enumerate(f, 1):
            try:
                row = json.loads(line)
                rx = float(row["rx_unix_s"])
                state = decode(json.dumps(row["state"]).encode())
            except (ValueError, KeyError, TypeError) as exc:
                if not line.endswith("\n"):  # the last line of a killed run: cut short
                    break
                raise RunUnreadable(f"{folder / 'ground-states.jsonl'}:{lineno}: {exc}") from None
            if tick is None:
                tick, t0 = rx, rx
            while rx >= tick:
                alerts += mon.tick(tick)
                tick += tick_s
            if state.vehicle not in admitted and state.link == link.link_id:
                mon.authorise(state.vehicle, link.link_id, rx)  # its slot: now
                admitted.add(state.vehicle)
            mon.ingest(state, rx)
            n += 1
    if tick is not None:
        alerts += mon.tick(tick)
    return Judgement(n, (tick - t0) if tick is not None else 0.0, tuple(alerts))
