"""The capacity study of a link: certified (Prop. 3) and empirical (lockstep simulation).

Certified: for each entry period T the largest M with ``M kappa + M (M - 1) gamma <= c* (1 -
lambda / T)`` (protocols.control.entry.m_max), lambda estimated as ``skylane link check`` does
(protocols.control.lam.estimate_lambda, 64 trials, seed 0), kappa = 1/2 e^2 for an entry speed error
bound e (entrants inside the set A carry no wall energy) and gamma = 0 (entrants placed at
least r* apart carry no pair energy). M is also capped by the entry slots (pairwise >= r*
on the entrance face) and by ``max_group``.

Empirical: the fast path (skylane.capacity.fastpath.simulate_cells) flies each (M, T) cell for the
given duration: M entrants every T on distinct entrance slots with speed errors drawn up to e,
and reports safe or the first violation. The grid is searched per T upward in M (1, 2, 4, ...
up to max_group, then bisection between the last safe and the first unsafe M), skipping every
cell whose throughput cannot beat the best safe one found so far, one batch per round with
every pending T in it (split over worker processes). The best safe cell of each of the
``confirm_top`` best periods is re-run at half the time step; the empirical best is the best
cell that is safe at both steps.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from typing import Any

from protocols.control import entry, safety
from protocols.control.lam import estimate_lambda
from protocols.document.link import Link
from skylane.capacity.fastpath import CellResult, entrance_lattice, simulate_cells

PAPER_POINT = {"T_s": 20.0, "M": 2, "per_hour": 360.0}
LAMBDA_TRIALS = 64  # as `skylane link check` (its default)
LAMBDA_SEED = 0


def parse_periods(text: str) -> list[float]:
    """``"1:40"`` (integers 1..40), ``"0.5:2:0.25"`` (start:stop:step, stop included) or
    ``"5,10,20"``; periods in seconds, sorted, each > 0."""
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            start, stop = parts[0], parts[1]
            step = parts[2] if len(parts) == 3 else 1.0
            if step <= 0.0:
                raise ValueError
            n = math.floor((stop - start) / step + 1e-9) + 1
            out = [round(start + k * step, 9) for k in range(max(n, 0))]
        else:
            out = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"periods {text!r}: expected START:STOP[:STEP] or a,b,c (s)") from None
    if not out or min(out) <= 0.0:
        raise ValueError(f"periods {text!r}: need at least one period, all > 0 s")
    return sorted(set(out))


@dataclass(frozen=True)
class Certified:
    """Prop. 3 over the periods: lambda, kappa, gamma, c* and M_max per T."""

    lambda_s: float
    kappa: float
    gamma: float
    c_star: float
    slots: int
    rows: list[dict[str, float]]  # T_s, M, per_hour

    @property
    def best(self) -> dict[str, float]:
        """The row with the most sUAS/hour (the shortest T on ties; M = 0 if none)."""
        best = {"per_hour": 0.0, "M": 0, "T_s": float("nan")}
        for r in self.rows:
            if r["per_hour"] > best["per_hour"] + 1e-9:
                best = dict(r)
        return best


def certified(
    link: Link, periods_s: Sequence[float], *, entry_speed_error_mps: float, max_group: int
) -> Certified:
    """Certified capacity per period (see the module docstring)."""
    lam = estimate_lambda(link, trials=LAMBDA_TRIALS, seed=LAMBDA_SEED).max_s
    c_star = safety.safety_constants(link).c_star
    kappa, gamma = 0.5 * entry_speed_error_mps**2, 0.0
    slots = entrance_lattice(link)[0].shape[0]
    cap = min(slots, max_group)
    rows = []
    for t in periods_s:
        m = min(entry.m_max(kappa, gamma, c_star, lam, t), cap)
        rows.append({"T_s": t, "M": m, "per_hour": m * 3600.0 / t})
    return Certified(lam, kappa, gamma, c_star, slots, rows)


@dataclass
class _Search:
    """Search state of one period: largest verified safe M, smallest verified unsafe M."""

    period_s: float
    lo: int = 0
    hi: int = 0  # max_group + 1: no unsafe M seen
    pruned: bool = False
    cells: list[CellResult] = field(default_factory=list)

    def next_m(self, best_per_hour: float, max_group: int) -> int | None:
        if self.pruned or self.hi - self.lo <= 1:
            return None
        if (self.hi - 1) * 3600.0 / self.period_s <= best_per_hour + 1e-9:
            self.pruned = self.lo < self.hi - 1  # cannot beat the best: need not run
            return None
        m = min(max(2 * self.lo, 1), max_group) if self.hi > max_group else (self.lo + self.hi) // 2
        need = math.floor(best_per_hour * self.period_s / 3600.0 + 1e-9) + 1
        return max(m, need) if need < self.hi else None


@dataclass(frozen=True)
class Empirical:
    """Every simulated cell, the per-period search result and the best safe cells."""

    cells: list[CellResult]
    per_period: list[dict[str, Any]]
    best: CellResult | None
    confirm: list[dict[str, Any]]  # best safe cells at dt and at dt / 2
    wall_s: float


# --- worker pool: a batch of cells per worker, progress through a shared array -------------
_PROGRESS: Any = None


def _init_worker(progress: Any) -> None:
    global _PROGRESS
    _PROGRESS = progress


def _run_batch(slot: int, link: Link, cells: list[tuple[int, float]], kw: dict[str, Any]) -> Any:
    def report(frac: float) -> None:
        if _PROGRESS is not None:
            _PROGRESS[slot] = frac

    return simulate_cells(link, cells, progress=report, **kw)


def _split(cells: list[tuple[int, float]], workers: int) -> list[list[tuple[int, float]]]:
    """Deterministic greedy split by cost (vehicles in the link ~ M / T)."""
    parts: list[list[tuple[int, float]]] = [[] for _ in range(workers)]
    load = [0.0] * workers
    for c in sorted(cells, key=lambda c: (-c[0] / c[1], c[1], c[0])):
        k = load.index(min(load))
        parts[k].append(c)
        load[k] += c[0] / c[1] + 1.0
    return [p for p in parts if p]


def run_cells(
    link: Link,
    cells: list[tuple[int, float]],
    *,
    workers: int,
    on_progress: Callable[[float], None] | None = None,
    **kw: Any,
) -> list[CellResult]:
    """Simulate ``cells`` split over ``workers`` processes (1: in this process)."""
    if workers <= 1 or len(cells) <= 1:
        return simulate_cells(link, cells, progress=on_progress, **kw)
    parts = _split(cells, workers)
    ctx = mp.get_context("fork")
    progress = ctx.Array("d", len(parts), lock=False)
    with ProcessPoolExecutor(
        len(parts), mp_context=ctx, initializer=_init_worker, initargs=(progress,)
    ) as pool:
        futs: list[Future[Any]] = [
            pool.submit(_run_batch, k, link, part, kw) for k, part in enumerate(parts)
        ]
        pending = set(futs)
        while pending:
            _, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            if on_progress is not None:
                on_progress(sum(progress[:]) / len(parts))
        done = {
            c: r
            for part, f in zip(parts, futs, strict=True)
            for c, r in zip(part, f.result(), strict=True)
        }
    return [done[c] for c in cells]


def empirical(
    link: Link,
    periods_s: Sequence[float],
    *,
    max_group: int,
    entry_speed_error_mps: float,
    duration_s: float,
    dt_s: float,
    seed: int,
    workers: int = 2,
    confirm_top: int = 2,
    on_round: Callable[[str, float], None] | None = None,
) -> Empirical:
    """The pruned search over the (M, T) grid, then the half-step confirmation."""
    start = time.perf_counter()
    slots = entrance_lattice(link)[0].shape[0]
    top = min(max_group, slots)
    searches = [_Search(t, hi=top + 1) for t in periods_s]
    kw = {
        "duration_s": duration_s,
        "dt_s": dt_s,
        "entry_speed_error_mps": entry_speed_error_mps,
        "seed": seed,
    }
    best: CellResult | None = None
    all_cells: list[CellResult] = []
    rnd = 0
    while True:
        best_rate = best.per_hour if best is not None else 0.0
        todo = [(m, s) for s in searches if (m := s.next_m(best_rate, top)) is not None]
        if not todo:
            break
        rnd += 1
        cells = [(m, s.period_s) for m, s in todo]
        results = run_cells(
            link, cells, workers=workers, on_progress=_labelled(on_round, rnd, len(cells)), **kw
        )
        for (m, s), r in zip(todo, results, strict=True):
            s.cells.append(r)
            all_cells.append(r)
            if r.safe:
                s.lo = max(s.lo, m)
                if best is None or r.per_hour > best.per_hour + 1e-9:
                    best = r
            else:
                s.hi = min(s.hi, m)
    per_period = [
        {
            "T_s": s.period_s,
            "M_safe": s.lo,
            "per_hour_safe": s.lo * 3600.0 / s.period_s,
            "M_first_unsafe": s.hi if s.hi <= top else None,
            "pruned": s.pruned,
        }
        for s in searches
    ]
    confirm = _confirm(link, all_cells, confirm_top, workers, kw, on_round)
    confirmed = [c for c in confirm if c["half_dt"]["safe"]]
    best_confirmed = None
    if confirmed:
        key = max(confirmed, key=lambda c: c["dt"]["per_hour"])
        best_confirmed = next(
            r for r in all_cells if r.m == key["dt"]["m"] and r.period_s == key["dt"]["period_s"]
        )
    return Empirical(all_cells, per_period, best_confirmed, confirm, time.perf_counter() - start)


def _labelled(
    on_round: Callable[[str, float], None] | None, rnd: int, n: int
) -> Callable[[float], None] | None:
    if on_round is None:
        return None
    label = f"round {rnd}: {n} cells"
    return lambda frac: on_round(label, frac)


def _confirm(
    link: Link,
    cells: list[CellResult],
    top: int,
    workers: int,
    kw: dict[str, Any],
    on_round: Callable[[str, float], None] | None,
) -> list[dict[str, Any]]:
    # the best safe cell of each period, best periods first: top cells with distinct T
    ranked = sorted((c for c in cells if c.safe), key=lambda c: (-c.per_hour, c.period_s))
    safe: list[CellResult] = []
    for c in ranked:
        if len(safe) < top and all(c.period_s != s.period_s for s in safe):
            safe.append(c)
    if not safe:
        return []
    half = dict(kw, dt_s=kw["dt_s"] / 2.0)
    label = f"half-step check: {len(safe)} cells"
    again = run_cells(
        link,
        [(c.m, c.period_s) for c in safe],
        workers=workers,
        on_progress=(lambda f: on_round(label, f)) if on_round else None,
        **half,
    )
    return [{"dt": cell_json(a), "half_dt": cell_json(b)} for a, b in zip(safe, again, strict=True)]


def cell_json(c: CellResult) -> dict[str, Any]:
    """A cell as a JSON-ready dict (with safe and per_hour)."""
    d = asdict(c)
    d["safe"] = c.safe
    d["per_hour"] = c.per_hour
    return d
