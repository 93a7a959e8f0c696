"""The onboard executor: an explicit state machine stepped by a pure function.

``step(state, inputs, now_s) -> (state, outputs)`` depends on nothing but its arguments:
no clock, no socket, no global. The runner feeds it telemetry, neighbours, protocols and the
route, and hands its outputs to the adapter (setpoints) and to Zenoh (alerts, state).

Phases (design.md §7, issue 4)::

    WAITING --(telemetry, route, protocol, grant)--> ENTERING --(inside tube)--> FOLLOWING(L)
    FOLLOWING(L) --(inside A_L ∩ A_next)--> TRANSITION(L -> next) --(inside next only)-->
    FOLLOWING(next) ... --(past the exit of the last link)--> EXITED
    any commanding phase --(failsafe)--> FAILSAFE   (terminal; the pilot or RTL has it)

``now_s`` is the executor's clock in Unix seconds (telemetry ``t_s`` use the same clock), so
protocol expiry and telemetry age are measured on one time base.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from types import MappingProxyType

import numpy as np

from onboard import failsafe as fs
from onboard import neighbours as nb
from onboard.autopilot.modes import requested_mode
from onboard.guidance import (
    GuidanceConfig,
    entering_acceleration,
    hold_guidance,
    own_in_link,
    predict_own,
    protocol_acceleration,
    speed_window,
    to_guidance,
)
from onboard.protocol_cache import ProtocolCache, Verifier, accept_unsigned, offer
from onboard.types import (
    AdmissionRequest,
    Alert,
    AutopilotKind,
    AutopilotStatus,
    Guidance,
    Inputs,
    LogLine,
    ModeRequest,
    Outputs,
    OwnTelemetry,
)
from protocols.control.potentials import wall_distances_m
from protocols.document.geometry import in_junction, inside_tube
from protocols.document.link import Link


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


def initial_state(config: ExecutorConfig) -> ExecutorState:
    return ExecutorState(route=config.route)


_STATE_FIELDS = frozenset(ExecutorState.__dataclass_fields__)


def _evolve(state: ExecutorState, **changes: object) -> ExecutorState:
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


def _absorb(
    state: ExecutorState, inputs: Inputs, now_s: float, config: ExecutorConfig
) -> tuple[ExecutorState, list[LogLine], list[Alert]]:
    """Fold this step's inputs into the state (cache, neighbours, route, acks)."""
    log: list[LogLine] = []
    alerts: list[Alert] = []
    cache, report = offer(
        state.cache, inputs.protocols, now_s, config.network, verify=config.verify
    )
    log += report.log
    alerts += report.alerts
    own_keys = frozenset({f"zenoh:{config.vehicle}"})
    table = nb.update(
        state.neighbours,
        inputs.neighbours,
        now_s,
        max_age_s=config.neighbour_max_age_s,
        ignore_keys=own_keys,
    )
    seen = dict(state.source_seen_s)
    for obs in inputs.neighbours:
        seen[obs.source] = max(seen.get(obs.source, obs.t_s), obs.t_s)
    for source, t_s in inputs.source_seen_s:
        seen[source] = max(seen.get(source, t_s), t_s)
    route = state.route
    if inputs.route is not None and inputs.route != state.route:
        if state.phase in (Phase.WAITING, Phase.EXITED, Phase.FAILSAFE):
            route = inputs.route
            log.append(LogLine(now_s, "info", f"route {','.join(route)}"))
        else:
            log.append(LogLine(now_s, "warning", "route change ignored while flying a route"))
    last_refusal = state.last_refusal
    counts: Mapping[int, int] = state.refusals_by_command
    if inputs.acks:
        tally = dict(counts)
        for ack in inputs.acks:
            if ack.accepted:
                tally.pop(ack.command, None)
            else:
                tally[ack.command] = tally.get(ack.command, 0) + 1
        counts = MappingProxyType(tally)
    for ack in inputs.acks:
        if ack.accepted:
            continue
        last_refusal = f"command {ack.command} refused with MAV_RESULT {ack.result}"
        log.append(LogLine(ack.t_s, "warning", last_refusal))
        alerts.append(Alert(ack.t_s, "command", last_refusal))
    gap = state.telemetry_gap_s
    tel, old = inputs.telemetry, state.telemetry
    if tel is not None and old is not None and tel.t_s > old.t_s:
        gap = tel.t_s - old.t_s
    new = _evolve(
        state,
        cache=cache,
        neighbours=table,
        source_seen_s=MappingProxyType(seen),
        telemetry_gap_s=gap,
        telemetry=inputs.telemetry if inputs.telemetry is not None else state.telemetry,
        status=inputs.status if inputs.status is not None else state.status,
        route=route,
        granted=state.granted | inputs.granted_links,
        refusals=max(counts.values(), default=0),
        refusals_by_command=counts,
        last_refusal=last_refusal,
    )
    return new, log, alerts


