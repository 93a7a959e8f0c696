"""Real ArduCopters in a link sized for multicopters, one and then three (flight_kit.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flight_kit import (
    DATA,
    Flight,
    _fly,
    check_neighbours_heard,
    check_no_failsafe_and_refusals_reported,
    check_separation,
    check_speed_and_tube,
)

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(300)]
# the flight's speed-up: three SITLs share no clock, each runs as fast as it gets the CPU. At
# 10x on this 2-core host they realised 7.4-9.3x in one flight, so their simulated times
# drifted apart by seconds within seconds and, in the one world the copters share, a copter
# whose SITL ran ahead flew into the one in front: the potential field then pushed them at
# up to 8 m/s (3.2 m/s off v_hat, measured). At 5x, paced (sim_pacer.Pacer slows whichever
# runs ahead), the three kept one time within 0.05-0.6 s (sim_skew_max_s in the printed
# metrics); SKYLANE_REAL_COPTER_SPEEDUP overrides
FLIGHT_SPEEDUP = float(os.environ.get("SKYLANE_REAL_COPTER_SPEEDUP", "5"))


@pytest.fixture()
def copter(ardupilot_firmware: Path, tmp_path: Path) -> Any:
    """One copter alone (function scope: its instance is stopped before the three start)."""
    yield from _fly(tmp_path, ardupilot_firmware, "copter", DATA / "arducopter-link.json",
                    [(5.0, 0.0)], 0.0, 20.0, together=True,
                    flight_speedup=FLIGHT_SPEEDUP)  # fmt: skip


def test_one_arducopter_flies_the_link_at_v_hat_inside_the_tube(copter: Flight) -> None:
    check_speed_and_tube(copter)
    check_no_failsafe_and_refusals_reported(copter)
    print(f"ArduCopter alone: {copter.wall_s:.1f} s wall, {copter.metrics}")


@pytest.fixture(scope="module")
def copters(ardupilot_firmware: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    yield from _fly(tmp_path_factory.mktemp("copters"), ardupilot_firmware, "copter",
                    DATA / "arducopter-link.json", [(20.0, 0.0), (5.0, 0.0), (-10.0, 0.0)],
                    0.0, 20.0, together=True, flight_speedup=FLIGHT_SPEEDUP, pace=True)  # fmt: skip


def test_arducopters_fly_the_link_at_v_hat_inside_the_tube_and_apart(copters: Flight) -> None:
    failed = []  # every check runs, so that one run's log has all its numbers
    for check in (check_speed_and_tube, check_no_failsafe_and_refusals_reported,
                  check_neighbours_heard, check_separation):  # fmt: skip
        try:
            check(copters)
        except AssertionError as exc:
            failed.append(f"{check.__name__}: {exc}")
    print(f"ArduCopter flight: {copters.wall_s:.1f} s wall, {copters.metrics}")
    assert not failed, failed
