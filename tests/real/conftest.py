"""Real autopilot SITL binaries: where they are, and skipping cleanly when they are not.

The firmware folder is ``$SKYLANE_FIRMWARE`` or, by default, ``<repo>/../shared/firmware``
(the layout of this machine and of CI, where ``shared/`` is checked out beside the repo).
Every test under tests/real is marked ``real_autopilot`` (``make test-real`` runs only them).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def firmware_dir() -> Path:
    """The firmware folder (it may not exist)."""
    env = os.environ.get("SKYLANE_FIRMWARE")
    return Path(env).expanduser().resolve() if env else (ROOT.parent / "shared" / "firmware")


# Tests that fly whole real-firmware missions with skylane onboard. They run whenever the
# firmware folder exists (make test, CI); the executors run on the autopilot's clock
# (--clock autopilot), so a SITL slowed by a loaded host no longer fails them on "stale"
# telemetry. SKYLANE_REAL_FLIGHTS=0 skips them (with that reason) for a quick local run.
FLIGHT_FIXTURES = {"planes", "copters"}
FLIGHTS_ENABLED = os.environ.get("SKYLANE_REAL_FLIGHTS", "1") != "0"


# Flights too sensitive to this host for `make test`: three PX4 SIH instances at once need
# most of the two cores, and when the VM's host steals 25-50 % of the CPU for seconds (vmstat's
# st, measured in stop 24's rehearsals) a PX4 pauses for up to 3.3 s, its executor misses
# COM_OF_LOSS_T and PX4 leaves OFFBOARD: 9 of 12 runs on this machine that day (CI included)
# failed so. They run in `make test-real` (SKYLANE_REAL_HEAVY=1), reported in the closing notes.
HEAVY_ENABLED = os.environ.get("SKYLANE_REAL_HEAVY", "0") == "1"


def _is_flight(item: pytest.Item) -> bool:
    names = set(getattr(item, "fixturenames", ()))
    return bool(names & FLIGHT_FIXTURES) or Path(str(item.fspath)).name.startswith("test_px4_")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).resolve().parent
    skip_flight = pytest.mark.skip(reason="real flights turned off (SKYLANE_REAL_FLIGHTS=0)")
    skip_heavy = pytest.mark.skip(reason="a heavy real flight: `make test-real` runs it")
    for item in items:
        if here in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.real_autopilot)
            if not FLIGHTS_ENABLED and _is_flight(item):
                item.add_marker(skip_flight)
            elif not HEAVY_ENABLED and item.get_closest_marker("real_heavy") is not None:
                item.add_marker(skip_heavy)


@pytest.fixture(scope="session")
def firmware() -> Path:
    """The firmware folder; skips the test when it is absent."""
    path = firmware_dir()
    if not path.is_dir():
        pytest.skip(f"no firmware folder at {path} (set SKYLANE_FIRMWARE to run real autopilots)")
    return path


@pytest.fixture(scope="session")
def ardupilot_firmware(firmware: Path) -> Path:
    """The firmware folder holding ardupilot/arduplane, arducopter and their .parm files."""
    needed = ["arduplane", "arducopter", "plane.parm", "copter.parm"]
    missing = [n for n in needed if not (firmware / "ardupilot" / n).is_file()]
    if missing:
        pytest.skip(f"{firmware / 'ardupilot'} lacks {', '.join(missing)}")
    return firmware


@pytest.fixture(scope="session")
def px4_firmware(firmware: Path) -> Path:
    """The firmware folder holding a PX4 SITL build (px4_kit.available says what it needs)."""
    import px4_kit  # beside this file: tests/real is on the path of its tests

    why = px4_kit.available(firmware)
    if why:
        pytest.skip(why)
    return firmware