def _go(state: ExecutorState, phase: Phase, now_s: float, **changes: object) -> ExecutorState:
    return replace(state, phase=phase, phase_since_s=now_s, **changes)  # type: ignore[arg-type]


def _failsafe(
    state: ExecutorState, trigger: fs.Trigger, now_s: float, log: list[LogLine]
) -> tuple[ExecutorState, Outputs]:
    text = f"FAILSAFE {trigger.kind}: {trigger.reason}"
    action = "" if trigger.hand_back is None else f"; handing back with {trigger.hand_back}"
    log.append(LogLine(now_s, "error", text + action))
    new = _go(
        state,
        Phase.FAILSAFE,
        now_s,
        failsafe_kind=trigger.kind,
        failsafe_reason=trigger.reason,
        engaged=False,
    )
    alert = Alert(now_s, trigger.kind, trigger.reason, state.link_id)
    return new, Outputs(mode_request=trigger.hand_back, alerts=(alert,), log=tuple(log))


def step(
    state: ExecutorState, inputs: Inputs, now_s: float, config: ExecutorConfig
) -> tuple[ExecutorState, Outputs]:
    """Advance the executor by one step.

    Parameters
    ----------
    state : ExecutorState
        The previous state (:func:`initial_state` at start).
    inputs : Inputs
        What arrived since the previous step.
    now_s : float
        The executor's clock, Unix seconds.
    config : ExecutorConfig

    Returns
    -------
    (ExecutorState, Outputs)
        ``Outputs.guidance`` is set exactly when the adapter must send setpoints this step.
    """
    state, log, alerts = _absorb(state, inputs, now_s, config)
    engage_mode = requested_mode(config.autopilot, ModeRequest.ENGAGE)
    if state.phase in (Phase.EXITED, Phase.FAILSAFE):
        return state, Outputs(alerts=tuple(alerts), log=tuple(log))

    if state.phase in COMMANDING:
        # a pilot's mode change wins over everything, and hands back nothing
        trigger = fs.pilot_took_over(state.status, engage_mode, state.engaged)
        trigger = trigger or fs.stale_telemetry(
            state.telemetry, state.status, now_s, config.failsafe
        )
        trigger = trigger or fs.refused(state.refusals, state.last_refusal, config.failsafe)
        trigger = trigger or fs.lost_sources(state.source_seen_s, now_s, config.failsafe)
        link = state.cache.active(state.link_id, now_s)
        trigger = trigger or fs.protocol_unusable(
            link or state.cache.links.get(state.link_id), state.link_id, now_s, config.failsafe
        )
        if trigger is not None:
            new, out = _failsafe(state, trigger, now_s, log)
            return new, replace(out, alerts=(*alerts, *out.alerts))
    if state.phase is Phase.WAITING:
        return _waiting(state, now_s, config, log, alerts)
    return _commanding(state, now_s, config, engage_mode, log, alerts)


def _waiting(
    state: ExecutorState,
    now_s: float,
    config: ExecutorConfig,
    log: list[LogLine],
    alerts: list[Alert],
) -> tuple[ExecutorState, Outputs]:
    def stay() -> tuple[ExecutorState, Outputs]:
        return state, Outputs(alerts=tuple(alerts), log=tuple(log))

    telemetry = state.telemetry
    if telemetry is None or now_s - telemetry.t_s > config.failsafe.telemetry_timeout_s:
        return stay()
    if state.telemetry_gap_s is not None and state.telemetry_gap_s > config.stream_gap_max_s:
        return stay()  # the position stream is too slow to fly on (yet)
    if state.status is None or not state.status.armed or not state.route:
        return stay()
    first = state.route[0]
    link = state.cache.active(first, now_s)
    if link is None:
        return stay()
    window = speed_window(link, config.guidance.envelope)
    if isinstance(window, str):
        trigger = fs.Trigger("envelope", window, None)
        new, out = _failsafe(state, trigger, now_s, log)
        return new, replace(out, alerts=(*alerts, *out.alerts))
    if config.require_grant and first not in state.granted:
        # ask the ground for an entry slot (design.md §4 admission), again every retry period
        asked = state.admission_asked_s
        if asked is not None and now_s - asked < config.admission_retry_s:
            return stay()
        q, p, _ = own_in_link(telemetry, link)
        request = AdmissionRequest(
            first,
            (float(q[0]), float(q[1]), float(q[2])),
            (float(p[0]), float(p[1]), float(p[2])),
        )
        log.append(LogLine(now_s, "info", f"asking admission to {first}"))
        new = replace(state, admission_asked_s=now_s)
        return new, Outputs(alerts=tuple(alerts), log=tuple(log), admission_request=request)
    log.append(LogLine(now_s, "info", f"ENTERING {first} v{link.version}"))
    new = _go(state, Phase.ENTERING, now_s, link_id=first, route_index=0, engaged=False,
              refusals=0, refusals_by_command=MappingProxyType({}))  # fmt: skip
    return _commanding(
        new, now_s, config, requested_mode(config.autopilot, ModeRequest.ENGAGE), log, alerts
    )


