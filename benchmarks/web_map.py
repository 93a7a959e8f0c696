"""The web map with a city's traffic: frame time in the browser at 1 000 aircraft, 5 Hz.

A synthetic ground (the demo network of examples/network-demo.json, N aircraft flying its
links at 12 m/s, every state fresh) is served by the real server (ground.web.server_io) and
drawn by the real page in Debian's headless Chromium (/usr/bin/chromium, driven by
Playwright). The page times itself: per pushed frame, ``applyMs`` (parse the columns,
update trails, panels) and ``drawMs`` (the plan view, side view and cross-section on canvas
2-D); the benchmark also records the interval between animation frames (``rafMs``: a long
frame shows there as jank). The baseline is the same page in the same run with no aircraft
(an empty frame: the network alone); the ratios are against it. Run:
``.venv/bin/python benchmarks/web_map.py [--aircraft 1000] [--seconds 10]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ground.network import load_network_file  # noqa: E402
from ground.web.address import WebAddress  # noqa: E402
from ground.web.frame import AIRCRAFT_COLUMNS, FRAME_SCHEMA  # noqa: E402
from ground.web.scene import build_scene  # noqa: E402
from ground.web.server_io import WebServer  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
STATES = ("WAITING", "ENTERING", "FOLLOWING", "FOLLOWING", "FOLLOWING", "TRANSITION", "FAILSAFE")


class Traffic:
    """N aircraft moving along the links' axes (local metres), as frames of the real format."""

    def __init__(self, n: int, seed: int = 0) -> None:
        network = load_network_file(ROOT / "examples" / "network-demo.json")
        self._scene = build_scene(network, c_star={lid: 8.5 for lid in network.links})
        self.links = self._scene["links"]
        rng = np.random.default_rng(seed)
        self.n = n
        self.link_of = rng.integers(0, len(self.links), n)
        self.s0 = rng.uniform(0.0, 1.0, n)
        self.lateral = rng.uniform(-18.0, 18.0, (n, 2))
        self.t0 = time.monotonic()
        self.seq = 0

    def scene(self) -> dict[str, Any]:
        return self._scene

    def frame(self) -> dict[str, Any]:
        self.seq += 1
        t = time.monotonic() - self.t0
        rows = []
        for k in range(self.n):
            lk = self.links[self.link_of[k]]
            R, o = np.array(lk["enu_from_link"]), np.array(lk["origin_enu_m"])
            length = max(p[0] for p in lk["side"]["tube"])
            x = (self.s0[k] * length + 12.0 * t) % length
            q = np.array([x, self.lateral[k, 0], self.lateral[k, 1]])
            pos, vel = R @ q + o, R @ np.array([12.0, 0.0, 0.0])
            rows.append([
                f"uav{k:04d}", round(pos[0], 2), round(pos[1], 2), round(pos[2], 2),
                round(vel[0], 2), round(vel[1], 2), round(vel[2], 2), STATES[k % len(STATES)],
                "GUIDED", lk["id"], 12.0, 25.0, 0.05, k % 97 == 0, True, True,
            ])  # fmt: skip
        return {
            "schema": FRAME_SCHEMA, "seq": self.seq, "t_unix_s": time.time(),
            "aircraft_columns": list(AIRCRAFT_COLUMNS), "aircraft": rows,
            "links": [{"id": lk["id"], "version": 1, "key_id": None, "count": 0, "h": 0.0,
                       "c_star": 8.5, "min_separation_m": None, "queue": 0, "waiting": 0,
                       "next_slot_unix_s": None, "next_slot_vehicles": []}
                      for lk in self.links],
            "alerts": [],
        }  # fmt: skip


