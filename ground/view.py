"""The live terminal view of ``skylane ground``: links, vehicles, alerts (rich)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from .monitor import Snapshot


def _num(x: float, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _next_entry(events: Sequence[tuple[float, tuple[str, ...]]], now: float) -> str:
    if not events:
        return "-"
    t, vehicles = events[0]
    more = f" (+{len(events) - 1})" if len(events) > 1 else ""
    return f"+{t - now:.0f} s {','.join(vehicles)}{more}"


def render(
    snapshot: Snapshot,
    network: str,
    endpoints: str = "",
    entries: Mapping[str, Sequence[tuple[float, tuple[str, ...]]]] | None = None,
) -> RenderableType:
    """One frame of the view from a monitor snapshot (and the upcoming entry slots)."""
    title = f"skylane ground · {network}" + (f" · {endpoints}" if endpoints else "")
    links = Table(title=title, title_justify="left", expand=True)
    cols = ("link", "v", "vehicles", "min sep m", "speed m/s", "min wall m", "H", "next entry")
    for col in cols:
        links.add_column(col, justify="right" if col != "link" else "left")
    for m in snapshot.links:
        sep_style = "red" if m.min_separation_m < m.d_min_m else ""
        speed_bad = m.min_speed_mps < m.v_min_mps or m.max_speed_mps > m.v_max_mps
        links.add_row(
            m.link,
            str(m.version),
            str(len(m.vehicles)),
            Text(_num(m.min_separation_m), style=sep_style),
            Text(
                f"{_num(m.min_speed_mps)}..{_num(m.max_speed_mps)}",
                style="red" if speed_bad else "",
            ),
            _num(m.min_wall_distance_m),
            _num(m.hamiltonian, ".3g"),
            _next_entry((entries or {}).get(m.link, ()), snapshot.t_unix_s),
        )
    vehicles = Table(title="vehicles", title_justify="left", expand=True)
    for col in ("vehicle", "in link", "says", "state", "speed m/s", "age s", ""):
        vehicles.add_column(col)
    for v in snapshot.vehicles[:40]:
        flag = "STALE" if v.stale else ("" if v.authorised or not v.link else "ROGUE")
        vehicles.add_row(
            v.vehicle,
            v.link or "-",
            v.claimed_link or "-",
            v.executor_state,
            _num(v.speed_mps),
            _num(v.age_s, ".1f"),
            Text(flag, style="red"),
        )
    if len(snapshot.vehicles) > 40:
        vehicles.caption = f"... and {len(snapshot.vehicles) - 40} more"
    alerts = Table(title="alerts", title_justify="left", expand=True)
    alerts.add_column("time")
    alerts.add_column("kind")
    alerts.add_column("reason")
    for a in reversed(snapshot.recent_alerts[-10:]):
        stamp = time.strftime("%H:%M:%S", time.gmtime(a.t_unix_s))
        alerts.add_row(stamp, Text(a.kind, style="yellow"), a.reason)
    return Group(links, vehicles, alerts)