def _commanding(
    state: ExecutorState,
    now_s: float,
    config: ExecutorConfig,
    engage_mode: str,
    log: list[LogLine],
    alerts: list[Alert],
) -> tuple[ExecutorState, Outputs]:
    telemetry = state.telemetry
    link = state.cache.active(state.link_id, now_s)
    assert telemetry is not None and link is not None  # checked by the failsafes
    q, p, rot = own_in_link(telemetry, link)

    # phase changes driven by where the vehicle is
    if state.phase is Phase.ENTERING and bool(inside_tube(q.reshape(1, 3), link)[0]):
        log.append(LogLine(now_s, "info", f"FOLLOWING {link.link_id}"))
        state = _go(state, Phase.FOLLOWING, now_s)
    if state.phase is Phase.FOLLOWING:
        nxt_id = (
            state.route[state.route_index + 1] if state.route_index + 1 < len(state.route) else ""
        )
        nxt = state.cache.active(nxt_id, now_s) if nxt_id else None
        if nxt is not None and bool(in_junction(q.reshape(1, 3), link, nxt)[0]):
            window = speed_window(nxt, config.guidance.envelope)
            if isinstance(window, str):
                return _fail(
                    state,
                    fs.Trigger("envelope", window, config.failsafe.action),
                    now_s,
                    log,
                    alerts,
                )
            log.append(
                LogLine(now_s, "info", f"TRANSITION {link.link_id} -> {nxt_id} v{nxt.version}")
            )
            state = _go(
                state,
                Phase.TRANSITION,
                now_s,
                from_link_id=link.link_id,
                link_id=nxt_id,
                route_index=state.route_index + 1,
            )
            link = nxt
            q, p, rot = own_in_link(telemetry, link)
        else:
            d_in = np.asarray(wall_distances_m(q.reshape(1, 3), link)).reshape(-1)
            trigger = fs.left_tube(d_in, link.link_id, config.failsafe)
            if trigger is not None:
                return _fail(state, trigger, now_s, log, alerts)
            if _past_exit(q, link):
                if nxt_id:
                    why = f"past the exit of {link.link_id} without a valid protocol for {nxt_id}"
                    return _fail(
                        state,
                        fs.Trigger("protocol", why, config.failsafe.action),
                        now_s,
                        log,
                        alerts,
                    )
                log.append(LogLine(now_s, "info", f"EXITED {link.link_id}"))
                new = _go(state, Phase.EXITED, now_s, engaged=False)
                return new, Outputs(
                    mode_request=config.exit_action, alerts=tuple(alerts), log=tuple(log)
                )
    if state.phase is Phase.TRANSITION:
        previous = state.cache.links.get(state.from_link_id)
        in_next = bool(inside_tube(q.reshape(1, 3), link)[0])
        in_prev = False
        if previous is not None:
            q_prev, _, _ = own_in_link(telemetry, previous)
            in_prev = bool(inside_tube(q_prev.reshape(1, 3), previous)[0])
        if not in_next and not in_prev:
            why = f"left both {state.from_link_id} and {link.link_id} during the transition"
            return _fail(
                state, fs.Trigger("boundary", why, config.failsafe.action), now_s, log, alerts
            )
        if in_next and not in_prev:
            log.append(LogLine(now_s, "info", f"FOLLOWING {link.link_id}"))
            state = _go(state, Phase.FOLLOWING, now_s, from_link_id="")

    window = speed_window(link, config.guidance.envelope)
    if isinstance(window, str):
        return _fail(
            state, fs.Trigger("envelope", window, config.failsafe.action), now_s, log, alerts
        )
    age_s = now_s - telemetry.t_s
    last = state.last_guidance
    if age_s > config.hold_after_s and last is not None and last.link_id == link.link_id:
        # late own telemetry (lost or delayed samples): constant velocity, no new law
        guidance = hold_guidance(last, now_s)
        state = _evolve(state, held_steps=state.held_steps + 1)
    else:
        guidance = _law(state, telemetry, q, p, rot, link, window, age_s, now_s, config)
    state = _evolve(
        state,
        speed_ref_mps=guidance.speed_mps,
        climb_ref_mps=guidance.climb_mps,
        alt_ref_m=guidance.alt_m - guidance.climb_mps * guidance.lead_s,  # alt_m's definition
        guidance_s=now_s,
        last_guidance=guidance,
    )
    state, mode_request, send = _engagement(state, now_s, config, engage_mode, log)
    q_t = (float(q[0]), float(q[1]), float(q[2]))
    p_t = (float(p[0]), float(p[1]), float(p[2]))
    out = Outputs(
        guidance=guidance if send else None,
        mode_request=mode_request,
        alerts=tuple(alerts),
        log=tuple(log),
        q_link_m=q_t,
        p_link_mps=p_t,
    )
    return state, out


