"""``skylane sitl``: run N emulated autopilots with kinematic vehicles behind MAVLink over UDP."""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
from pathlib import Path
from typing import Any

import click

from protocols.wire.endpoints import parse_endpoint
from protocols.wire.mavlink_signing import load_mavlink_key
from sitl.config import ADSB_OFF, OBSTACLES_OFF, SitlConfig, SitlError, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import Flavour, flavour_for
from sitl.mavlink_io import Geodesy
from sitl.sensors import ADSB_DEFAULT, OBSTACLE_DEFAULT, SensorConfig
from sitl.serve_io import serve
from skylane.commands.options import CommandError, FaultFlags, fault_options

DEFAULT_HOME = "40.4144,-86.9290,180"  # Purdue University Airport (KLAF), m AMSL
SPAWN_KEYS = {
    "pos_enu_m",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "vel_enu_mps",
    "heading_deg",
    "on_ground",
    "sysid",
    "adsb",
    "obstacles",
    "params",
    "autopilot",
    "frame",
}
SENSOR_KEYS = {
    "enabled",
    "rate_hz",
    "latency_s",
    "noise_m",
    "noise_vel_mps",
    "range_m",
    "dropout_p",
    "max_targets",
}


def parse_home(text: str) -> Geodesy:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise SitlError(
            f"--home {text!r}: expected LAT,LON,ALT_M (degrees, degrees, metres)"
        ) from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt) and -500 <= alt <= 9000):
        raise SitlError(f"--home {text!r}: latitude, longitude or altitude out of range")
    return Geodesy(lat, lon, alt)


def _vec3(where: str, value: Any) -> tuple[float, float, float]:
    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
    ):
        raise SitlError(f"{where}: expected a list of 3 finite numbers, got {value!r}")
    return float(value[0]), float(value[1]), float(value[2])


