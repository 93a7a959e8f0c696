"""The monitor's alerts from its arrays: which vehicles break a check, in which words.

Pure helpers of :mod:`ground.monitor.core`: the C1-C3 checks as masks over the vehicles
inside links, the malfunction verdicts, the stale and rogue alerts. Each returns
:class:`~ground.alerts.Alert` objects (with a sort key where the tick interleaves them: link,
then the vehicle's checks before the link's malfunction alerts, the order the link-by-link
monitor raised them in).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from protocols import Link
from protocols.document.link import FloatArray
from protocols.document.link_table import LinkTable

from ..alerts import Alert
from .tracks import Verdicts
from .types import MonitorConfig

IntArray = np.ndarray[Any, np.dtype[np.intp]]
Keyed = tuple[tuple[int, int, int, int], Alert]

#: Geodesy round trips move numbers by ~1e-9; a vehicle exactly on a bound is not in breach.
TOL = 1e-6


def stale_alert(vehicle: str, link: str, now: float, age_s: float, limit_s: float) -> Alert:
    return Alert(
        "stale",
        vehicle,
        link,
        now,
        f"no state from {vehicle} for {age_s:.2f} s (limit {limit_s:g} s)",
        age_s,
        limit_s,
    )


def conditions(
    ids: Sequence[str],
    table: LinkTable,
    vids: Any,
    lk: IntArray,
    nn: FloatArray,
    other: IntArray,
    speed: FloatArray,
    min_wall: FloatArray,
    now: float,
) -> list[Keyed]:
    """C1-C3 alerts of the vehicles inside links (rows grouped by link, ``lk``)."""
    sep = nn < table.d_min_m[lk] - TOL
    fast_slow = ~((table.v_min_mps[lk] - TOL <= speed) & (speed <= table.v_max_mps[lk] + TOL))
    wall = min_wall < table.d_b_min_m[lk] - TOL
    out: list[Keyed] = []
    for k in np.flatnonzero(sep | fast_slow | wall):
        pos = int(lk[k])
        link = table.links[pos]
        lid, vid = ids[pos], vids[k]
        if sep[k]:
            d, o = float(nn[k]), vids[other[k]]
            reason = f"{vid} is {d:.2f} m from {o} in {lid} (d_min {link.d_min_m:g} m)"
            out.append(((pos, 0, int(k), 0), Alert("separation", vid, lid, now, reason, d,
                                                   link.d_min_m, o)))  # fmt: skip
        if fast_slow[k]:
            s = float(speed[k])
            reason = (
                f"{vid} flies {s:.2f} m/s in {lid} (allowed "
                f"[{link.v_min_mps:g}, {link.v_max_mps:g}] m/s)"
            )
            bound = link.v_min_mps if s < link.v_min_mps else link.v_max_mps
            out.append(((pos, 0, int(k), 1), Alert("speed", vid, lid, now, reason, s, bound)))
        if wall[k]:
            w = float(min_wall[k])
            reason = f"{vid} is {w:.2f} m from a wall of {lid} (d_b_min {link.d_b_min_m:g} m)"
            out.append(((pos, 0, int(k), 2), Alert("boundary", vid, lid, now, reason, w,
                                                   link.d_b_min_m)))  # fmt: skip
    return out


def malfunctions(
    ids: Sequence[str], vids: Any, lk: IntArray, at: IntArray, verdicts: Verdicts, now: float
) -> list[Keyed]:
    """Malfunction alerts of the sustained verdicts (``at``: each row's place among the
    vehicles inside links, for the order)."""
    out: list[Keyed] = []
    v = verdicts
    for k in np.flatnonzero(v.judged & v.sustained):
        pos, vid = int(lk[k]), vids[k]
        lid = ids[pos]
        reason = (
            f"{vid} does not follow the protocol of {lid}: over "
            f"{v.span_s[k]:.1f} s its velocity changed by {v.dv_mps[k]:.2f} "
            f"m/s where the law gives {v.explained_mps[k]:.2f} m/s (unexplained "
            f"{v.residual_mps2[k]:.2f} m/s^2, limit {v.limit_mps2[k]:.2f})"
        )
        alert = Alert(
            "malfunction",
            vid,
            lid,
            now,
            reason,
            float(v.residual_mps2[k]),
            float(v.limit_mps2[k]),
        )
        out.append(((pos, 1, int(at[k]), 0), alert))
    return out


def admitted(
    vid: str,
    lid: str,
    now: float,
    cfg: MonitorConfig,
    grants: Mapping[tuple[str, str], float],
    resumed: set[tuple[str, str]],
    prev: tuple[str, float] | None,
    links: Mapping[str, Link],
) -> Alert | None:
    """None if ``vid`` may be inside ``lid`` (its grant, the link it was authorised in, or a
    hand-over from it), else the rogue alert. ``prev``: the link it was last authorised
    inside and when."""
    ok = False
    slot = grants.get((vid, lid))
    early = slot is not None and now < slot - cfg.early_entry_tolerance_s
    late = slot is not None and now > slot + cfg.late_entry_tolerance_s
    if slot is not None and not early and (not late or (vid, lid) in resumed):
        ok = True
    if prev is not None and prev[0] == lid and now - prev[1] <= cfg.forget_after_s:
        ok = True  # seen again in the link it was authorised in (after a gap: stale)
    elif prev is not None and now - prev[1] <= cfg.handover_grace_s:
        prev_link = links.get(prev[0])
        if prev_link is not None and lid in prev_link.next_links:
            ok = True
    if ok:
        return None
    why = "without admission"
    if slot is not None and early:
        why = f"{slot - now:.1f} s before its slot"
    elif slot is not None and late:
        why = f"{now - slot:.1f} s after its slot (the grant expired)"
    return Alert("rogue", vid, lid, now, f"{vid} is inside {lid} {why}")