def _law(
    state: ExecutorState,
    telemetry: OwnTelemetry,
    q: np.ndarray,
    p: np.ndarray,
    rot: np.ndarray,
    link: Link,
    window: tuple[float, float],
    age_s: float,
    now_s: float,
    config: ExecutorConfig,
) -> Guidance:
    """The entering law or the link's protocol, on own state predicted to ``now_s`` (where
    the neighbours are predicted too), as setpoints."""
    q_now = predict_own(q, p, age_s, config.failsafe.telemetry_timeout_s)
    if state.phase is Phase.ENTERING:
        u = entering_acceleration(q_now, p, link, config.guidance)
    else:
        q_nb = nb.positions_in_link(
            state.neighbours, q_now, link, now_s, merge_m=config.neighbour_merge_m
        )
        u = protocol_acceleration(q_now, p, q_nb, link)
    fresh = state.guidance_s is not None and 0.0 < now_s - state.guidance_s <= 1.0
    return to_guidance(
        u,
        telemetry,
        p,
        link,
        window,
        config.guidance,
        now_s,
        rot,
        speed_ref_mps=state.speed_ref_mps if fresh else None,
        climb_ref_mps=state.climb_ref_mps if fresh else None,
        alt_ref_m=state.alt_ref_m if fresh else None,
        dt_s=now_s - state.guidance_s if fresh and state.guidance_s is not None else 0.0,
    )


def _engagement(
    state: ExecutorState, now_s: float, config: ExecutorConfig, engage_mode: str, log: list[LogLine]
) -> tuple[ExecutorState, ModeRequest | None, bool]:
    """Ask for GUIDED/OFFBOARD, notice when it is on, decide whether to send setpoints now.

    PX4 refuses OFFBOARD unless setpoints already stream, so they are sent ``prestream_s``
    before the request; ArduPilot refuses GUIDED_CHANGE_* outside GUIDED, so nothing is sent
    before the mode shows.
    """
    status = state.status
    if state.engaged:
        return state, None, True
    if status is not None and status.mode == engage_mode:
        log.append(LogLine(now_s, "info", f"engaged: autopilot in {engage_mode}"))
        return replace(state, engaged=True), None, True
    px4 = config.autopilot in (AutopilotKind.PX4_MC, AutopilotKind.PX4_FW)
    stream_since = state.stream_since_s if state.stream_since_s is not None else now_s
    state = replace(state, stream_since_s=stream_since)
    if px4 and now_s - stream_since < config.prestream_s:
        return state, None, True
    asked = state.engage_requested_s
    if asked is None or now_s - asked >= config.mode_retry_s:
        log.append(LogLine(now_s, "info", f"requesting {engage_mode}"))
        return replace(state, engage_requested_s=now_s), ModeRequest.ENGAGE, px4
    return state, None, px4


def _fail(
    state: ExecutorState, trigger: fs.Trigger, now_s: float, log: list[LogLine], alerts: list[Alert]
) -> tuple[ExecutorState, Outputs]:
    new, out = _failsafe(state, trigger, now_s, log)
    return new, replace(out, alerts=(*alerts, *out.alerts))


def _past_exit(q_m: np.ndarray, link: Link) -> bool:
    """Beyond the exit face (A_exit q > b_exit for some row)."""
    values = link.exit.A @ q_m - link.exit.b_m
    return bool(np.any(values > 0.0))


__all__ = [
    "COMMANDING",
    "ExecutorConfig",
    "ExecutorState",
    "Guidance",
    "Phase",
    "initial_state",
    "step",
]
