"""The executor's phases, its configuration and the state it keeps between steps.

Frozen dataclasses only (design.md: no hidden state): :class:`ExecutorConfig` is fixed for a
run, :class:`ExecutorState` is what :func:`onboard.executor.step` takes and returns, and
:func:`evolve` is its cheap copy-with-changes. The phases and their transitions are described
in :mod:`onboard.executor`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType

from onboard import failsafe as fs
from onboard import neighbours as nb
from onboard.guidance import GuidanceConfig
from onboard.protocol_cache import ProtocolCache, Verifier, accept_unsigned
from onboard.types import AutopilotKind, AutopilotStatus, Guidance, ModeRequest, OwnTelemetry


class Phase(StrEnum):
    WAITING = "WAITING"
    ENTERING = "ENTERING"
    FOLLOWING = "FOLLOWING"
    TRANSITION = "TRANSITION"
    EXITED = "EXITED"
    FAILSAFE = "FAILSAFE"


COMMANDING = (Phase.ENTERING, Phase.FOLLOWING, Phase.TRANSITION)


@dataclass(frozen=True)
class ExecutorConfig:
    """Static configuration of one executor."""

    vehicle: str
    network: str
    autopilot: AutopilotKind
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    failsafe: fs.FailsafeConfig = field(default_factory=fs.FailsafeConfig)
    exit_action: ModeRequest = ModeRequest.LOITER
    neighbour_max_age_s: float = 2.0
    neighbour_merge_m: float = 1.0
    #: own telemetry older than this (3 periods of the 20 Hz stream: two samples lost in a
    #: row) is late: the executor holds its last setpoints (constant velocity, see
    #: guidance.hold_guidance) until fresh telemetry or the stale-telemetry failsafe
    hold_after_s: float = 0.15
    #: WAITING does not start commanding while the last gap between own positions is longer
    #: than this (half the stale-telemetry limit): a stream still at the autopilot's default
    #: ~1 Hz (its rate request lost on a bad link) would trip that failsafe at once
    stream_gap_max_s: float = 0.25
    require_grant: bool = False  # wait in WAITING for an admission grant of the first link
    admission_retry_s: float = 5.0
    prestream_s: float = 1.0  # PX4: stream setpoints this long before asking for OFFBOARD
    mode_retry_s: float = 2.0
    route: tuple[str, ...] = ()  # fixed route (--route); a Zenoh route replaces it
    #: the ground's liveliness token gone this long: a ground outage (the executor flies on
    #: the protocol it holds until its valid_until, then the protocol failsafe)
    ground_silent_after_s: float = 1.0
    verify: Verifier = field(default=accept_unsigned, compare=False)


@dataclass(frozen=True)
class ExecutorState:
    """Everything the executor remembers between steps."""

    phase: Phase = Phase.WAITING
    link_id: str = ""  # link being flown (ENTERING: the first link of the route)
    from_link_id: str = ""  # TRANSITION: the link being left
    route: tuple[str, ...] = ()
    route_index: int = 0
    cache: ProtocolCache = field(default_factory=ProtocolCache)
    neighbours: nb.NeighbourTable = field(default_factory=nb.NeighbourTable)
    telemetry: OwnTelemetry | None = None
    status: AutopilotStatus | None = None
    source_seen_s: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    engaged: bool = False
    engage_requested_s: float | None = None
    stream_since_s: float | None = None
    granted: frozenset[str] = frozenset()
    admission_asked_s: float | None = None
    refusals: int = 0  # the most consecutive refusals of any one command
    # consecutive refusals per MAV_CMD: an ACCEPTED ack resets only its own command's count,
    # so one command refused forever (ArduPlane's GUIDED_CHANGE_SPEED above AIRSPEED_MAX,
    # while _ALTITUDE and _HEADING of the same step are accepted) still fails safe
    refusals_by_command: Mapping[int, int] = field(default_factory=lambda: MappingProxyType({}))
    last_refusal: str = ""
    failsafe_kind: str = ""
    failsafe_reason: str = ""
    phase_since_s: float = 0.0
    speed_ref_mps: float | None = None  # fixed-wing speed reference (see guidance.to_guidance)
    climb_ref_mps: float | None = None  # fixed-wing climb and altitude references (same)
    alt_ref_m: float | None = None
    guidance_s: float | None = None  # time of the last guidance
    last_guidance: Guidance | None = None  # held while own telemetry is late
    held_steps: int = 0  # steps that held the last setpoints (telemetry late), in total
    telemetry_gap_s: float | None = None  # between the last two own positions received
    #: the ground station is out (no liveliness since this time, executor clock), else None
    ground_silent_since_s: float | None = None


def initial_state(config: ExecutorConfig) -> ExecutorState:
    return ExecutorState(route=config.route)


_STATE_FIELDS = frozenset(ExecutorState.__dataclass_fields__)


def evolve(state: ExecutorState, **changes: object) -> ExecutorState:
    """``dataclasses.replace`` for the state, without its per-call field introspection (the
    state has no ``__post_init__``, so copying the fields is the same); runs every step."""
    unknown = changes.keys() - _STATE_FIELDS
    if unknown:
        raise TypeError(f"ExecutorState has no field {sorted(unknown)}")
    new = object.__new__(ExecutorState)
    fields = new.__dict__
    fields.update(state.__dict__)
    fields.update(changes)
    return new
