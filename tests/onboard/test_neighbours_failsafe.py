"""onboard.neighbours (fusion by id and age) and onboard.failsafe (each trigger says why)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard import failsafe as fs
from onboard.neighbours import NeighbourTable, positions_in_link, update
from onboard.types import AutopilotStatus, ModeRequest, NeighbourObservation, OwnTelemetry
from protocols.document.frames import link_to_geodetic


def _abs(link, source, nid, t_s, q, vel_ned=None):  # type: ignore[no-untyped-def]
    lat, lon, alt = link_to_geodetic(np.array([q], dtype=float), link)
    return NeighbourObservation(
        source, nid, t_s, lat_deg=float(lat[0]), lon_deg=float(lon[0]), alt_m=float(alt[0]),
        vel_ned_mps=vel_ned,
    )  # fmt: skip


def test_newest_per_id_is_kept_and_stale_dropped(make_link) -> None:  # type: ignore[no-untyped-def]
    link = make_link()
    a_old = _abs(link, "adsb", "A", 9.0, (100.0, 0.0, 0.0))
    a_new = _abs(link, "adsb", "A", 10.0, (110.0, 0.0, 0.0))
    b = _abs(link, "zenoh", "B", 7.0, (200.0, 0.0, 0.0))
    table = update(NeighbourTable(), [a_new, a_old, b], 10.0, max_age_s=5.0)
    assert set(table.entries) == {"adsb:A", "zenoh:B"}
    assert table.entries["adsb:A"].t_s == 10.0  # the older sighting did not win
    table = update(table, [], 12.5, max_age_s=5.0)
    assert set(table.entries) == {"adsb:A"}  # B is 5.5 s old
    assert len(update(table, [b], 12.5, max_age_s=5.0, ignore_keys=frozenset({"zenoh:B"}))) == 1


def test_positions_in_link_merge_sources_and_propagate(make_link) -> None:  # type: ignore[no-untyped-def]
    link = make_link()
    own_q = np.array([50.0, 0.0, 0.0])
    obs = [
        # the same aircraft by ADS-B (older) and by its Zenoh state: repels once
        _abs(link, "adsb", "A", 9.5, (100.2, 0.0, 0.0)),
        _abs(link, "zenoh", "uav2", 10.0, (100.0, 0.0, 0.0)),
        # flying east (link x) at 10 m/s, seen 1 s ago at x = 300 -> now at 310
        _abs(link, "zenoh", "uav3", 9.0, (300.0, 0.0, 0.0), vel_ned=(0.0, 10.0, 0.0)),
        # relative sensing: 20 m north of us = link +y
        NeighbourObservation("obstacle", "1", 10.0, rel_ned_m=(20.0, 0.0, 0.0)),
    ]
    table = update(NeighbourTable(), obs, 10.0, max_age_s=5.0)
    q = positions_in_link(table, own_q, link, 10.0, merge_m=1.0)
    assert q.shape == (3, 3)
    order = np.argsort(q[:, 0])
    assert_allclose(q[order], [[50.0, 20.0, 0.0], [100.0, 0.0, 0.0], [310.0, 0.0, 0.0]], atol=0.01)
    assert positions_in_link(NeighbourTable(), own_q, link, 10.0).shape == (0, 3)


CFG = fs.FailsafeConfig(action=ModeRequest.RTL, required_sources=("zenoh",))


def test_stale_telemetry_after_half_a_second() -> None:
    tel = OwnTelemetry(10.0, 40.0, -86.0, 200.0, (0.0, 10.0, 0.0))
    status = AutopilotStatus(10.0, "GUIDED", True)
    assert fs.stale_telemetry(tel, status, 10.5, CFG) is None
    trig = fs.stale_telemetry(tel, status, 10.51, CFG)
    assert trig is not None and trig.kind == "stale_telemetry" and trig.hand_back is ModeRequest.RTL
    assert "0.51 s old" in trig.reason
    assert fs.stale_telemetry(None, status, 0.0, CFG) is not None
    late_hb = fs.stale_telemetry(tel, status, 10.4, fs.FailsafeConfig(heartbeat_timeout_s=0.3))
    assert late_hb is not None and "HEARTBEAT" in late_hb.reason


def test_pilot_mode_change_hands_back_nothing() -> None:
    assert fs.pilot_took_over(AutopilotStatus(0, "FBWA", True), "GUIDED", engaged=False) is None
    trig = fs.pilot_took_over(AutopilotStatus(0, "FBWA", True), "GUIDED", engaged=True)
    assert trig is not None and trig.kind == "pilot" and trig.hand_back is None
    assert "FBWA" in trig.reason
    disarmed = fs.pilot_took_over(AutopilotStatus(0, "GUIDED", False), "GUIDED", engaged=True)
    assert disarmed is not None and disarmed.kind == "pilot"


def test_sources_boundary_refusals_protocol(make_link) -> None:  # type: ignore[no-untyped-def]
    assert fs.lost_sources({"zenoh": 9.0}, 10.0, CFG) is None
    lost = fs.lost_sources({"zenoh": 6.0}, 10.0, CFG)
    assert lost is not None and lost.kind == "neighbours" and "zenoh" in lost.reason
    assert fs.lost_sources({}, 10.0, CFG) is not None
    assert fs.left_tube(np.array([1.0, 0.0, 3.0]), "L1", CFG) is None
    out = fs.left_tube(np.array([1.0, -2.5, 3.0]), "L1", CFG)
    assert out is not None and out.kind == "boundary" and "2.5 m beyond wall 1" in out.reason
    assert fs.refused(2, "x", CFG) is None and fs.refused(3, "x", CFG) is not None
    link = make_link(valid_until_unix_s=100)
    assert fs.protocol_unusable(link, "L1", 99.0, CFG) is None
    expired = fs.protocol_unusable(link, "L1", 100.0, CFG)
    assert expired is not None and expired.kind == "protocol" and "expired" in expired.reason
    assert fs.protocol_unusable(None, "L1", 0.0, CFG) is not None


@pytest.mark.parametrize("action", list(ModeRequest))
def test_the_configured_action_is_used(action: ModeRequest) -> None:
    cfg = fs.FailsafeConfig(action=action)
    trig = fs.stale_telemetry(None, None, 0.0, cfg)
    assert trig is not None and trig.hand_back is action
