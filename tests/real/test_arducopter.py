"""Real ArduCopters: three in a link sized for multicopters (tests/real/flight_kit.py)."""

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
    check_no_failsafe_and_refusals_reported,
    check_separation,
    check_speed_and_tube,
)

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def copters(ardupilot_firmware: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    yield from _fly(tmp_path_factory.mktemp("copters"), ardupilot_firmware, "copter",
                    DATA / "arducopter-link.json", [(20.0, 0.0), (5.0, 0.0), (-10.0, 0.0)],
                    0.0, 20.0)  # fmt: skip


@pytest.mark.skipif(
    os.environ.get("SKYLANE_REAL_FLIGHTS") != "all",
    reason="not reliable yet, so kept out of make test (SKYLANE_REAL_FLIGHTS=all flies it): "
    "passed 3 of 5 CI rehearsals (worst speed error 0.07-0.08 m/s, least separation 7.6 m); "
    "one run beside two fuzzers missed the speed check (1.22 and 3.17 m/s) and one on an idle "
    "machine had two copters 0.12 m apart (speeds 0.07 m/s off v_hat): the homes are 15 m "
    "apart, r* = 10.5 m, and the executors' mutual Zenoh states are unverified in this flight",
)
def test_arducopters_fly_the_link_at_v_hat_inside_the_tube_and_apart(copters: Flight) -> None:
    check_speed_and_tube(copters)
    check_no_failsafe_and_refusals_reported(copters)
    least = check_separation(copters)
    print(f"ArduCopter flight: {copters.wall_s:.1f} s wall, least separation {least:.1f} m")
