"""Chaos in a demo through the transports: ``kill -9`` a part, then start it again.

A :class:`ChaosStep` names a part (``ground``, ``host<i>``, ``router``), the simulated time
at which it is killed with SIGKILL (no handler runs: what a crash or the OOM killer does) and
how long, in simulated seconds, it stays down before the same command starts it again. While a part
is down its beat slot is released (set to +inf), so that the SITL does not wait for a dead
process and the rest of the world flies on in real time x speed-up.

What a restarted part does: the ground resumes from ``RUN_DIR/ground.journal`` (issue 18
item 2); a host finds ``RUN_DIR/started.host<i>`` and resumes its groups: a vehicle already
admitted and inside the link is handed back to a new executor at once (issue 18 item 4), one
still upstream asks the ground again and gets its standing grant. The router (``skylane
demo --router``) is started again on the same endpoint; the ground's and the executors'
sessions dial it again by themselves (Zenoh's connect retry, ``skylane.demo.plan.ZENOH_RETRY``)
and the executors take the ground's liveliness token coming back as a ground that is back
(a late joiner's queries again); the router's session log (``RUN_DIR/router-events.jsonl``)
says when each session was back (:func:`sessions_back`).

:class:`Chaos` drives the steps from the orchestrator's loop and keeps the timeline (what
happened when, in simulated and wall seconds) for the report.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ChaosStep:
    """Kill ``part`` at simulated ``at_s`` and start it again ``down_s`` later."""

    part: str
    at_s: float
    down_s: float = 5.0


def parse_step(text: str) -> ChaosStep:
    """``PART@T`` or ``PART@T+DOWN`` (simulated seconds), e.g. ``ground@60+10``.

    Raises
    ------
    ValueError
        With a sentence naming what is wrong.
    """
    part, _, when = text.partition("@")
    at, _, down = when.partition("+")
    try:
        at_s, down_s = float(at), float(down) if down else 5.0
    except ValueError:
        raise ValueError(f"{text!r}: expected PART@T[+DOWN], e.g. ground@60+10") from None
    if not part or not math.isfinite(at_s) or not math.isfinite(down_s) or down_s < 0 or at_s < 0:
        raise ValueError(f"{text!r}: expected PART@T[+DOWN] with T, DOWN >= 0 simulated s")
    if part not in ("ground", "router") and not (part.startswith("host") and part[4:].isdigit()):
        raise ValueError(f"{text!r}: PART is ground, host<i> or router")
    return ChaosStep(part, at_s, down_s)


class Chaos:
    """Runs the steps against the orchestrator's children.

    Parameters
    ----------
    steps : sequence of ChaosStep
    procs : mapping name -> Popen (the orchestrator's, updated on restart)
    start : callable
        ``start(name)`` starts part ``name`` again with its usual arguments.
    release : callable
        ``release(name)`` frees the part's beat slot while it is down.
    run_dir : Path
    """

    def __init__(
        self,
        steps: Sequence[ChaosStep],
        procs: dict[str, Any],
        start: Callable[[str], None],
        release: Callable[[str], None],
        run_dir: Path,
    ) -> None:
        self.pending = sorted(steps, key=lambda s: s.at_s)
        self.procs = procs
        self._start = start
        self._release = release
        self.run_dir = run_dir
        self.down: dict[str, tuple[ChaosStep, float]] = {}  # part -> (step, restart at sim s)
        self.starting: dict[str, float] = {}  # part -> sim s of the restart, until ready
        self.timeline: list[dict[str, Any]] = []

    def dead(self, name: str) -> bool:
        """The part is down on purpose (its exit status is no failure)."""
        return name in self.down

    def _note(self, sim_s: float, wall_s: float, part: str, what: str, **more: Any) -> None:
        self.timeline.append(
            {"sim_s": round(sim_s, 3), "wall_s": round(wall_s, 3), "part": part, "event": what,
             **more, "wall_unix_s": round(time.time(), 3)}
        )  # fmt: skip

    def poll(self, sim_s: float, wall_s: float) -> None:
        """Kill, restart, and note readiness, as simulated time has come to ``sim_s``."""
        while self.pending and self.pending[0].at_s <= sim_s:
            step = self.pending.pop(0)
            proc = self.procs.get(step.part)
            if proc is None or proc.poll() is not None:
                self._note(sim_s, wall_s, step.part, "not running: nothing to kill")
                continue
            pid = proc.pid
            proc.send_signal(signal.SIGKILL)
            code = proc.wait()
            self._release(step.part)
            (self.run_dir / f"ready.{step.part}").unlink(missing_ok=True)
            self.down[step.part] = (step, step.at_s + step.down_s)
            self._note(sim_s, wall_s, step.part, "killed (SIGKILL)", pid=pid, exit_code=code)
        for part, (_step, restart_s) in list(self.down.items()):
            if sim_s >= restart_s:
                del self.down[part]
                self._start(part)
                self.starting[part] = sim_s
                self._note(sim_s, wall_s, part, "started again", pid=self.procs[part].pid)
        for part, since in list(self.starting.items()):
            if (self.run_dir / f"ready.{part}").exists():
                del self.starting[part]
                self._note(sim_s, wall_s, part, "ready", after_sim_s=round(sim_s - since, 3))

    def document(self) -> dict[str, Any]:
        return {"timeline": self.timeline, "wall_clock_unix_s": time.time()}


def sessions_back(
    router_events: Sequence[dict[str, Any]], timeline: Sequence[dict[str, Any]]
) -> list[dict[str, Any]]:
    """When, after each restart of the router, its sessions were back: one timeline entry
    per kind (``peer``: the ground and the hosts' admission clients; ``client``: the
    executors) at the first time the new router held as many of that kind as the killed
    one did. ``router_events`` are the router's ``{"sim_s", "wall_s", "pid", "event":
    "session opened|closed: KIND ZID"}`` lines; a kind never back is said so."""
    by_pid: dict[int, list[dict[str, Any]]] = {}
    for e in router_events:
        by_pid.setdefault(int(e["pid"]), []).append(e)

    def counts(events: Sequence[dict[str, Any]]) -> dict[str, int]:
        n: dict[str, int] = {}
        for e in events:
            what, _, rest = str(e["event"]).partition(": ")
            kind = rest.split(" ")[0]
            if what in ("session opened", "session closed") and kind:
                n[kind] = n.get(kind, 0) + (1 if what == "session opened" else -1)
        return n

    out: list[dict[str, Any]] = []
    kills = [c for c in timeline if c["part"] == "router" and c["event"].startswith("killed")]
    starts = [c for c in timeline if c["part"] == "router" and c["event"] == "started again"]
    for kill, start in zip(kills, starts, strict=False):
        before = counts(by_pid.get(int(kill["pid"]), []))
        after = by_pid.get(int(start["pid"]), [])
        for kind, wanted in sorted(before.items()):
            if wanted <= 0:
                continue
            back = next(
                (e for k, e in enumerate(after) if counts(after[: k + 1]).get(kind, 0) >= wanted),
                None,
            )
            entry: dict[str, Any] = {"part": "router", "sessions": f"{wanted} {kind}"}
            if back is None:
                out.append({"sim_s": start["sim_s"], "wall_s": start["wall_s"], **entry,
                            "event": f"{kind} sessions NOT all back"})  # fmt: skip
                continue
            after_s = round(back["sim_s"] - start["sim_s"], 3)
            out.append({"sim_s": back["sim_s"], "wall_s": back["wall_s"], **entry,
                        "event": f"{kind} sessions back",
                        "after_restart_sim_s": after_s})  # fmt: skip
    return out
