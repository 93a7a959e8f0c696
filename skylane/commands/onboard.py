"""``skylane onboard``: run the executor beside one autopilot.

Every option can also be given in a TOML file (``--config onboard.toml``) under the same name
as the long flag (``mavlink = "udpin://0.0.0.0:14550"``, ``zenoh-connect = ["tcp/..."]``);
flags on the command line win over the file.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time
from collections.abc import Callable
from typing import Any

import click

from onboard.types import AutopilotKind, ModeRequest
from skylane.commands.options import CommandError, read_config, zenoh_option

ACTIONS = [m.value for m in ModeRequest if m is not ModeRequest.ENGAGE]
KINDS = [k.value for k in AutopilotKind]
SOURCES = ["adsb", "obstacle", "zenoh"]

# long flag -> (RunnerConfig field, kind) ; kind: str, list, float, bool, choice
_KEYS: dict[str, tuple[str, str]] = {
    "mavlink": ("mavlink", "str"),
    "vehicle": ("vehicle", "str"),
    "network": ("network", "str"),
    "route": ("route", "route"),
    "zenoh-connect": ("zenoh_connect", "list"),
    "zenoh-listen": ("zenoh_listen", "list"),
    "zenoh-config": ("zenoh_config", "str"),
    "no-zenoh": ("zenoh", "negbool"),
    "protocol": ("protocol_files", "list"),
    "trust": ("trust_dir", "str"),
    "mavlink-key": ("mavlink_key", "str"),
    "setup-signing": ("setup_signing", "bool"),
    "autopilot": ("autopilot", "kind"),
    "failsafe-action": ("failsafe_action", "action"),
    "exit-action": ("exit_action", "action"),
    "require-source": ("required_sources", "sources"),
    "require-admission": ("require_admission", "bool"),
    "rate-hz": ("rate_hz", "float"),
    "connect-timeout-s": ("connect_timeout_s", "float"),
    "heartbeat-timeout": ("connect_timeout_s", "float"),  # older name of connect-timeout-s
    "lead": ("lead_s", "float"),
    "bank-max-deg": ("bank_max_deg", "float"),
    "flight-log": ("flight_log", "str"),
    "no-flight-log": ("no_flight_log", "bool"),
    "flight-log-max-mb": ("flight_log_max_mb", "float"),
    "flight-log-keep": ("flight_log_keep", "int"),
    "tlog": ("tlog", "str"),
}
#: where the flight log goes without --flight-log: a directory (one file per run), or the
#: directory in this environment variable (the test suite keeps its logs out of the tree)
DEFAULT_FLIGHT_LOG_DIR = "flightlogs/"
FLIGHT_LOG_DIR_ENV = "SKYLANE_FLIGHT_LOG_DIR"
# keys that set how the executor is clocked rather than a RunnerConfig field
_CLOCK_KEYS = {"speedup", "clock"}


def _toml_speedup(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 1.0:
        raise CommandError(f"{where}speedup: must be a number >= 1, got {value!r}")
    return float(value)


def _from_toml(path: str) -> dict[str, Any]:
    return read_config(path, {*_KEYS, *_CLOCK_KEYS})  # the loader ground --config uses too


def _convert(key: str, value: Any, where: str) -> Any:
    field_name, kind = _KEYS[key]
    try:
        if kind == "str":
            if not isinstance(value, str) or not value:
                raise ValueError("must be a non-empty string")
            return value
        if kind == "route":
            items = value.split(",") if isinstance(value, str) else value
            if not isinstance(items, list | tuple) or not all(isinstance(x, str) for x in items):
                raise ValueError("must be L1,L2,... or a list of link ids")
            route = tuple(x.strip() for x in items if x.strip())
            if not route:
                raise ValueError("is empty")
            return route
        if kind in ("list", "sources"):
            items = [value] if isinstance(value, str) else value
            if not isinstance(items, list | tuple) or not all(isinstance(x, str) for x in items):
                raise ValueError("must be a string or a list of strings")
            if kind == "sources" and set(items) - set(SOURCES):
                raise ValueError(f"sources are {SOURCES}")
            return tuple(items)
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"must be a number, got {type(value).__name__}")
            number = float(value)
            if not number > 0:
                raise ValueError("must be positive")
            return number
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"must be a whole number >= 1, got {value!r}")
            return value
        if kind == "bool":
            if not isinstance(value, bool):
                raise ValueError("must be true or false")
            return value
        if kind == "negbool":
            if not isinstance(value, bool):
                raise ValueError("must be true or false")
            return not value
        if kind == "kind":
            return AutopilotKind(value)
        if kind == "action":
            if value not in ACTIONS:
                raise ValueError(f"must be one of {ACTIONS}")
            return ModeRequest(value)
    except (ValueError, TypeError) as exc:
        raise CommandError(f"{where}{key}: {exc}") from None
    raise AssertionError(field_name)  # pragma: no cover


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--mavlink", help="Autopilot link: udpin://HOST:PORT (listen), udpout://HOST:PORT "
              "(send to), or serial:///dev/ttyAMA0:921600.")  # fmt: skip
@click.option("--vehicle", help="This vehicle's id, as used in the Zenoh keys.")
@click.option("--network", help="The network name (skylane/<network>/...).")
@click.option("--route", help="Link ids to fly, in order: L1,L2,... (else from "
              "skylane/<net>/route/<vehicle>).")  # fmt: skip
@zenoh_option("connect", "Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable). "
              "Multicast scouting is off.")  # fmt: skip
@zenoh_option("listen", "Zenoh endpoint to listen on (repeatable).")
@zenoh_option("config", "Zenoh JSON5 config file, e.g. a TLS client of the ground (skylane "
              "ground zenoh-security, docs/zenoh-security.md); --zenoh-connect and "
              "--zenoh-listen replace its endpoints when given.")  # fmt: skip
@click.option("--no-zenoh", is_flag=True, default=None, help="Run without Zenoh (protocols "
              "from --protocol files, no state published).")  # fmt: skip
@click.option("--protocol", multiple=True, help="A protocol document file to load at start "
              "(repeatable); Zenoh versions that are newer replace it.")  # fmt: skip
@click.option("--trust", help="Trust store: a directory of <key_id>.pub files (skylane keys "
              "new). Only protocols signed by one of its keys are flown; a .pub removed stops "
              "being trusted at once. Without it, protocols are not verified (a warning says "
              "so).")  # fmt: skip
@click.option("--mavlink-key", help="MAVLink 2 signing key file (skylane keys mavlink-new): "
              "sign every frame sent to the autopilot and accept only frames correctly signed "
              "with this key (unsigned, forged and replayed ones are dropped).")  # fmt: skip
@click.option("--setup-signing", is_flag=True, default=None, help="Before flying, give the "
              "autopilot the --mavlink-key with SETUP_SIGNING (ArduPilot refuses it while "
              "armed). Use it on a trusted link, e.g. on the bench.")  # fmt: skip
@click.option("--config", "config_path", help="TOML file whose keys are these long flags.")
@click.option("--autopilot", type=click.Choice(KINDS), help="Override the autopilot detected "
              "from its HEARTBEAT.")  # fmt: skip
@click.option("--failsafe-action", type=click.Choice(ACTIONS), help="How to hand back on a "
              "failsafe: loiter, hold or rtl (default loiter). A pilot's mode change is never "
              "overridden.")  # fmt: skip
@click.option("--exit-action", type=click.Choice(ACTIONS), help="Mode to hand back in after "
              "the last link's exit (default loiter).")  # fmt: skip
@click.option("--require-source", multiple=True, type=click.Choice(SOURCES), help="A neighbour "
              "source that must stay alive, else failsafe (repeatable).")  # fmt: skip
@click.option("--require-admission", is_flag=True, default=None, help="Ask the ground for "
              "an entry slot (admission/<link>) and wait for it before entering.")  # fmt: skip
@click.option("--rate-hz", type=float, help="Step rate when no telemetry arrives, Hz (default 10); "
              "with telemetry it steps on each GLOBAL_POSITION_INT (20 Hz).")  # fmt: skip
@click.option("--connect-timeout-s", type=float, help="Seconds to wait for the autopilot's "
              "first HEARTBEAT on --mavlink, and for a Zenoh peer or router on --zenoh-connect "
              "(default 10); else one line and exit 2.")  # fmt: skip
@click.option("--heartbeat-timeout", type=float, hidden=True, help="Older name of "
              "--connect-timeout-s.")  # fmt: skip
@click.option("--lead", type=float, help="Setpoint lead time in seconds (default 1).")
@click.option("--bank-max-deg", type=float, help="Fixed-wing bank limit, deg (default 45).")
@click.option("--flight-log", metavar="FILE|DIR", help="Write what this run received and "
              "decided (protocols, neighbours, phases, APF acceleration, commands and ACKs, "
              "failsafes) as JSON Lines to FILE, or to DIR/<vehicle>-<utc>.jsonl (default DIR: "
              f"${FLIGHT_LOG_DIR_ENV} if set, else ./{DEFAULT_FLIGHT_LOG_DIR}); an existing "
              "file is never overwritten. Read it with skylane log. Schema: "
              "docs/flight-logs.md.")  # fmt: skip
@click.option("--no-flight-log", is_flag=True, default=None, help="Write no flight log.")
@click.option("--flight-log-max-mb", type=float, help="Start the next flight-log file at this "
              "size, MiB (default 16).")  # fmt: skip
@click.option("--flight-log-keep", type=int, help="Flight-log files kept, the newest "
              "(default 8; the oldest is deleted when the next one starts).")  # fmt: skip
@click.option("--tlog", metavar="FILE|DIR", help="Also write every MAVLink frame of the "
              "autopilot link, both ways, as a tlog (MAVProxy's format; mavlogdump.py reads "
              "it) to FILE or DIR/<vehicle>-<utc>.tlog.")  # fmt: skip
@click.option("--speedup", type=click.FloatRange(min=1.0), default=None,
              help="(Default 1.) For a SITL run faster than real time (ArduPilot --speedup N, "
              "PX4_SIM_SPEED_FACTOR N). With --clock wall the executor's clock runs N times "
              "faster than the wall clock; with --clock autopilot N only bounds the measured "
              "rate of the autopilot's time.")  # fmt: skip
@click.option("--clock", "clock_kind", type=click.Choice(["wall", "autopilot"]), default=None,
              help="The executor's time base (default wall). wall: Unix time (x --speedup); "
              "for a real aircraft. autopilot (SITLs): the autopilot's time_boot_ms at its "
              "measured rate, so a SITL slowed by a loaded host slows the executor with it "
              "(timeouts, rates and integrations stay in the autopilot's seconds); a SITL that "
              "stops fails safe after ~5 s of wall time (onboard/clock.py).")  # fmt: skip
def onboard(
    config_path: str | None, speedup: float | None, clock_kind: str | None, **flags: Any
) -> None:
    """Fly the link protocols of a route through one autopilot (companion computer).

    Every option can also be set in the --config TOML file under its long-flag name
    (mavlink = "udpin://0.0.0.0:14540", zenoh-connect = ["tcp/10.0.0.1:7447"]); flags given
    on the command line win. A bad config or an unreachable endpoint is one line, exit 2.
    """
    values: dict[str, Any] = {}
    toml: dict[str, Any] = _from_toml(config_path) if config_path else {}
    for key, value in toml.items():
        if key not in _CLOCK_KEYS:
            values[_KEYS[key][0]] = _convert(key, value, f"config {config_path}: ")
    if speedup is None:
        speedup = _toml_speedup(toml.get("speedup", 1.0), f"config {config_path}: ")
    if clock_kind is None:
        clock_kind = toml.get("clock", "wall")
        if clock_kind not in ("wall", "autopilot"):
            raise CommandError(f"config {config_path}: clock: must be 'wall' or 'autopilot'")
    for name, value in flags.items():
        key = name.replace("_", "-")
        if value is None or value == ():
            continue
        values[_KEYS[key][0]] = _convert(key, value, "--")
    missing = [k for k in ("mavlink", "vehicle", "network") if k not in values]
    if missing:
        raise CommandError(f"missing {', '.join('--' + m for m in missing)} (flag or config key)")
    both = flags.get("flight_log") and flags.get("no_flight_log")
    if both or (toml.get("flight-log") and toml.get("no-flight-log")):
        where = "" if both else f"config {config_path}: "
        raise CommandError(f"{where}flight-log and no-flight-log: give one of them")
    if flags.get("flight_log"):  # the command line wins over the file
        values.pop("no_flight_log", None)
    _log_paths(values)
    from onboard.config import RunnerConfig, zenoh_settings  # the executor only when running

    cfg = RunnerConfig(**values)
    if cfg.zenoh and cfg.zenoh_config is not None:
        from onboard.zenoh_io import session_config

        # a bad file is one line now, not after the autopilot's first HEARTBEAT
        session_config(zenoh_settings(cfg))
    asyncio.run(_main(cfg, speedup, clock_kind))


def _log_paths(values: dict[str, Any]) -> None:
    """Resolve --flight-log (default: a file in DEFAULT_FLIGHT_LOG_DIR) and --tlog to the
    files this run writes, and say where they are."""
    from onboard.flightlog.writer_io import resolve_path  # light: no MAVLink, no Zenoh

    now = time.time()
    if values.pop("no_flight_log", False):
        values.pop("flight_log", None)
    else:
        env_dir = os.environ.get(FLIGHT_LOG_DIR_ENV)
        default = env_dir.rstrip("/") + "/" if env_dir else DEFAULT_FLIGHT_LOG_DIR
        spec = values.get("flight_log", default)
        values["flight_log"] = str(resolve_path(spec, values["vehicle"], ".jsonl", now))
        click.echo(f"skylane onboard: flight log {values['flight_log']}")
    if "tlog" in values:
        values["tlog"] = str(resolve_path(values["tlog"], values["vehicle"], ".tlog", now))
        click.echo(f"skylane onboard: tlog {values['tlog']}")


def scaled_clock(speedup: float) -> Callable[[], float]:
    """Unix time that runs ``speedup`` times faster than the wall clock from now on."""
    t0 = time.time()
    return lambda: t0 + speedup * (time.time() - t0)


def autopilot_clock(speedup: float, rate_hz: float) -> tuple[Any, Callable[[], float]]:
    """An :class:`onboard.clock.AutopilotClock` anchored at Unix time now, whose measured
    rate is bounded by ``speedup`` (the SITL's nominal speed-up) and which extrapolates over
    at most 1.25 timer periods (``rate_hz``) per reading, and the callable reading it."""
    from onboard.clock import AutopilotClock, ClockConfig

    config = ClockConfig(max_rate=speedup, max_gap_wall_s=1.25 / rate_hz)
    ap_clock = AutopilotClock(time.time(), time.monotonic(), config)
    return ap_clock, lambda: ap_clock.now(time.monotonic())


async def _main(cfg: Any, speedup: float = 1.0, clock_kind: str = "wall") -> None:
    from onboard.startup import start

    ap_clock = None
    if clock_kind == "autopilot":
        ap_clock, clock = autopilot_clock(speedup, cfg.rate_hz)
    else:
        clock = time.time if speedup == 1.0 else scaled_clock(speedup)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    async with contextlib.AsyncExitStack() as stack:
        runner = await start(cfg, stack, clock=clock, autopilot_clock=ap_clock)
        await runner.run(stop)
