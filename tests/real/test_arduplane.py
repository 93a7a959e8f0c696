"""Real ArduPlanes: one link, three planes entering 20 s apart, and an infeasible link
(the flight is tests/real/flight_kit.py's)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ardupilot_kit import ArduPilot
from flight_kit import (
    DATA,
    FLIGHT_SPEEDUP,
    SPEEDUP,
    Flight,
    _boot_at,
    _fly,
    _kill,
    _onboard,
    check_neighbours_heard,
    check_no_failsafe_and_refusals_reported,
    check_separation,
    check_speed_and_tube,
    command_alerts,
    refusal_lines,
)

from tests.kit.waiting import wait_for

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(300)]


# runs first, before the module's flight holds instances 0..2
def test_a_link_the_airframe_cannot_fly_is_refused(
    ardupilot_firmware: Path, tmp_path: Path
) -> None:
    """An executor beside an armed real ArduPlane refuses a link needing 8 m/s (AIRSPEED_MIN
    10) with a reason naming both ranges, and never commands it."""
    home = (40.4237, -86.9212, 150.0, 90.0)
    ap = ArduPilot(ardupilot_firmware, "plane", tmp_path / "ap", 0, home, speedup=SPEEDUP,
                   sysid=9).start()  # fmt: skip
    proc = None
    try:
        ap.connect()
        ap.g.set_mode(0)  # MANUAL on the ground, throttle low: armed and parked
        ap.arm(120)
        ap.set_speedup(FLIGHT_SPEEDUP)  # the executor's --speedup
        log = tmp_path / "onboard.log"
        proc = _onboard("v9", ap, 0, log, "--no-zenoh", "--route", "L9", "--protocol",
                        str(DATA / "arduplane-infeasible-link.json"))  # fmt: skip
        text = wait_for(lambda: "FAILSAFE envelope" in (t := log.read_text()) and t, 60,
                        "refusal")  # fmt: skip
        line = next(x for x in text.splitlines() if "FAILSAFE envelope" in x)
        assert "8 m/s" in line and "[5, 9]" in line and "[10, 30]" in line, line
        assert ap.g.mode == 0 and ap.g.armed  # nothing was commanded
    finally:
        if proc is not None:
            _kill(proc)
        ap.stop()


@pytest.fixture(scope="module")
def planes(ardupilot_firmware: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    yield from _fly(tmp_path_factory.mktemp("planes"), ardupilot_firmware, "plane",
                    DATA / "arduplane-link.json", [(0.0, 0.0)] * 3, 20.0, 50.0,
                    provoke=True)  # fmt: skip


def test_arduplane_flies_the_link_at_v_hat_inside_the_tube(planes: Flight) -> None:
    check_speed_and_tube(planes)
    check_no_failsafe_and_refusals_reported(planes)


def test_refused_commands_are_reported(planes: Flight) -> None:
    """After the judged flight, plane 1's AIRSPEED_MAX is lowered below the commanded speed:
    the real ArduPlane answers FAILED, and every refusal is logged and published as an alert."""
    assert planes.provoked, "no refusal provoked"
    refused = refusal_lines(planes.log("v1"))
    alerts = command_alerts(planes, "v1")
    assert len(refused) >= 3 and len(alerts) >= len(refused), (refused, alerts)
    assert all("43000" in a["reason"] and "MAV_RESULT 4" in a["reason"] for a in alerts)


def test_a_persistently_refused_command_hands_back(planes: Flight) -> None:
    """GUIDED_CHANGE_SPEED refused forever while _ALTITUDE and _HEADING are accepted: the
    executor counts refusals per command, fails safe after three and hands back (LOITER)."""
    log = planes.log("v1")
    line = next(x for x in log.splitlines() if "FAILSAFE command" in x)
    assert "43000" in line and "loiter" in line, line
    wait_for(lambda: planes.aps[0].g.mode == 12, 30, "LOITER after the hand-back")


def test_three_arduplanes_20_s_apart_keep_separation(planes: Flight) -> None:
    least = check_separation(planes)
    entries = [_boot_at(ap.g.series(), planes.following_wall_s[f"v{ap.sysid}"]) for ap in
               planes.aps]  # fmt: skip
    assert len(entries) == 3
    print(f"least separation {least:.1f} m")
    check_neighbours_heard(planes)  # each heard over Zenoh the others that came within R
