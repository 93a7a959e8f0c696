"""``skylane replay`` of a recorded demo run in headless Chromium: the page shows the aircraft
where the run's report (the SITL's truth) has them, and plays, pauses and seeks."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
import threading
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pymap3d
import pytest
from playwright.sync_api import expect

from protocols import load_link
from protocols.document.frames import link_to_geodetic
from tests.kit.waiting import wait_for
from tests.web.conftest import ROOT, Page, copy_screenshot

pytestmark = [pytest.mark.timeout(300), pytest.mark.xdist_group("web")]


def _png_1x1_transparent() -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 6, 0, 0, 0)  # 1x1, 8-bit RGBA
    pixels = zlib.compress(b"\x00" + bytes(4))  # filter 0, one pixel (0, 0, 0, 0)
    chunks = chunk(b"IHDR", header) + chunk(b"IDAT", pixels) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + chunks


#: the tiles are fetched and drawn, and change nothing in the picture (the README's)
PNG = _png_1x1_transparent()


class _Tiles(BaseHTTPRequestHandler):
    asked: ClassVar[list[str]] = []

    def do_GET(self) -> None:
        _Tiles.asked.append(self.path)
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(PNG)))
        self.end_headers()
        self.wfile.write(PNG)

    def log_message(self, *_args: object) -> None:
        pass


def _replay_url(proc: subprocess.Popen[bytes], log: Path) -> str:
    def url() -> str | None:
        if proc.poll() is not None:
            raise AssertionError(f"skylane replay exited: {log.read_text()[-2000:]}")
        m = re.search(r"web map on (http://\S+)", log.read_text(errors="replace"))
        return m.group(1) if m else None

    found: str = wait_for(url, 30, "skylane replay to print its URL")
    return found


def _shown(page: Page) -> dict[str, Any]:
    return page.js(  # type: ignore[no-any-return]
        "({t: window.skylane.frame.t_unix_s, t0: window.skylane.replay.t0,"
        " aircraft: [...window.skylane.aircraft.values()].map(a => ({id: a.id, x: a.x, y: a.y,"
        " z: a.z, vx: a.vx, vy: a.vy, vz: a.vz, age: a.age}))})"
    )


def test_the_replay_shows_the_report_positions_and_plays(
    chromium: Any, recorded_run: Any, tmp_path: Path
) -> None:
    report = recorded_run.wait()
    snaps = [s for s in report["snapshots"] if s["ids"]]
    link = load_link(ROOT / "examples" / "paper-link.json")  # the demo's default link
    log = tmp_path / "replay.log"
    tiles = ThreadingHTTPServer(("127.0.0.1", 0), _Tiles)
    threading.Thread(target=tiles.serve_forever, daemon=True).start()
    tile_url = f"http://127.0.0.1:{tiles.server_address[1]}/{{z}}/{{x}}/{{y}}.png"
    with log.open("wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "skylane", "replay", str(recorded_run.out),
             "--web", "127.0.0.1:0", "--tiles", tile_url],
            stderr=err, cwd=ROOT,
        )  # fmt: skip
    page = Page(chromium)
    try:
        page.page.goto(_replay_url(proc, log))
        wait_for(lambda: page.js("!!(window.skylane.replay && window.skylane.frame)"), 10,
                 "the recording loaded")  # fmt: skip
        o = page.js("window.skylane.scene.origin")
        end = page.js("window.skylane.replay.end")  # the last frame, s of the run
        snaps = [s for s in snaps if s["t_s"] <= end]
        assert len(snaps) >= 3, (end, report["snapshots"])
        chosen = [snaps[0], snaps[len(snaps) // 2], snaps[-1]]
        slider = page.page.locator("#slider")
        for snap in chosen:
            slider.fill(str(snap["t_s"]))
            wait_for(lambda s=snap: abs(page.js("window.skylane.replay.t") - s["t_s"]) < 0.11, 2,
                     f"the slider at {snap['t_s']} s")  # fmt: skip
            shown = _shown(page)
            by_id = {a["id"]: a for a in shown["aircraft"]}
            assert set(snap["ids"]) <= set(by_id), (snap["t_s"], snap["ids"], list(by_id))
            lat, lon, alt = link_to_geodetic(np.array(snap["q_m"]), link)
            e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o["lat_deg"], o["lon_deg"], o["alt_m"])
            truth = np.column_stack([e, n, u])
            t_truth = shown["t0"] + snap["t_s"]
            for k, vid in enumerate(snap["ids"]):
                a = by_id[vid]
                # the page shows the vehicle's last state; carried to the report's instant at
                # its own velocity it is where the SITL had it
                dt = t_truth - (shown["t"] - a["age"])
                assert -0.05 <= dt <= 1.0, (vid, dt)
                at = np.array([a["x"], a["y"], a["z"]]) + dt * np.array([a["vx"], a["vy"], a["vz"]])
                miss = float(np.linalg.norm(at - truth[k]))
                assert miss < 1.5, (snap["t_s"], vid, miss)
        # play at 8x from the start, pause: the slider moves, then stops
        slider.fill("0")
        page.page.select_option("#speed", "8")
        page.page.click("#play")
        wait_for(lambda: page.js("window.skylane.replay.t") > 2.0, 5, "the replay to play")
        page.page.click("#play")
        expect(page.page.locator("#play")).to_have_text("play")
        t_paused = page.js("window.skylane.replay.t")
        ticks = page.js("window.skylane.ticks")
        wait_for(lambda: page.js("window.skylane.ticks") > ticks + 10, 5, "10 animation frames")
        assert page.js("window.skylane.replay.t") == t_paused
        slider.fill(str(chosen[1]["t_s"]))
        wait_for(lambda: page.js("window.skylane.aircraft.size") > 0, 2, "aircraft at the seek")
        page.js(f"window.skylane.select('{chosen[1]['ids'][0]}', false)")
        png = tmp_path / "web-map.png"
        page.page.screenshot(path=str(png))
        assert png.stat().st_size > 20_000
        copy_screenshot(png)
        # the base map: tiles asked of the given server only, at a zoom of the view
        wait_for(lambda: _Tiles.asked, 5, "base-map tiles asked for")
        for path in _Tiles.asked:
            assert re.fullmatch(r"/(1?[0-9])/\d+/\d+\.png", path), path
        assert page.errors == []
        hosts = {r.split("/")[2].split(":")[0] for r in page.requests if r.startswith("http")}
        assert hosts == {"127.0.0.1"}, hosts
    finally:
        page.close()
        proc.terminate()
        proc.wait(10)
        tiles.shutdown()
