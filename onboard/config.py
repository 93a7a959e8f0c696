"""What ``skylane onboard`` is told, and what it makes of it before flying.

:class:`RunnerConfig` holds every flag (or TOML key, see ``skylane.commands.onboard``);
:func:`executor_config` turns it into the pure executor's configuration for the autopilot
met, :func:`protocol_verifier` into the check every received protocol passes, and
:func:`read_protocol_files` loads ``--protocol`` documents. :func:`zenoh_settings` is the
Zenoh side of the flags (``protocols.wire.zenoh_config``), :func:`flight_log_header` what the
flight log says of the run in its first record.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from onboard.autopilot.adapters import Adapter
from onboard.failsafe import FailsafeConfig
from onboard.guidance import GuidanceConfig
from onboard.protocol_cache import Verifier, accept_unsigned, offer_from_bytes
from onboard.state import ExecutorConfig
from onboard.types import AutopilotKind, ModeRequest, ProtocolOffer
from protocols.control.kinematics import FixedWingLimits
from protocols.wire.keys import TrustStore
from protocols.wire.signing import envelope_verifier
from protocols.wire.zenoh_config import ZenohSettings

log = logging.getLogger("skylane.onboard")

#: ArduPlane turns toward a GUIDED_CHANGE_HEADING course at ~0.30/s x the course error
#: (measured on the real ArduPlane SITL: docs/real-autopilots.md, sitl/core.py
#: ARDUPLANE_RESPONSE), so its course target lies turn_rate / 0.30 ahead
#: (onboard.guidance.GuidanceConfig.course_lead_s)
ARDUPLANE_COURSE_LEAD_S = 1.0 / 0.30


@dataclass(frozen=True)
class RunnerConfig:
    """Everything ``skylane onboard`` is told (flags or TOML)."""

    mavlink: str
    vehicle: str
    network: str
    route: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh: bool = True
    zenoh_config: str | None = None  # --zenoh-config: a Zenoh JSON5 file (TLS, ACL client)
    protocol_files: tuple[str, ...] = ()
    trust_dir: str | None = None  # --trust: fly only protocols signed by a key in it
    autopilot: AutopilotKind | None = None
    failsafe_action: ModeRequest = ModeRequest.LOITER
    exit_action: ModeRequest = ModeRequest.LOITER
    required_sources: tuple[str, ...] = ()
    require_admission: bool = False
    rate_hz: float = 10.0
    max_rate_hz: float = 50.0
    state_rate_hz: float = 10.0
    connect_timeout_s: float = 10.0  # first HEARTBEAT; first Zenoh peer (--zenoh-connect)
    param_timeout_s: float = 3.0
    watchdog_s: float = 1.0
    lead_s: float = 1.0
    bank_max_deg: float = 45.0
    climb_max_mps: float = 5.0
    sink_max_mps: float = 5.0
    accel_max_mps2: float = 3.0
    # --mavlink-key: MAVLink 2 signing key file; sign everything, accept only signed frames
    mavlink_key: str | None = None
    setup_signing: bool = False  # --setup-signing: first give the autopilot the key
    # --flight-log: the JSON Lines file of what this run received and decided (None: no log;
    # the command line resolves a directory and the default, onboard.flightlog.writer_io)
    flight_log: str | None = None
    flight_log_max_mb: float = 16.0  # --flight-log-max-mb: rotate at this size, MiB
    flight_log_keep: int = 8  # --flight-log-keep: newest files kept
    tlog: str | None = None  # --tlog: every MAVLink frame of the autopilot link


def protocol_verifier(cfg: RunnerConfig) -> Verifier:
    """What checks a received protocol: the ``--trust`` store's signatures, or nothing.

    With ``trust_dir``: :func:`protocols.wire.signing.envelope_verifier` over a
    :class:`protocols.wire.keys.TrustStore`, which re-reads the directory when it changes (a
    ``.pub`` deleted stops being trusted at the next document, no restart); unsigned
    documents are refused. Without: every document is accepted, and a warning says so once.

    Raises
    ------
    KeyFileError
        If ``trust_dir`` is not a directory (one line, exit 2).
    """
    if cfg.trust_dir is None:
        log.warning(
            "%s: no --trust DIR: protocols are NOT verified (unsigned documents accepted)",
            cfg.vehicle,
        )
        return accept_unsigned
    store = TrustStore(cfg.trust_dir)
    log.info("%s: trusting keys %s from %s", cfg.vehicle, sorted(store), cfg.trust_dir)
    if not len(store):
        log.warning("%s: trust store %s holds no key: every protocol is refused", cfg.vehicle,
                    cfg.trust_dir)  # fmt: skip
    return envelope_verifier(store)


def executor_config(
    cfg: RunnerConfig,
    kind: AutopilotKind,
    adapter: Adapter,
    verify: Verifier = accept_unsigned,
) -> ExecutorConfig:
    """The pure executor's configuration for this vehicle and autopilot."""
    env = adapter.envelope
    limits = FixedWingLimits(
        v_min_mps=env.v_min_mps if env else 1.0,
        v_max_mps=env.v_max_mps if env else 100.0,
        bank_max_rad=math.radians(cfg.bank_max_deg),
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
        accel_max_mps2=cfg.accel_max_mps2,
    )
    guidance = GuidanceConfig(
        lead_s=cfg.lead_s,
        course_lead_s=ARDUPLANE_COURSE_LEAD_S if kind is AutopilotKind.ARDUPLANE else None,
        fixed_wing=kind.is_fixed_wing,
        limits=limits if kind.is_fixed_wing else None,
        envelope=env,
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
    )
    return ExecutorConfig(
        vehicle=cfg.vehicle,
        network=cfg.network,
        autopilot=kind,
        guidance=guidance,
        failsafe=FailsafeConfig(action=cfg.failsafe_action, required_sources=cfg.required_sources),
        exit_action=cfg.exit_action,
        route=cfg.route,
        require_grant=cfg.require_admission,
        verify=verify,
    )


def read_protocol_files(paths: Sequence[str], now_s: float) -> list[ProtocolOffer]:
    """Protocol documents from files (offline use and tests); unreadable = OSError."""
    return [offer_from_bytes(now_s, path, Path(path).read_bytes()) for path in paths]


def zenoh_settings(cfg: RunnerConfig) -> ZenohSettings:
    """The Zenoh endpoints and config file of ``cfg`` (raises ``EndpointError`` on a
    malformed endpoint)."""
    return ZenohSettings(
        connect=cfg.zenoh_connect, listen=cfg.zenoh_listen, config_file=cfg.zenoh_config
    )


def flight_log_header(cfg: RunnerConfig, flight: str, started_unix_s: float) -> dict[str, object]:
    """The run's fields of every flight-log header (docs/flight-logs.md)."""
    from importlib import metadata

    try:
        version = metadata.version("skylane")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return {
        "flight": flight,
        "vehicle": cfg.vehicle,
        "network": cfg.network,
        "software": f"skylane {version}",
        "started_unix_s": started_unix_s,
        "config": {
            "mavlink": cfg.mavlink,
            "route": list(cfg.route),
            "autopilot": None if cfg.autopilot is None else str(cfg.autopilot),
            "failsafe_action": str(cfg.failsafe_action),
            "exit_action": str(cfg.exit_action),
            "required_sources": list(cfg.required_sources),
            "require_admission": cfg.require_admission,
            "trust": cfg.trust_dir is not None,
            "mavlink_signed": cfg.mavlink_key is not None,
            "zenoh": cfg.zenoh,
            "lead_s": cfg.lead_s,
        },
    }
