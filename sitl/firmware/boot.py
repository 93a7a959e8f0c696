"""The boot sequence a client sees: when sensors, GPS, home and arming become ready.

Clients wait for health rather than for a delay (MAVSDK: SYS_STATUS sensor and
PREARM_CHECK bits, the first HOME_POSITION), so the emulation reports them in each
firmware's measured order (docs/sitl.md "Boot and health"): the IMU and the rest at the end
of boot, then GPS and home at the flavour's fractions of the pre-arm delay, then arming and
the PREARM_CHECK bit at its end. Pure: times in simulated seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

from sitl.firmware.flavours import Flavour


@dataclass(frozen=True)
class BootSequence:
    """When each part of the vehicle is ready (simulated s since the SITL's start)."""

    sensors_at_s: float
    gps_at_s: float
    home_at_s: float
    ready_at_s: float

    @classmethod
    def of(cls, flavour: Flavour, booted_s: float, prearm_delay_s: float) -> BootSequence:
        """``flavour``'s sequence for a boot that ends at ``booted_s``."""
        return cls(
            sensors_at_s=booted_s,
            gps_at_s=booted_s + flavour.gps_fraction * prearm_delay_s,
            home_at_s=booted_s + flavour.home_fraction * prearm_delay_s,
            ready_at_s=booted_s + prearm_delay_s,
        )

    def sensors_ok(self, now_s: float) -> bool:
        return now_s >= self.sensors_at_s

    def gps_ok(self, now_s: float) -> bool:
        return now_s >= self.gps_at_s

    def home_known(self, now_s: float) -> bool:
        return now_s >= self.home_at_s

    def prearm_ok(self, now_s: float) -> bool:
        """The PREARM_CHECK health bit: arming is possible (it stays set while armed)."""
        return now_s >= self.ready_at_s

    def refusal(self, ardupilot: bool, booted: bool, now_s: float) -> str:
        """Why arming is refused while booting ('' once ready); the firmware's texts."""
        if booted and self.prearm_ok(now_s):
            return ""
        if not ardupilot:  # measured on v1.16 SIH
            return "Arming denied: Resolve system health failures first"
        if not booted:  # measured on 4.8-dev, then its first pre-arm failures
            return "Arm: System not initialised"
        return "Arm: AHRS: waiting for home" if not self.home_known(now_s) else (
            "Arm: Accels inconsistent")  # fmt: skip