def _number(where: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
        raise SitlError(f"{where}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _sensor(where: str, value: Any, default: SensorConfig, off: SensorConfig) -> SensorConfig:
    if isinstance(value, bool):
        return default if value else off
    if not isinstance(value, dict):
        raise SitlError(f"{where}: expected true, false or an object, got {value!r}")
    unknown = sorted(set(value) - SENSOR_KEYS)
    if unknown:
        raise SitlError(f"{where}: unknown keys {unknown}; allowed {sorted(SENSOR_KEYS)}")
    try:
        return SensorConfig(**{**default.__dict__, **value})
    except (TypeError, ValueError) as exc:
        raise SitlError(f"{where}: {exc}") from None


def vehicle_specs(
    n: int | None,
    flavour: Flavour,
    home: Geodesy,
    spawn: list[Any] | None,
    source: str,
    adsb: SensorConfig,
    obstacles: SensorConfig,
) -> tuple[VehicleSpec, ...]:
    """Vehicle specifications from the options and an optional spawn list (validated)."""
    if spawn is not None and n is not None and len(spawn) != n:
        raise SitlError(f"{source}: {len(spawn)} vehicles, but --vehicles {n}")
    count = len(spawn) if spawn is not None else (1 if n is None else n)
    if not 1 <= count <= 255:
        raise SitlError(f"need 1..255 vehicles, got {count}")
    specs = []
    for i in range(count):
        entry = spawn[i] if spawn is not None else {}
        where = f"{source}: vehicle {i + 1}"
        if not isinstance(entry, dict):
            raise SitlError(f"{where}: expected an object, got {type(entry).__name__}")
        unknown = sorted(set(entry) - SPAWN_KEYS)
        if unknown:
            raise SitlError(f"{where}: unknown keys {unknown}; allowed {sorted(SPAWN_KEYS)}")
        f = flavour
        if "autopilot" in entry or "frame" in entry:
            try:
                f = flavour_for(str(entry.get("autopilot", flavour.family)), entry.get("frame"))
            except ValueError as exc:
                raise SitlError(f"{where}: {exc}") from None
        if "pos_enu_m" in entry:
            pos = _vec3(f"{where}: pos_enu_m", entry["pos_enu_m"])
        elif "lat_deg" in entry or "lon_deg" in entry:
            lat = _number(f"{where}: lat_deg", entry.get("lat_deg"), -90, 90)
            lon = _number(f"{where}: lon_deg", entry.get("lon_deg"), -180, 180)
            alt = _number(f"{where}: alt_m", entry.get("alt_m", home.alt_m), -500, 20000)
            e, nn, u = home.to_enu(lat, lon, alt)
            pos = (float(e), float(nn), float(u))
            if math.hypot(pos[0], pos[1]) > 200_000:
                raise SitlError(f"{where}: {lat}, {lon} is more than 200 km from --home")
        else:
            pos = (20.0 * i, 0.0, 0.0)  # a row along east, 20 m apart
        on_ground = entry.get("on_ground", pos[2] <= 0.0)
        if not isinstance(on_ground, bool):
            raise SitlError(f"{where}: on_ground must be true or false")
        if on_ground:
            pos = (pos[0], pos[1], 0.0)
        elif pos[2] <= 0.0:
            raise SitlError(f"{where}: airborne (on_ground false) needs an altitude above home")
        heading = _number(f"{where}: heading_deg", entry.get("heading_deg", 0.0), -360, 360)
        if "vel_enu_mps" in entry:
            vel = _vec3(f"{where}: vel_enu_mps", entry["vel_enu_mps"])
        elif not on_ground and f.fixed_wing:  # an airborne plane spawns at cruise along its heading
            cruise = next(
                p.default for p in f.params if p.name in ("AIRSPEED_CRUISE", "FW_AIRSPD_TRIM")
            )
            th = math.radians(90.0 - heading)
            vel = (cruise * math.cos(th), cruise * math.sin(th), 0.0)
        else:
            vel = (0.0, 0.0, 0.0)
        sysid = int(_number(f"{where}: sysid", entry.get("sysid", i + 1), 1, 255))
        params = entry.get("params", {})
        if not isinstance(params, dict):
            raise SitlError(f"{where}: params must be an object of NAME: number")
        names = {p.name: p for p in f.params}
        for name, value in params.items():
            if name not in names:
                raise SitlError(f"{where}: {f.name} has no parameter {name!r}")
            spec = names[name]
            _number(f"{where}: params.{name}", value, spec.min, spec.max)
        specs.append(
            VehicleSpec(
                f,
                sysid,
                pos,
                vel,
                heading,
                on_ground,
                _sensor(
                    f"{where}: adsb",
                    entry.get("adsb", adsb.enabled),
                    ADSB_DEFAULT if adsb == ADSB_OFF else adsb,
                    ADSB_OFF,
                ),
                _sensor(
                    f"{where}: obstacles",
                    entry.get("obstacles", obstacles.enabled),
                    OBSTACLE_DEFAULT if obstacles == OBSTACLES_OFF else obstacles,
                    OBSTACLES_OFF,
                ),
                {k: float(v) for k, v in params.items()},
            )
        )
    if len({s.sysid for s in specs}) != len(specs):
        raise SitlError(f"{source}: sysids must be unique")
    return tuple(specs)


def load_spawn(path: Path) -> list[Any]:
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise SitlError(f"--spawn {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise SitlError(f"--spawn {path}: not JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(doc, list) or not doc:
        raise SitlError(f"--spawn {path}: expected a non-empty JSON list of vehicle objects")
    return doc


@click.command("sitl")
@click.option(
    "--vehicles",
    "-n",
    type=int,
    default=None,
    help="Number of vehicles (default 1, or the spawn list's length).",
)
@click.option(
    "--autopilot",
    type=click.Choice(["arduplane", "arducopter", "px4"]),
    default="arduplane",
    show_default=True,
)
@click.option(
    "--frame",
    type=click.Choice(["fixedwing", "multicopter"]),
    default=None,
    help="PX4 airframe (default multicopter).",
)
@click.option(
    "--home", default=DEFAULT_HOME, show_default=True, help="LAT,LON,ALT_M of the SITL's origin."
)
@click.option(
    "--speedup",
    type=float,
    default=1.0,
    show_default=True,
    help="Simulated seconds per wall second.",
)
@click.option(
    "--mavlink",
    "mavlink_url",
    default="udpout://127.0.0.1:14540",
    show_default=True,
    help="udpout://HOST:PORT (vehicle i sends to PORT+i-1) or udpin://HOST:PORT (listens).",
)
@click.option(
    "--spawn",
    type=click.Path(path_type=Path),
    default=None,
    help="JSON list of initial vehicle states.",
)
@click.option(
    "--tlog",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Write one tlog per vehicle here.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option(
    "--adsb/--no-adsb",
    default=False,
    show_default=True,
    help="ADSB_VEHICLE of every other vehicle in range.",
)
@click.option(
    "--obstacles/--no-obstacles",
    default=False,
    show_default=True,
    help="OBSTACLE_DISTANCE_3D relative positions.",
)
@click.option(
    "--prearm-delay",
    type=float,
    default=2.0,
    show_default=True,
    help="Seconds after boot before arming is allowed (real ArduPlane ~20 s).",
)
@click.option(
    "--mavlink-key",
    "mavlink_key_file",
    type=click.Path(path_type=Path),
    default=None,
    help="MAVLink 2 signing key file (skylane keys mavlink-new): every vehicle signs what it "
    "sends and drops unsigned, badly signed and replayed frames. Without it, signing starts "
    "when a client sends SETUP_SIGNING.",
)
@fault_options()
def sitl(
    vehicles: int | None,
    autopilot: str,
    frame: str | None,
    home: str,
    speedup: float,
    mavlink_url: str,
    spawn: Path | None,
    tlog: Path | None,
    seed: int,
    adsb: bool,
    obstacles: bool,
    prearm_delay: float,
    mavlink_key_file: Path | None,
    faults: FaultFlags,
) -> None:
    """Kinematic SITL: MAVSDK, pymavlink and MAVProxy connect to it as to ArduPilot or PX4.

    Prints one line per vehicle endpoint, runs until SIGINT or SIGTERM, then closes its
    sockets and tlogs. With ``--loss``, ``--delay-ms``, ``--jitter-ms``, ``--duplicate`` or
    ``--reorder`` every datagram in both directions goes through a seeded fault model
    (protocols.wire.faults); the counters are printed on the way out.
    """
    try:
        if not (math.isfinite(speedup) and 0 < speedup <= 1000):
            raise SitlError(f"--speedup must be in (0, 1000], got {speedup}")
        if not (math.isfinite(prearm_delay) and prearm_delay >= 0):
            raise SitlError("--prearm-delay must be >= 0")
        if autopilot != "px4" and frame is not None:
            flavour_for(autopilot, frame)
        flav = flavour_for(autopilot, frame)
        geo = parse_home(home)
        spawn_list = load_spawn(spawn) if spawn is not None else None
        specs = vehicle_specs(
            vehicles,
            flav,
            geo,
            spawn_list,
            f"--spawn {spawn}",
            ADSB_DEFAULT if adsb else ADSB_OFF,
            OBSTACLE_DEFAULT if obstacles else OBSTACLES_OFF,
        )
        endpoint = parse_endpoint(mavlink_url, vehicles=len(specs), allow_serial=False)
        key = load_mavlink_key(mavlink_key_file) if mavlink_key_file is not None else None
        config = SitlConfig(
            home=geo,
            vehicles=specs,
            seed=seed,
            autopilot=AutopilotConfig(prearm_delay_s=prearm_delay),
            faults=faults.config(default_seed=seed),
            mavlink_key=key,
        )
        core = Sitl(config, tlog_dir=tlog)
        asyncio.run(_run(core, endpoint, speedup))
    except (SitlError, ValueError) as exc:
        raise CommandError(str(exc)) from None


async def _run(core: Sitl, endpoint: Any, speedup: float) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def ready(lines: list[str]) -> None:
        for line in lines:
            click.echo(line)
        sys.stdout.flush()

    try:
        if core.config.faults is not None:
            click.echo(f"fault injection: {core.config.faults.describe()}")
        stats = await serve(core, endpoint, speedup, stop, ready)
        if stats.faults is not None:
            click.echo(f"fault counters: {json.dumps(stats.faults)}")
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        core.close()
