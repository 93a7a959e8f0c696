"""What a SITL run is made of: its vehicles, home, physics step and emulation settings.

A leaf module (plain data, no sockets, no stepping): :class:`SitlConfig` and
:class:`VehicleSpec` describe a run for the lockstep core (:mod:`sitl.core`) and the
real-time server (:mod:`sitl.serve_io`); :class:`SitlError` is the error a user can cause
with them. The ``--mavlink`` URL is parsed by :func:`protocols.wire.endpoints.parse_endpoint`
(``allow_serial=False``: the SITL serves UDP only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocols.errors import UserError
from protocols.wire.faults import FaultConfig
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import Flavour
from sitl.mavlink_io import Geodesy
from sitl.models import FixedWingParams, MulticopterParams
from sitl.sensors import SensorConfig
from sitl.wind import Gusts

#: sensing switched off (the default of every vehicle; ``--adsb``/``--obstacles`` turn it on)
ADSB_OFF = SensorConfig(enabled=False)
OBSTACLES_OFF = SensorConfig(enabled=False)


class SitlError(UserError, ValueError):
    """A configuration the user can fix (bad spawn file, endpoint, options): one line."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle at start: its firmware, identity, initial state, sensing and parameters.

    Attributes
    ----------
    flavour : Flavour
        The emulated firmware.
    sysid : int
        MAVLink system id (1..255, unique in a run).
    pos_enu_m, vel_enu_mps : tuple of 3 floats
        Position (m) and velocity (m/s) in the ENU frame about the home.
    heading_deg : float
        Compass heading, degrees clockwise from north.
    on_ground : bool
        False: spawned flying (armed, in the mode an external controller uses).
    adsb, obstacles : SensorConfig
        The vehicle's ADS-B receiver and obstacle sensor.
    params : dict
        Parameter start values (NAME: value) over the flavour's defaults.
    """

    flavour: Flavour
    sysid: int
    pos_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    on_ground: bool = True
    adsb: SensorConfig = ADSB_OFF
    obstacles: SensorConfig = OBSTACLES_OFF
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SitlConfig:
    """The whole SITL: home (WGS84, m AMSL), vehicles, physics step, seed, emulation settings."""

    home: Geodesy
    vehicles: tuple[VehicleSpec, ...]
    tick_s: float = 0.02
    seed: int = 0
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    start_unix_s: float | None = None  # tlog and GPS time of t = 0 (None: the wall clock)
    fw: FixedWingParams | None = None
    mc: MulticopterParams | None = None
    faults: FaultConfig | None = None  # injected on the UDP edge by sitl.serve_io
    # a time-varying wind (sitl.wind), set before every physics step; None: the steady one
    wind: Gusts | None = None
    # MAVLink 2 signing key (32 bytes) of every vehicle; None: unsigned until SETUP_SIGNING
    mavlink_key: bytes | None = None
