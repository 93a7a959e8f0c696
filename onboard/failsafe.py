"""Failsafe conditions of design.md §7, each a pure check returning a :class:`Trigger` or None.

Every trigger says why, in words for a log line and an alert. A pilot's mode change always
wins: it is checked first and hands back nothing (the pilot already has the aircraft); every
other trigger hands back with the configured action (loiter / hold / RTL).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from onboard.types import AutopilotStatus, ModeRequest, OwnTelemetry
from protocols.document.link import FloatArray, Link


@dataclass(frozen=True)
class FailsafeConfig:
    """Thresholds and the hand-back action. Times in seconds."""

    telemetry_timeout_s: float = 0.5
    #: HEARTBEAT (1 Hz) silent this long while position telemetry is fresh. Liveness of the
    #: link is the 0.5 s position timeout's job; a missing HEARTBEAT only means the mode is
    #: not known afresh. On a link that loses a fraction p of its frames, k consecutive
    #: heartbeats go missing at a rate of about p^k per second: for p = 0.2, 3 s gave a
    #: false failsafe every ~2 flight minutes (0.008/s), 10 s gives one per ~300 flight
    #: hours (1e-7/s). 10 s is also PX4's datalink-loss default (COM_DL_LOSS_T); mavlink.io
    #: suggests 4-5 missed heartbeats for RF links, which still fails ~1/hour at p = 0.2.
    heartbeat_timeout_s: float = 10.0
    required_sources: tuple[str, ...] = ()
    source_timeout_s: float = 3.0
    action: ModeRequest = ModeRequest.LOITER
    max_refusals: int = 3


@dataclass(frozen=True)
class Trigger:
    """Why the executor stops commanding; ``hand_back`` is None when the pilot took over."""

    kind: str  # alert kind: pilot, stale_telemetry, protocol, neighbours, boundary, command...
    reason: str
    hand_back: ModeRequest | None


def pilot_took_over(
    status: AutopilotStatus | None, engage_mode: str, engaged: bool
) -> Trigger | None:
    """The autopilot left the mode we engaged (or was disarmed): the pilot has it."""
    if not engaged or status is None:
        return None
    if status.mode != engage_mode:
        return Trigger("pilot", f"mode changed to {status.mode} (not by skylane)", None)
    if not status.armed:
        return Trigger("pilot", "vehicle disarmed", None)
    return None


def stale_telemetry(
    telemetry: OwnTelemetry | None,
    status: AutopilotStatus | None,
    now_s: float,
    cfg: FailsafeConfig,
) -> Trigger | None:
    """Own position older than ``telemetry_timeout_s`` or HEARTBEAT older than its timeout."""
    if telemetry is None:
        return Trigger("stale_telemetry", "no position telemetry", cfg.action)
    age = now_s - telemetry.t_s
    if age > cfg.telemetry_timeout_s:
        return Trigger(
            "stale_telemetry",
            f"position telemetry {age:.2f} s old (limit {cfg.telemetry_timeout_s} s)",
            cfg.action,
        )
    if status is None or now_s - status.t_s > cfg.heartbeat_timeout_s:
        return Trigger("stale_telemetry", "autopilot HEARTBEAT lost", cfg.action)
    return None


def protocol_unusable(
    link: Link | None, link_id: str, now_unix_s: float, cfg: FailsafeConfig
) -> Trigger | None:
    """The protocol being flown is missing or past its expiry."""
    if link is None:
        return Trigger("protocol", f"no valid protocol for {link_id}", cfg.action)
    if link.valid_until_unix_s <= now_unix_s:
        return Trigger(
            "protocol",
            f"protocol {link_id} v{link.version} expired at {link.valid_until_unix_s:.0f}",
            cfg.action,
        )
    return None


def lost_sources(
    source_seen_s: Mapping[str, float], now_s: float, cfg: FailsafeConfig
) -> Trigger | None:
    """A required neighbour source (adsb, obstacle, zenoh) silent for ``source_timeout_s``."""
    for source in cfg.required_sources:
        seen = source_seen_s.get(source)
        if seen is None or now_s - seen > cfg.source_timeout_s:
            when = "never seen" if seen is None else f"silent for {now_s - seen:.1f} s"
            return Trigger("neighbours", f"neighbour source {source} {when}", cfg.action)
    return None


def left_tube(d_in_m: FloatArray, link_id: str, cfg: FailsafeConfig) -> Trigger | None:
    """Outside a wall of the tube (some d_in < 0)."""
    if d_in_m.size and float(np.min(d_in_m)) < 0.0:
        worst = int(np.argmin(d_in_m))
        return Trigger(
            "boundary",
            f"left link {link_id}: {-float(d_in_m[worst]):.1f} m beyond wall {worst}",
            cfg.action,
        )
    return None


def refused(refusals: int, last_reason: str, cfg: FailsafeConfig) -> Trigger | None:
    """The autopilot refused ``max_refusals`` commands in a row."""
    if refusals >= cfg.max_refusals:
        return Trigger(
            "command", f"{refusals} commands refused in a row: {last_reason}", cfg.action
        )
    return None
