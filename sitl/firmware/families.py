"""Each firmware family's command and mode semantics on top of
:class:`sitl.firmware.autopilot.Autopilot`.

ArduPlane (GCS_MAVLink_Plane.cpp, mode_guided.cpp), ArduCopter (GCS_MAVLink_Copter.cpp,
mode_guided.cpp) and PX4 (Commander.cpp, offboardCheck.cpp, failsafe.cpp) as emulated
here; docs/sitl.md gives the file and function of every rule and what could not be matched.
Each family lives in a module of its own (:mod:`sitl.firmware.arduplane`,
:mod:`sitl.firmware.arducopter`, :mod:`sitl.firmware.px4`; the fixed-wing guidance they
share in :mod:`sitl.firmware.common`); this one maps a flavour family to its class.
"""

from __future__ import annotations

from sitl.firmware.arducopter import ArduCopter
from sitl.firmware.arduplane import ArduPlane
from sitl.firmware.autopilot import Autopilot
from sitl.firmware.px4 import PX4

__all__ = ["PX4", "ArduCopter", "ArduPlane", "make_autopilot"]

FAMILIES: dict[str, type[Autopilot]] = {
    "arduplane": ArduPlane,
    "arducopter": ArduCopter,
    "px4": PX4,
}


def make_autopilot(flavour_family: str) -> type[Autopilot]:
    return FAMILIES[flavour_family]
