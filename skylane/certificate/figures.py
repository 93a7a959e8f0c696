"""The certificate's drawings as SVG text (matplotlib, Agg): tube and set A, lambda, capacity.

Every figure is returned as one ``<svg>`` string, inlined by the HTML page and written beside
the Markdown twin. The output is a function of the input alone (fixed hash salt, no date in
the metadata), so a certificate regenerated from the same analysis has the same bytes.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from protocols.document.frames import link_to_link
from protocols.document.link import Link
from skylane.capacity.fastpath import entrance_lattice

from . import sections
from .model import JunctionRow, LinkSection

PAPER_POINT = (20.0, 360.0)  # Table 1: T = 20 s, M = 2 -> 360 sUAS/hour
_RC = {
    "svg.hashsalt": "skylane-certificate",
    "svg.fonttype": "none",
    "font.size": 9.0,
    "axes.titlesize": 10.0,
}
_MARKERS = ("o", "s", "^", "D", "v", "P")
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


@contextmanager
def _figure(
    width_in: float, height_in: float, ncols: int = 1, widths: Sequence[float] | None = None
) -> Iterator[tuple[Any, Any]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(_RC):
        kw = {} if widths is None else {"gridspec_kw": {"width_ratios": list(widths)}}
        fig, axes = plt.subplots(1, ncols, figsize=(width_in, height_in), **kw)
        try:
            yield fig, axes
        finally:
            plt.close(fig)


def _svg(fig: Any) -> str:
    buf = io.StringIO()
    fig.tight_layout()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    return text[text.index("<svg") :]  # the page inlines it: no XML prolog or doctype


def _poly(ax: Any, pts: np.ndarray, **kw: Any) -> None:
    if len(pts):
        closed = np.vstack((pts, pts[:1]))
        ax.fill(closed[:, 0], closed[:, 1], **kw)


def tube(section: LinkSection) -> str:
    """Cross-section and plan of the tube and its set A, with the entry slots and v_hat."""
    link = section.link
    cross, plan = sections.views(link)
    with _figure(10.0, 3.6, ncols=2, widths=(1.0, 2.2)) as (fig, (ax1, ax2)):
        for ax, view in ((ax1, cross), (ax2, plan)):
            t, a = sections.tube_and_A(link, view)
            _poly(ax, t, facecolor="#eeeeee", edgecolor="black", lw=1.2, label="tube (walls)")
            _poly(ax, a, facecolor="#cfe3f7", edgecolor="tab:blue", lw=1.0, ls="--",
                  label=f"set A (d_hat_b = {link.d_hat_b_m:g} m inside)")  # fmt: skip
            ax.set_xlabel(view.axis_labels[0])
            ax.set_ylabel(view.axis_labels[1])
            if view is cross:  # the plan of a long tube drawn to scale would be a line
                ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, alpha=0.3)
        slots = cross.to_plane(entrance_lattice(link)[0])
        spacing = f"{len(slots)} entry slots (>= r* = {link.r_star_m:.2f} m apart)"
        ax1.plot(slots[:, 0], slots[:, 1], ".", color="tab:red", ms=4, label=spacing)
        ax1.set_title(f"{link.link_id}: cross-section across v_hat")
        ax2.set_title(f"{link.link_id}: plan at the height of A's centre (x, y not to scale)")
        e = link.v_hat_mps / link.speed_hat_mps
        start = plan.to_plane(plan.centre_m[None, :])[0]
        tip = plan.to_plane((plan.centre_m + 0.25 * _span(plan, link) * e)[None, :])[0]
        ax2.annotate("", xy=tip, xytext=start, arrowprops={"arrowstyle": "->", "color": "black"})
        ax2.text(*tip, f" v_hat {link.speed_hat_mps:g} m/s", va="center")
        ax1.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, frameon=False)
        return _svg(fig)


def _span(view: sections.View, link: Link) -> float:
    t, _ = sections.tube_and_A(link, view)
    return float(np.ptp(t[:, 0])) if len(t) else 100.0


def lambda_histogram(section: LinkSection) -> str:
    """Every lambda trial of each analysed loop, with the max used and the closed form."""
    lam = section.lam
    entries = 2 + sum(1 + bool(a.lambda_trials_s) for a in section.airframes)
    with _figure(7.2, 3.2 + 0.16 * math.ceil(entries / 2)) as (fig, ax):
        rows = [(k, a) for k, a in enumerate(section.airframes) if a.lambda_trials_s]
        values = np.concatenate([np.asarray(a.lambda_trials_s) for _, a in rows]) if rows else []
        marks = [a.lambda_s for a in section.airframes] + list(values)
        spread = max(marks) / max(min(marks), 1e-9) if marks else 1.0
        log_x = spread > 8.0  # a lagging loop's lambda next to the paper's: log x keeps both
        if not len(values):
            bins: Any = 10
        elif log_x:
            bins = np.geomspace(min(values), max(values) * 1.0001, 13)
        else:
            bins = np.histogram_bin_edges(values, bins=24)
        for k, row in enumerate(section.airframes):
            colour = _COLOURS[k % len(_COLOURS)]
            if row.lambda_trials_s:
                ax.hist(row.lambda_trials_s, bins=bins, alpha=0.55, color=colour,
                        label=f"{row.name}: {len(row.lambda_trials_s)} trials")  # fmt: skip
                ax.axvline(row.lambda_s, color=colour, lw=1.5,
                           label=f"lambda used = {row.lambda_s:.3f} s (max)")  # fmt: skip
            else:  # an analysis that kept only its max: a line
                ax.axvline(row.lambda_s, color=colour, lw=1.5, ls="-.",
                           label=f"{row.name}: lambda = {row.lambda_s:.3f} s (max)")  # fmt: skip
        if log_x:
            from matplotlib.ticker import LogLocator, ScalarFormatter

            ax.set_xscale("log")
            ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(ScalarFormatter())
            ax.xaxis.set_minor_formatter("")
        ax.axvline(
            lam.p90_s,
            color="black",
            ls=":",
            lw=1.0,
            label=f"p90 {lam.p90_s:.3f} s (double integrator)",
        )
        one = 1.0 / (2.0 * section.link.K_per_s * np.e)
        ax.axvline(one, color="grey", ls="--", lw=1.0,
                   label=f"one vehicle, no potentials: 1/(2Ke) = {one:.3f} s")  # fmt: skip
        ax.set_xlabel("trial's max over t of (t - t0) H(t) / H(t0)  (s)")
        ax.set_ylabel("trials")
        ax.set_title(f"{section.link.link_id}: lambda of Prop. 1, by simulation")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  frameon=False)  # fmt: skip
        ax.grid(True, alpha=0.3)
        return _svg(fig)


def capacity(section: LinkSection) -> str:
    """Certified (Prop. 3) and empirical (simulated) sUAS/hour against T, per loop."""
    entries = 2 + sum((r.certified is not None) + 2 * (r.empirical is not None)
                      for r in section.airframes)  # fmt: skip
    with _figure(7.2, 3.6 + 0.16 * math.ceil(entries / 2)) as (fig, ax):
        for k, row in enumerate(section.airframes):
            colour = _COLOURS[k % len(_COLOURS)]
            marker = _MARKERS[k % len(_MARKERS)]  # loops with equal rates stay apart
            if row.certified is not None:
                ys = [y if y > 0 else np.nan for y in row.certified.per_hour]
                ax.plot(row.certified.periods_s, ys, "-", color=colour, lw=1.4,
                        label=f"{row.name}: certified")  # fmt: skip
            if row.empirical is not None:
                cur = row.empirical
                resolved = cur.resolved or (True,) * len(cur.periods_s)
                pts = [(t, y, r) for t, y, r in zip(cur.periods_s, cur.per_hour, resolved,
                                                    strict=True) if y > 0]  # fmt: skip
                full = [(t, y) for t, y, r in pts if r]
                low = [(t, y) for t, y, r in pts if not r]
                if full:
                    ax.plot(*zip(*full, strict=True), marker, ls="none", color=colour, ms=4,
                            label=f"{row.name}: empirical, largest safe M")  # fmt: skip
                if low:
                    ax.plot(*zip(*low, strict=True), marker, ls="none", mfc="none", color=colour,
                            ms=4,
                            label=f"{row.name}: empirical, safe (search pruned)")  # fmt: skip
        ax.plot(*PAPER_POINT, "*", ms=12, color="black", label="paper, Table 1 (T = 20 s)")
        ax.axvline(section.link.entry_period_s, color="grey", ls=":", lw=1.0,
                   label=f"this protocol's T = {section.link.entry_period_s:g} s")  # fmt: skip
        ax.set_yscale("log")
        ax.set_xlabel("entry period T (s)")
        ax.set_ylabel("sUAS per hour")
        ax.set_title(f"{section.link.link_id}: capacity")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  frameon=False)  # fmt: skip
        return _svg(fig)


def network_plan(links: Sequence[Link], junctions: Sequence[JunctionRow]) -> str:
    """Every link's tube and set A in plan, in the first link's frame, junctions marked."""
    base = links[0]
    by_id = {lk.link_id: lk for lk in links}
    with _figure(7.5, 5.5) as (fig, ax):
        centres: dict[str, np.ndarray] = {}
        for k, link in enumerate(links):
            _, plan = sections.views(link)
            t, a = sections.tube_and_A(link, plan)
            for pts, kw in (
                (t, {"facecolor": "#eeeeee", "edgecolor": "black", "lw": 0.8}),
                (a, {"facecolor": "#cfe3f7", "edgecolor": "tab:blue", "lw": 0.6}),
            ):
                if len(pts):
                    q = plan.centre_m + pts[:, :1] * plan.u1 + pts[:, 1:] * plan.u2
                    _poly(ax, link_to_link(q, link, base)[:, :2], **kw)
            mid = np.mean(t, axis=0) if len(t) else np.zeros(2)
            q_mid = plan.centre_m + mid[0] * plan.u1 + mid[1] * plan.u2
            centres[link.link_id] = link_to_link(q_mid[None, :], link, base)[0, :2]
            ax.text(*centres[link.link_id], link.link_id, ha="center", va="center",
                    fontsize=8, color=_COLOURS[k % len(_COLOURS)], weight="bold")  # fmt: skip
        for j in junctions:
            if j.upstream in by_id and j.downstream in by_id:
                ok = not j.verdict.startswith("needs")
                ax.annotate("", xy=centres[j.downstream], xytext=centres[j.upstream],
                            arrowprops={"arrowstyle": "->", "lw": 0.8,
                                        "color": "tab:green" if ok else "tab:red"})  # fmt: skip
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"x, {base.link_id}'s frame (m)")
        ax.set_ylabel(f"y, {base.link_id}'s frame (m)")
        ax.set_title("network plan: tubes (grey), sets A (blue), junctions (green: ok, red: ramp)")
        ax.grid(True, alpha=0.3)
        return _svg(fig)
