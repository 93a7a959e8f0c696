"""What an executor heard of its neighbours: the tally it logs (tests/real asserts on it)."""

from __future__ import annotations

import logging
import re

import pytest
from lockstep_kit import Lockstep

from onboard.neighbours import SightingTally
from onboard.types import NeighbourObservation


def _seen(vehicle: str, t_s: float) -> NeighbourObservation:
    return NeighbourObservation("zenoh", vehicle, t_s, lat_deg=40.0, lon_deg=-86.0, alt_m=200.0)


def test_tally_counts_sightings_and_measures_gaps_age_and_missing_steps() -> None:
    tally = SightingTally()
    tally.step([])  # nothing heard yet: no neighbour can be missing
    assert tally.summary(0.0) == "none"
    tally.add([_seen("v2", 0.0), _seen("v2", 0.0), _seen("v3", 0.0)], 0.0)
    tally.step(["zenoh:v2", "zenoh:v3"])
    tally.add([_seen("v2", 0.2)], 0.3)
    tally.step(["zenoh:v2", "zenoh:v3"])
    tally.add([], 0.6)  # a drain with nothing in it moves nothing
    tally.step(["zenoh:v2"])  # v3 aged out of the table
    tally.add([_seen("v3", 0.9), _seen("v2", 0.9)], 1.0)
    tally.step(["zenoh:v2", "zenoh:v3"])
    assert tally.summary(1.5) == (
        "zenoh:v2 n=4 gap 0.70 s age 0.50 s missing 0/4 steps, "
        "zenoh:v3 n=2 gap 1.00 s age 0.50 s missing 1/4 steps"
    )
    # gaps and steps start afresh after each summary; counts and ages do not
    tally.add([_seen("v2", 2.0)], 2.0)
    tally.step(["zenoh:v2"])
    assert tally.summary(2.5) == (
        "zenoh:v2 n=5 gap 1.00 s age 0.50 s missing 0/1 steps, "
        "zenoh:v3 n=2 gap 0.00 s age 1.50 s missing 1/1 steps"
    )


_LINE = re.compile(r"(v\d): neighbours heard: (.*)")


@pytest.mark.timeout(60)
def test_executors_log_the_neighbours_they_hear(make_doc, caplog) -> None:  # type: ignore[no-untyped-def]
    # two copters 30 m apart along the axis, each seeing the other by ADS-B (the SITL's)
    world = Lockstep(
        [make_doc()], "arducopter", [((40.0, 0.0, 0.0), 5.0), ((10.0, 0.0, 0.0), 5.0)],
        ("L1",), sensing="adsb",
    )  # fmt: skip
    with caplog.at_level(logging.INFO, logger="skylane.onboard"):
        world.run(12.0, record=False)
    lines = [m.groups() for r in caplog.records if (m := _LINE.search(r.getMessage()))]
    for name in ("v1", "v2"):
        own = [text for vehicle, text in lines if vehicle == name]
        assert len(own) >= 2, lines  # every 5 s of its clock (and once at the start)
        pattern = r"(adsb:\S+) n=(\d+) gap ([\d.]+) s age ([\d.]+) s missing (\d+)/(\d+) steps"
        heard = re.findall(pattern, own[-1])
        assert len(heard) == 1, own[-1]  # the other copter, and not itself
        _, n, gap, age, missing, steps = heard[0]
        # the SITL's ADS-B comes at 5 Hz: about 5 s x 5 Hz per line, none missed for long,
        # and the other copter in the table at each of the ~100 steps (20 Hz) of the line
        assert int(n) >= 25
        assert float(gap) <= 0.5 and float(age) <= 0.5
        assert int(missing) == 0 and int(steps) >= 90, own[-1]
        assert re.search(r"; steps up to [\d.]+ s apart$", own[-1]), own[-1]
