"""Real ArduCopters: three in a link sized for multicopters (tests/real/flight_kit.py)."""

from __future__ import annotations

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


def test_arducopters_fly_the_link_at_v_hat_inside_the_tube_and_apart(copters: Flight) -> None:
    check_speed_and_tube(copters)
    check_no_failsafe_and_refusals_reported(copters)
    least = check_separation(copters)
    print(f"ArduCopter flight: {copters.wall_s:.1f} s wall, least separation {least:.1f} m")
