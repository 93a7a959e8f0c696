"""What a client saw of one autopilot in one scenario, and the comparison of two of them.

Pure (no I/O, no clock): :mod:`tests.conformance.client_io` fills a :class:`Transcript` as
frames arrive; :func:`compare` holds the transcript of the emulation against the real
firmware's, recorded in the same test run, and returns one :class:`Divergence` per
difference, each naming the scenario, the item and how it differs. Times are the
autopilot's own (``time_boot_ms``, simulated seconds), so the speed factor drops out.

What is compared, and how strictly:

- ``acks``: the COMMAND_ACK result of each labelled step, exactly, in order;
- ``modes`` and ``armed``: the sequences of distinct HEARTBEAT modes and armed states,
  exactly (repeats collapsed);
- ``params``: the outcome of each labelled read or write, exactly;
- ``health``: which flags ever become true, and the order in which they first do (flags
  first true within ``tolerance.health_tie_s`` of each other count as simultaneous);
- ``steps``: free-form outcomes of labelled steps (e.g. "GUIDED refused while BOOT"),
  exactly;
- message rates over the scenario's measured window (messages per simulated second):
  every message the real firmware sends at >= ``tolerance.min_rate_hz`` must arrive from
  the emulation within ``tolerance.rate_ratio`` of the real rate (or the per-message
  override), and the emulation must not stream a message the real firmware never sends.
  Known, documented simplifications are passed in as ``tolerance.allowed``: a mapping of
  item -> reason, which turns that item's divergence into a note.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field


@dataclass
class MessageStats:
    """How often one message kind arrived inside the measured window (simulated seconds)."""

    count: int = 0
    first_s: float = float("nan")
    last_s: float = float("nan")


@dataclass
class Transcript:
    """The observable answers of one autopilot to one scenario."""

    scenario: str
    target: str  # "real" | "emulated"
    messages: dict[str, MessageStats] = field(default_factory=dict)
    window_s: tuple[float, float] | None = None  # the measured window, simulated s
    acks: list[tuple[str, str]] = field(default_factory=list)  # (step label, result name)
    modes: list[str] = field(default_factory=list)
    armed: list[bool] = field(default_factory=list)
    health: dict[str, float] = field(default_factory=dict)  # flag -> first time true (s)
    params: dict[str, str] = field(default_factory=dict)  # label -> outcome
    steps: dict[str, str] = field(default_factory=dict)  # label -> outcome

    # -------------------------------------------------------------- filled as frames arrive
    def saw(self, msg_type: str, t_s: float) -> None:
        """One ``msg_type`` frame at autopilot time ``t_s`` (counted inside the window)."""
        if self.window_s is None or not self.window_s[0] <= t_s <= self.window_s[1]:
            return
        st = self.messages.setdefault(msg_type, MessageStats())
        if st.count == 0:
            st.first_s = t_s
        st.count += 1
        st.last_s = t_s

    def mode_is(self, name: str) -> None:
        if not self.modes or self.modes[-1] != name:
            self.modes.append(name)

    def armed_is(self, armed: bool) -> None:
        if not self.armed or self.armed[-1] != armed:
            self.armed.append(armed)

    def flags_are(self, flags: Iterable[str], t_s: float) -> None:
        for name in flags:
            self.health.setdefault(name, t_s)

    def rate_hz(self, msg_type: str) -> float:
        """Messages per simulated second over the window (0 if none arrived)."""
        st = self.messages.get(msg_type)
        if st is None or self.window_s is None:
            return 0.0
        span = self.window_s[1] - self.window_s[0]
        return st.count / span if span > 0 else 0.0


@dataclass(frozen=True)
class Tolerance:
    """How far the emulation may differ and still conform."""

    rate_ratio: tuple[float, float] = (0.5, 2.0)
    rate_overrides: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    min_rate_hz: float = 0.2  # slower messages are checked for presence only
    health_tie_s: float = 1.0
    compare_health: bool = True  # False where the client cannot see the boot from its start
    ignore_messages: frozenset[str] = frozenset()  # never compared
    # only these message kinds are compared (None: all); the real firmwares send dozens the
    # emulation does not implement, and no common client needs (docs/sitl.md lists them)
    compared_messages: frozenset[str] | None = None
    # "scenario: item" or "item" -> the documented reason
    allowed: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Divergence:
    """One difference: where (scenario, item) and what (real vs emulated)."""

    scenario: str
    item: str
    difference: str
    allowed: str = ""  # the documented reason, when this divergence is on purpose

    def __str__(self) -> str:
        note = f" (allowed: {self.allowed})" if self.allowed else ""
        return f"{self.scenario}: {self.item}: {self.difference}{note}"


def _seq(items: Iterable[object]) -> str:
    return " -> ".join(str(i) for i in items) or "(none)"


def _health_order(health: Mapping[str, float], tie_s: float) -> list[frozenset[str]]:
    """Flags grouped by when they first became true (groups closer than ``tie_s`` merge)."""
    groups: list[tuple[float, set[str]]] = []
    for name, t in sorted(health.items(), key=lambda kv: kv[1]):
        if groups and t - groups[-1][0] <= tie_s:
            groups[-1][1].add(name)
        else:
            groups.append((t, {name}))
    return [frozenset(g) for _, g in groups]


def _order_conflicts(real: list[frozenset[str]], emu: list[frozenset[str]]) -> list[str]:
    """Pairs of flags that became true in opposite orders."""
    rank_r = {f: k for k, g in enumerate(real) for f in g}
    rank_e = {f: k for k, g in enumerate(emu) for f in g}
    common = sorted(set(rank_r) & set(rank_e))
    out = []
    for a in common:
        for b in common:
            if rank_r[a] < rank_r[b] and rank_e[a] > rank_e[b]:
                out.append(f"{a} before {b} on the real firmware, after it in the emulation")
    return out


def _rates(real: Transcript, emu: Transcript, tol: Tolerance) -> list[tuple[str, str]]:
    out = []
    names = (set(real.messages) | set(emu.messages)) - tol.ignore_messages
    if tol.compared_messages is not None:
        names &= tol.compared_messages
    for name in sorted(names):
        r, e = real.rate_hz(name), emu.rate_hz(name)
        if r == 0.0:
            what = f"sent by the emulation at {e:.2f} Hz, never by the real firmware"
            out.append((f"message {name}", what))
            continue
        if e == 0.0:
            what = f"sent by the real firmware at {r:.2f} Hz, never by the emulation"
            out.append((f"message {name}", what))
            continue
        if r < tol.min_rate_hz and e < tol.min_rate_hz:
            continue
        lo, hi = tol.rate_overrides.get(name, tol.rate_ratio)
        if not lo <= e / r <= hi:
            out.append(
                (
                    f"rate of {name}",
                    f"real {r:.2f} Hz, emulated {e:.2f} Hz"
                    f" (ratio {e / r:.2f}, allowed {lo:g}-{hi:g})",
                )
            )
    return out


def _keyed(kind: str, real: Mapping[str, str], emu: Mapping[str, str]) -> list[tuple[str, str]]:
    out = []
    for label in sorted(set(real) | set(emu)):
        r, e = real.get(label, "(not reached)"), emu.get(label, "(not reached)")
        if r != e:
            out.append((f"{kind} {label}", f"real {r!r}, emulated {e!r}"))
    return out


def compare(real: Transcript, emu: Transcript, tol: Tolerance | None = None) -> list[Divergence]:
    """Every difference between ``emu`` and ``real`` (empty: the emulation conforms).

    Divergences whose item is in ``tol.allowed`` carry its reason in ``allowed``;
    :func:`unexplained` filters them out.
    """
    tol = tol or Tolerance()
    found: list[tuple[str, str]] = []
    if len(real.acks) != len(emu.acks) or real.acks != emu.acks:
        n = max(len(real.acks), len(emu.acks))
        for k in range(n):
            r = real.acks[k] if k < len(real.acks) else ("(none)", "(none)")
            e = emu.acks[k] if k < len(emu.acks) else ("(none)", "(none)")
            if r != e:
                label = r[0] if r[0] != "(none)" else e[0]
                found.append((f"COMMAND_ACK of {label}", f"real {r[1]}, emulated {e[1]}"))
    if real.modes != emu.modes:
        found.append(("mode sequence", f"real {_seq(real.modes)}; emulated {_seq(emu.modes)}"))
    if real.armed != emu.armed:
        found.append(("armed sequence", f"real {_seq(real.armed)}; emulated {_seq(emu.armed)}"))
    found += _keyed("param", real.params, emu.params)
    found += _keyed("step", real.steps, emu.steps)
    for flag in sorted(set(real.health) ^ set(emu.health)) if tol.compare_health else []:
        where = "real firmware" if flag in real.health else "emulation"
        found.append((f"health {flag}", f"becomes true only on the {where}"))
    orders = (_health_order(t.health, tol.health_tie_s) for t in (real, emu))
    for conflict in _order_conflicts(*orders) if tol.compare_health else []:
        found.append(("health order", conflict))
    if real.window_s is not None and emu.window_s is not None:
        found += _rates(real, emu, tol)
    scenario = real.scenario if real.scenario == emu.scenario else f"{real.scenario}/{emu.scenario}"

    def reason(item: str) -> str:
        return tol.allowed.get(f"{scenario}: {item}", tol.allowed.get(item, ""))

    return [Divergence(scenario, item, diff, reason(item)) for item, diff in found]


def unexplained(divergences: Iterable[Divergence]) -> list[Divergence]:
    """The divergences not documented as simplifications."""
    return [d for d in divergences if not d.allowed]
