"""The web map's pure parts without a browser: the --web address, the scene's geometry, a
frame from a station's states, and a recording read back (and refused when broken)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ground.network import load_network_file
from ground.station import GroundStation
from ground.web.address import WebError, parse_web_address
from ground.web.frame import AIRCRAFT_COLUMNS
from ground.web.picture import StationPicture
from ground.web.recording import Recorder, load_recording
from ground.web.scene import build_scene, geodetic_to_local, link_to_local
from protocols.document.frames import link_to_geodetic, link_to_ned_vectors
from protocols.wire.state import VehicleState, encode

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("text", "host", "port", "loopback"),
    [("8080", "127.0.0.1", 8080, True), ("0", "127.0.0.1", 0, True),
     ("0.0.0.0:80", "0.0.0.0", 80, False), ("[::1]:9000", "::1", 9000, True),
     ("localhost:1", "localhost", 1, True), ("10.1.2.3:5", "10.1.2.3", 5, False)],
)  # fmt: skip
def test_web_addresses(text: str, host: str, port: int, loopback: bool) -> None:
    a = parse_web_address(text)
    assert (a.host, a.port, a.loopback) == (host, port, loopback)


@pytest.mark.parametrize("text", ["", "x", "70000", ":80", "::1:80", "[::1]80", "1.2.3.4:-1"])
def test_bad_web_addresses_are_one_clear_error(text: str) -> None:
    with pytest.raises(WebError, match="--web"):
        parse_web_address(text)


def test_the_scene_puts_each_link_where_its_frame_says() -> None:
    network = load_network_file(ROOT / "examples" / "network-demo.json")
    scene = build_scene(network, c_star={})
    assert [s["id"] for s in scene["links"]] == list(network.links)
    origin = next(iter(network.links.values())).origin
    for s in scene["links"]:
        link = network.links[s["id"]]
        # the tube's footprint corners are the link-frame corners carried by the real geodesy
        length = float(link.exit.b_m[0])
        corners = np.array([[0, -40, 0], [length, -40, 0], [length, 40, 0], [0, 40, 0]], float)
        lat, lon, alt = link_to_geodetic(corners, link)
        local = geodetic_to_local(lat, lon, alt, origin)[:, :2]
        tube = np.array(s["tube"])
        for c in local:
            assert np.min(np.linalg.norm(tube - c, axis=1)) < 0.1, (s["id"], c)
        rot, t = link_to_local(link, origin)
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)
        o = link.origin
        at_origin = geodetic_to_local(o.lat_deg, o.lon_deg, o.alt_m, origin)[0]
        assert np.allclose(t, at_origin, atol=1e-6)
        assert np.allclose(rot @ [length, 0, 0] + t, geodetic_to_local(*link_to_geodetic(
            np.array([[length, 0.0, 0.0]]), link), origin)[0], atol=1e-3)  # fmt: skip
        assert s["section"]["tube"] and s["side"]["tube"] and s["set_a"]
        assert len(s["entrance"]) >= 2 and len(s["exit"]) >= 2
    assert {(j["from"], j["to"]) for j in scene["junctions"]} == set(network.junctions)
    assert all(j["area"] for j in scene["junctions"])


def _state(link, vehicle: str, q, seq: int, t: float) -> VehicleState:  # type: ignore[no-untyped-def]
    q = np.array([q], float)
    lat, lon, alt = link_to_geodetic(q, link)
    vel = link_to_ned_vectors(np.array([[10.0, 0, 0]]), link, lat_deg=lat, lon_deg=lon)[0]
    return VehicleState(
        vehicle=vehicle, network=link.network, link=link.link_id, state="FOLLOWING",
        mode="GUIDED", t_unix_s=t, lat_deg=float(lat[0]), lon_deg=float(lon[0]),
        alt_m=float(alt[0]), vel_ned_mps=tuple(float(v) for v in vel),  # type: ignore[arg-type]
        q_link_m=tuple(float(x) for x in q[0]),  # type: ignore[arg-type]
        p_link_mps=(10.0, 0.0, 0.0), seq=seq,
    )  # fmt: skip


def test_a_frame_has_every_vehicle_with_its_neighbour_distance_and_the_links(
    tmp_path: Path,
) -> None:
    network = load_network_file(ROOT / "examples" / "paper-link.json")
    link = network.links["L1"]
    now = [1.8e9]
    station = GroundStation(network, clock=lambda: now[0], lambda_for=lambda _: 2.0)
    picture = StationPicture(station)
    with Recorder(tmp_path, picture, epoch_unix_s=now[0]) as rec:
        for k in range(3):
            station.on_state(encode(_state(link, "a", [100 + k, 0, 0], k, now[0])))
            station.on_state(encode(_state(link, "b", [100 + k, 30, 40], k, now[0])))
            station.tick()
            rec.maybe(now[0])
            now[0] += 0.25
        station.tick()
        frame = picture.frame()
    cols = {c: i for i, c in enumerate(AIRCRAFT_COLUMNS)}
    rows = {r[cols["id"]]: r for r in frame["aircraft"]}
    assert set(rows) == {"a", "b"}
    assert rows["a"][cols["nn_m"]] == pytest.approx(50.0, abs=0.02)  # |(0, 30, 40)|
    assert rows["a"][cols["speed_mps"]] == pytest.approx(10.0, abs=0.01)
    assert rows["a"][cols["link"]] == "L1" and rows["a"][cols["inside"]] is True
    assert rows["a"][cols["authorised"]] is False  # never admitted: a rogue
    (lk,) = frame["links"]
    assert lk["id"] == "L1" and lk["count"] == 2 and lk["c_star"] == pytest.approx(8.4853, 1e-3)
    assert any(a["kind"] == "rogue" for a in frame["alerts"])
    json.dumps(frame, allow_nan=False)  # what the server sends: strict JSON
    scene, frames = load_recording(tmp_path)
    assert scene["mode"] == "replay" and scene["epoch_unix_s"] == 1.8e9
    assert [f["t_unix_s"] for f in frames] == [1.8e9 + 0.25 * k for k in range(3)]
    assert math.isclose(frames[-1]["aircraft"][0][cols["x_m"]], rows["a"][cols["x_m"]], abs_tol=2)


def test_a_broken_recording_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(WebError, match="no recorded picture"):
        load_recording(tmp_path)
    (tmp_path / "web-scene.json").write_text("{}")
    (tmp_path / "web-frames.jsonl").write_text('{"aircraft": []}\nnot json\n{"aircraft": []}\n')
    with pytest.raises(WebError, match=r"web-frames\.jsonl:2: not a JSON frame"):
        load_recording(tmp_path)


def test_a_page_off_loopback_without_a_token_is_warned_about_and_a_bad_bind_is_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from ground.web.address import WebAddress
    from skylane.commands.web import serving

    class Empty:
        def scene(self) -> dict[str, object]:
            return {"tiles": None}

        def frame(self) -> dict[str, object]:
            return {}

    # 192.0.2.1 (TEST-NET-1) is no address of this machine: nothing is bound, nothing is sent
    with (
        pytest.raises(WebError, match=r"cannot serve the web map on 192\.0\.2\.1:0"),
        serving(Empty(), WebAddress("192.0.2.1", 0), token=None, rate_hz=5.0, who="t"),
    ):
        pass
    assert "warning: the web map on 192.0.2.1 is reachable from other machines" in (
        capsys.readouterr().err
    )