def server_frame_ms(n: int, repeats: int = 20) -> list[float]:
    """The server's side: ground.web.frame.build_frame over n vehicles' states, ms each."""
    from ground.monitor import Snapshot, VehicleView
    from ground.web.frame import build_frame
    from protocols.document.frames import link_to_geodetic
    from protocols.wire.state import VehicleState

    network = load_network_file(ROOT / "examples" / "network-demo.json")
    links = list(network.links.values())
    rng = np.random.default_rng(1)
    states, views = {}, []
    for k in range(n):
        lk = links[k % len(links)]
        q = np.array([[rng.uniform(0, 800), rng.uniform(-18, 18), rng.uniform(-18, 18)]])
        lat, lon, alt = link_to_geodetic(q, lk)
        vid = f"uav{k:04d}"
        states[vid] = VehicleState(
            vehicle=vid, network=network.name, link=lk.link_id, state="FOLLOWING",
            mode="GUIDED", t_unix_s=1.8e9, lat_deg=float(lat[0]), lon_deg=float(lon[0]),
            alt_m=float(alt[0]), vel_ned_mps=(0.0, 12.0, 0.0), q_link_m=tuple(q[0]),
            p_link_mps=(12.0, 0.0, 0.0), seq=1,
        )  # fmt: skip
        views.append(VehicleView(vid, lk.link_id, lk.link_id, "FOLLOWING", 12.0, 0.05, False, True))
    snap = Snapshot(1.8e9, (), tuple(views), ())
    origin = links[0].origin
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        build_frame(snap, states, origin, c_star={})
        out.append(1e3 * (time.perf_counter() - t0))
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def measure(browser: Any, n: int, seconds: float, rate_hz: float) -> dict[str, list[float]]:
    traffic = Traffic(n)
    with WebServer(traffic, WebAddress("127.0.0.1", 0), rate_hz=rate_hz) as server:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(server.url)
        deadline = time.monotonic() + 60.0
        ready = f"window.skylane.aircraft.size === {n} && window.skylane.stats.frames > 3"
        while not page.evaluate(ready):  # (the page's policy forbids wait_for_function's eval)
            if time.monotonic() > deadline:
                raise SystemExit(f"the page did not show {n} aircraft within 60 s")
            time.sleep(0.05)
        page.evaluate(
            "() => { const s = window.skylane.stats; s.drawMs.length = 0; s.applyMs.length = 0;"
            " s.rafMs = []; let last = performance.now();"
            " const f = (now) => { s.rafMs.push(now - last); last = now;"
            " requestAnimationFrame(f); };"
            " requestAnimationFrame(f); }"
        )
        time.sleep(seconds)  # the page runs meanwhile: this is the measuring window
        stats: dict[str, list[float]] = page.evaluate(
            "({draw: window.skylane.stats.drawMs, apply: window.skylane.stats.applyMs,"
            " raf: window.skylane.stats.rafMs})"
        )
        page.close()
        if errors:
            raise SystemExit(f"console errors at {n} aircraft: {errors[:3]}")
    return stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--aircraft", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=5.0)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        base = measure(browser, 0, args.seconds, args.rate_hz)
        full = measure(browser, args.aircraft, args.seconds, args.rate_hz)
        browser.close()
    print(f"web map, {args.rate_hz:g} Hz frames, {args.seconds:g} s windows, headless Chromium "
          f"(canvas 2-D, software), this machine:")  # fmt: skip
    print(f"{'':28}{'p50 ms':>10}{'p95 ms':>10}{'max ms':>10}{'samples':>9}")
    rows = (("draw (plan + side + section)", "draw"), ("apply (parse, trails, panels)", "apply"),
            ("animation-frame interval", "raf"))  # fmt: skip
    for name, key in rows:
        print(name)
        for label, st in (("baseline (0 aircraft)", base), (f"{args.aircraft} aircraft", full)):
            v = st[key]
            print(f"  {label:26}{pct(v, 50):10.2f}{pct(v, 95):10.2f}"
                  f"{max(v, default=math.nan):10.2f}{len(v):9d}")  # fmt: skip
    srv0, srv = server_frame_ms(0), server_frame_ms(args.aircraft)
    print("server: build one frame (ground.web.frame)")
    for label, v in (("baseline (0 aircraft)", srv0), (f"{args.aircraft} aircraft", srv)):
        print(f"  {label:26}{pct(v, 50):10.2f}{pct(v, 95):10.2f}{max(v):10.2f}{len(v):9d}")
    frame_full = [a + d for a, d in zip(full["apply"], full["draw"], strict=False)]
    frame_base = [a + d for a, d in zip(base["apply"], base["draw"], strict=False)]
    p95_full, p95_base = pct(frame_full, 95), pct(frame_base, 95)
    print(
        f"frame time (apply + draw) p95: {p95_full:.2f} ms at {args.aircraft} aircraft, "
        f"{p95_base:.2f} ms empty: {p95_full / p95_base:.1f}x the baseline; "
        f"{100 * p95_full * args.rate_hz / 1000:.1f} % of the {1000 / args.rate_hz:.0f} ms "
        "between frames"
    )


if __name__ == "__main__":
    main()
