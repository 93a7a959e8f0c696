"""The web map in headless Chromium against a real ground fed by SITL aircraft and their
executors over Zenoh (one fixture for the module: ``conftest.live``). The tests run in file
order: the stale one stops an executor, the last one restarts the ground."""

from __future__ import annotations

import json
import math
import time
import urllib.error
import urllib.request
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pymap3d
import pytest

from protocols import load_link
from tests.kit.waiting import wait_for
from tests.web.conftest import TOKEN, Live

pytestmark = [pytest.mark.timeout(120), pytest.mark.xdist_group("web")]


def _aircraft(live: Live) -> dict[str, dict[str, Any]]:
    rows = live.page.js(
        "[...window.skylane.aircraft.values()].map(a => ({id: a.id, x: a.x, y: a.y, z: a.z,"
        " state: a.state, stale: a.stale, first: a.firstSeenMs, link: a.link}))"
    )
    return {r["id"]: r for r in rows}


def _status(url: str, method: str = "GET", headers: dict[str, str] | None = None) -> int:
    req = urllib.request.Request(url, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return int(r.status)
    except urllib.error.HTTPError as e:
        return int(e.code)


def test_the_page_loads_without_error_and_draws_every_link(live: Live) -> None:
    from ground.network import load_network_file

    network = load_network_file(live.ground.network)
    p = live.page
    wait_for(lambda: p.js("window.skylane.drawnLinks.length") > 0, 5, "a first drawing")
    assert sorted(p.js("window.skylane.drawnLinks")) == sorted(network.links)
    assert sorted(p.js("window.skylane.scene.links.map(l => l.id)")) == sorted(network.links)
    # the tube's fill is on the canvas where the scene says the link is
    centre = p.js(
        "(() => { const l = window.skylane.scene.links[0]; const n = l.tube.length;"
        " const c = l.tube.reduce((s, q) => [s[0] + q[0] / n, s[1] + q[1] / n], [0, 0]);"
        " return window.skylane.toScreen(c[0], c[1] + 15); })()"
    )
    rgb = p.js(
        "([x, y]) => { const c = document.getElementById('plan');"
        " const r = c.getBoundingClientRect();"
        " const k = c.width / r.width; return [...c.getContext('2d').getImageData("
        "Math.round((x - r.left) * k), Math.round((y - r.top) * k), 1, 1).data].slice(0, 3); }",
        centre,
    )
    assert rgb != [0x11, 0x15, 0x1B], "the link's centre is background"
    rows = p.js("document.querySelectorAll('#links tbody tr').length")
    assert rows == len(network.links)
    assert p.errors == []


def test_aircraft_appear_within_1_s_of_their_first_state_and_move(live: Live) -> None:
    if live.fleet.error is not None:
        raise live.fleet.error
    for v in live.fleet.vehicles:
        wait_for(lambda v=v: v in _aircraft(live), 30, f"{v} on the page")
        # the test's own subscriber may hear the first state a little after the ground did
        first_state = wait_for(lambda v=v: live.wire.first_state_s(v), 10, f"{v} on the wire")
        shown = _aircraft(live)[v]["first"] / 1000.0
        assert shown - first_state < 1.0, (v, shown - first_state)
    # it moves with its states: the page's position is that of a state it was sent
    link = load_link(live.ground.network)
    o = link.origin
    seen = []
    for _ in range(3):
        before = live.page.js("window.skylane.stats.frames")
        wait_for(lambda b=before: live.page.js("window.skylane.stats.frames") > b + 2, 5, "frames")
        a = _aircraft(live)["uav1"]
        seen.append((a["x"], a["y"], a["z"]))
    assert math.dist(seen[0][:2], seen[-1][:2]) > 2.0, seen  # 10 m/s over > 0.4 s
    with live.wire.lock:
        mine = [s for _, s in live.wire.states if s["vehicle"] == "uav1"]
    lat, lon, alt = (np.array([s[k] for s in mine]) for k in ("lat_deg", "lon_deg", "alt_m"))
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    wire_pos = np.column_stack([e, n, u])
    for x, y, z in seen:
        assert np.min(np.linalg.norm(wire_pos - [x, y, z], axis=1)) < 0.05


def test_an_alert_is_shown_within_1_s_and_clicking_it_selects_the_aircraft(live: Live) -> None:
    # the executors fly in without admission: the monitor calls them rogues
    def rogue() -> Any:
        with live.wire.lock:
            return next((x for x in live.wire.alerts if x[1]["kind"] == "rogue"), None)

    rx_s, alert = wait_for(rogue, 30, "a rogue alert on the wire")
    vehicle = alert["vehicle"]
    key = f"{alert['t_unix_s']}|rogue|{vehicle}"
    p = live.page
    wait_for(
        lambda: p.js(
            f"window.skylane.alerts.some(a => a.kind === 'rogue' && a.vehicle === '{vehicle}')"
        ),
        5,
        "the alert on the page",
    )
    shown_s = (
        p.js(
            f"window.skylane.alerts.find(a => a.kind === 'rogue' && a.vehicle === '{vehicle}')"
            ".shownMs"
        )
        / 1000.0
    )
    assert shown_s - rx_s < 1.0, (shown_s - rx_s, key)
    first = p.page.locator("#alerts li").first
    assert p.js("document.querySelector('#alerts li .kind').textContent") in {
        "rogue", "separation", "stale", "speed", "boundary", "malfunction",
    }  # fmt: skip
    item = p.page.locator(f"#alerts li[data-vehicle='{vehicle}']").first
    item.click()
    assert p.js("window.skylane.selected") == vehicle
    wait_for(lambda: vehicle in p.page.locator("#details").inner_text(), 2, "the details")
    assert "L1" in p.page.locator("#details").inner_text()
    assert first.is_visible()
    # newest first
    times = p.js("window.skylane.alerts.map(a => a.t_unix_s)")
    assert times == sorted(times, reverse=True)


def test_hovering_an_aircraft_shows_its_details(live: Live) -> None:
    p = live.page
    wait_for(lambda: "uav1" in _aircraft(live), 30, "uav1 on the page")
    x, y = p.js("(() => { const a = window.skylane.aircraft.get('uav1');"
                " return window.skylane.toScreen(a.x, a.y); })()")  # fmt: skip
    p.page.mouse.move(x, y)
    tip = p.page.locator("#tooltip")
    wait_for(tip.is_visible, 2, "the tooltip")
    text = tip.inner_text()
    for word in ("uav1", "link", "mode", "speed", "nearest", "age"):
        assert word in text, text


def test_the_server_pushes_one_frame_per_period_not_one_per_state(live: Live) -> None:
    # two aircraft publish 10 states/s each; the page gets 5 frames/s, each with both
    req = urllib.request.Request(f"{live.ground.base}api/events?token={TOKEN}")
    frames, t0 = [], time.monotonic()
    with urllib.request.urlopen(req, timeout=5) as stream:
        while time.monotonic() - t0 < 2.0:
            line = stream.readline().decode()
            if line.startswith("data: "):
                frames.append(json.loads(line[6:]))
    assert 5 <= len(frames) <= 12, len(frames)  # 5 Hz over 2 s, the first at once
    for f in frames[1:]:
        assert {r[0] for r in f["aircraft"]} >= {"uav1", "uav2"}


def test_a_stale_aircraft_is_marked(live: Live) -> None:
    wait_for(lambda: "uav2" in _aircraft(live), 30, "uav2 on the page")
    assert not _aircraft(live)["uav2"]["stale"]
    live.fleet.stop_one("uav2")
    wait_for(lambda: _aircraft(live)["uav2"]["stale"], 5, "uav2 marked stale")
    assert not _aircraft(live)["uav1"]["stale"]
    live.page.js("window.skylane.select('uav2', false)")
    assert "STALE" in live.page.page.locator("#details").inner_text()


def test_writes_are_refused_and_the_token_is_enforced(live: Live) -> None:
    base = live.ground.base
    for path in ("", "api/scene", "api/frame", "api/events"):
        for method in ("POST", "PUT", "DELETE", "PATCH"):
            assert _status(f"{base}{path}?token={TOKEN}", method) == 405, (method, path)
    for path in ("", "api/scene", "api/frame", "api/events"):
        assert _status(f"{base}{path}") == 401, path
        assert _status(f"{base}{path}?token=wrong") == 401, path
        assert _status(f"{base}{path}?token={TOKEN}") == 200, path
    assert _status(f"{base}api/frame", headers={"Authorization": f"Bearer {TOKEN}"}) == 200
    assert _status(f"{base}static/app.js") == 200  # code, no data


def test_the_page_recovers_after_the_ground_restarts(live: Live) -> None:
    p = live.page
    assert p.js("window.skylane.conn") == "live"
    assert live.ground.stop() == 0
    wait_for(lambda: p.js("window.skylane.conn") != "live", 5, "the page to see the ground gone")
    t_gone = time.time()
    live.ground.start()  # same web and Zenoh ports
    wait_for(lambda: p.js("window.skylane.conn") == "live", 15, "the page to reconnect")
    wait_for(lambda: p.js("window.skylane.frame.t_unix_s") > t_gone, 5, "a frame of the new ground")
    wait_for(lambda: "uav1" in _aircraft(live) and not _aircraft(live)["uav1"]["stale"], 20,
             "uav1 back on the page from the new ground")  # fmt: skip


def test_no_request_left_127_0_0_1(live: Live) -> None:
    hosts = {urlsplit(u).hostname for u in live.page.requests if not u.startswith("data:")}
    assert hosts == {"127.0.0.1"}, hosts
    assert len(live.page.requests) >= 4  # the page, its script and style, the scene...
