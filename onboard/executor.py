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
protocol expiry and telemetry age are measured on one time base. The phases, the
configuration and the state are :mod:`onboard.state`'s (re-exported here).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from types import MappingProxyType

import numpy as np

from onboard import failsafe as fs
from onboard import link_floats
from onboard import neighbours as nb
from onboard.autopilot.modes import requested_mode
from onboard.guidance import (
    entering_acceleration,
    hold_guidance,
    own_in_link,
    predict_own,
    protocol_acceleration,
    speed_window,
    to_guidance,
)
from onboard.link_floats import Mat3, Vec3
from onboard.protocol_cache import offer
from onboard.state import (
    COMMANDING,
    ExecutorConfig,
    ExecutorState,
    Phase,
    evolve,
)
from onboard.types import (
    AdmissionRequest,
    Alert,
    AutopilotKind,
    Guidance,
    Inputs,
    LogLine,
    ModeRequest,
    Outputs,
    OwnTelemetry,
)
from protocols.document.link import Link
from protocols.wire.mavlink_ids import Cmd

#: how far the clock may step back between two steps and still be one time line, s
CLOCK_BACKSTEP_S = 0.1


def _absorb(
    state: ExecutorState, inputs: Inputs, now_s: float, config: ExecutorConfig
) -> tuple[ExecutorState, list[LogLine], list[Alert]]:
    """Fold this step's inputs into the state (cache, neighbours, route, acks)."""
    log: list[LogLine] = []
    alerts: list[Alert] = []
    cache = state.cache
    if inputs.protocols:  # (offer() of nothing is the cache as it was, and no report)
        cache, report = offer(cache, inputs.protocols, now_s, config.network, verify=config.verify)
        log += report.log
        alerts += report.alerts
    # (the common step brings no sighting: nothing to copy or to build for it)
    own_keys = frozenset({f"zenoh:{config.vehicle}"}) if inputs.neighbours else frozenset()
    table = nb.update(
        state.neighbours,
        inputs.neighbours,
        now_s,
        max_age_s=config.neighbour_max_age_s,
        ignore_keys=own_keys,
    )
    source_seen_s = state.source_seen_s
    if inputs.neighbours or inputs.source_seen_s:
        seen = dict(source_seen_s)
        for obs in inputs.neighbours:
            seen[obs.source] = max(seen.get(obs.source, obs.t_s), obs.t_s)
        for source, t_s in inputs.source_seen_s:
            seen[source] = max(seen.get(source, t_s), t_s)
        source_seen_s = MappingProxyType(seen)
    route = state.route
    if inputs.route is not None and inputs.route != state.route:
        if state.phase in (Phase.WAITING, Phase.EXITED, Phase.FAILSAFE):
            route = inputs.route
            log.append(LogLine(now_s, "info", f"route {','.join(route)}"))
        else:
            log.append(LogLine(now_s, "warning", "route change ignored while flying a route"))
    last_refusal = state.last_refusal
    counts: Mapping[int, int] = state.refusals_by_command
    # Once the executor has handed back (EXITED, FAILSAFE) the setpoints still in flight reach
    # an autopilot that has left GUIDED and are refused (ArduPilot: MAV_RESULT_FAILED outside
    # GUIDED). That is the hand-back working, not a fault: an info line, no alert, no count.
    # (A 30-minute lossy demo raised a `command` alert after most exits: the jittered link
    # delivered the last GUIDED_CHANGE_* after the LOITER request.)
    # The hand-back's own DO_SET_MODE is still counted and alerted.
    acks = inputs.acks
    if state.phase in (Phase.EXITED, Phase.FAILSAFE):
        late = [a for a in acks if not a.accepted and a.command != Cmd.DO_SET_MODE]
        for ack in late:
            log.append(LogLine(ack.t_s, "info", f"command {ack.command} sent before the "
                               f"hand-back refused with MAV_RESULT {ack.result}"))  # fmt: skip
        acks = tuple(a for a in acks if a not in late)
    if acks:
        tally = dict(counts)
        for ack in acks:
            if ack.accepted:
                tally.pop(ack.command, None)
            else:
                tally[ack.command] = tally.get(ack.command, 0) + 1
        counts = MappingProxyType(tally)
    for ack in acks:
        if ack.accepted:
            continue
        last_refusal = f"command {ack.command} refused with MAV_RESULT {ack.result}"
        log.append(LogLine(ack.t_s, "warning", last_refusal))
        alerts.append(Alert(ack.t_s, "command", last_refusal))
    gap = state.telemetry_gap_s
    tel, old = inputs.telemetry, state.telemetry
    if tel is not None and old is not None and tel.t_s > old.t_s:
        gap = tel.t_s - old.t_s
    new = evolve(
        state,
        cache=cache,
        neighbours=table,
        source_seen_s=source_seen_s,
        telemetry_gap_s=gap,
        telemetry=inputs.telemetry if inputs.telemetry is not None else state.telemetry,
        status=inputs.status if inputs.status is not None else state.status,
        route=route,
        granted=state.granted | inputs.granted_links if inputs.granted_links else state.granted,
        refusals=max(counts.values(), default=0),
        refusals_by_command=counts,
        last_refusal=last_refusal,
    )
    return new, log, alerts


def _go(state: ExecutorState, phase: Phase, now_s: float, **changes: object) -> ExecutorState:
    return replace(state, phase=phase, phase_since_s=now_s, **changes)  # type: ignore[arg-type]


def _fail(
    state: ExecutorState, trigger: fs.Trigger, now_s: float, log: list[LogLine], alerts: list[Alert]
) -> tuple[ExecutorState, Outputs]:
    """Go to FAILSAFE: log it, alert after this step's other ``alerts``, hand back as told."""
    text = f"FAILSAFE {trigger.kind}: {trigger.reason}"
    action = "" if trigger.hand_back is None else f"; handing back with {trigger.hand_back}"
    if trigger.kind == "pilot":  # a mode set by a GCS or the RC: nothing more is sent
        action = "; the pilot has the aircraft: no more commands"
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
    return new, Outputs(mode_request=trigger.hand_back, alerts=(*alerts, alert), log=tuple(log))


def _abort(
    state: ExecutorState,
    kind: str,
    why: str,
    now_s: float,
    config: ExecutorConfig,
    log: list[LogLine],
    alerts: list[Alert],
) -> tuple[ExecutorState, Outputs]:
    """:func:`_fail` while commanding: hand back with the configured failsafe action."""
    return _fail(state, fs.Trigger(kind, why, config.failsafe.action), now_s, log, alerts)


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
    state = _watch_ground(state, now_s, config, log)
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
            return _fail(state, trigger, now_s, log, alerts)
    if state.phase is Phase.WAITING:
        return _waiting(state, now_s, config, log, alerts)
    return _commanding(state, now_s, config, engage_mode, log, alerts)


def _watch_ground(
    state: ExecutorState, now_s: float, config: ExecutorConfig, log: list[LogLine]
) -> ExecutorState:
    """Note a ground outage and its end (source ``ground``: its liveliness token).

    Nothing else changes: through an outage the executor flies the protocol it holds until
    its ``valid_until`` (then the protocol failsafe, as without a ground), with neighbours
    from ADS-B and the vehicles it still hears; when the ground is back, the Zenoh edge asks
    again for the protocols and the route (a late joiner), which the cache takes only if
    newer (a restarted ground that resumed its journal publishes the same version).
    """
    seen = state.source_seen_s.get("ground")
    if seen is None:
        return state
    silent = now_s - seen > config.ground_silent_after_s
    if silent and state.ground_silent_since_s is None:
        lid = state.link_id or (state.route[0] if state.route else "")
        link = state.cache.links.get(lid)
        held = (
            "no protocol held yet"
            if link is None
            else f"flying {lid} v{link.version} as held until its valid_until "
            f"({link.valid_until_unix_s - now_s:.0f} s left), then the protocol failsafe"
        )
        log.append(LogLine(now_s, "warning", f"ground silent for {now_s - seen:.1f} s: {held}"))
        return evolve(state, ground_silent_since_s=seen)
    if not silent and state.ground_silent_since_s is not None:
        out_s = now_s - state.ground_silent_since_s
        log.append(LogLine(now_s, "warning", f"ground back after {out_s:.1f} s: protocols and "
                           "route asked again (late joiner)"))  # fmt: skip
        return evolve(state, ground_silent_since_s=None)
    return state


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
        return _fail(state, fs.Trigger("envelope", window, None), now_s, log, alerts)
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
    # the step's geometry on floats (onboard.link_floats: equal to the numpy references)
    lf = link_floats.of(link)
    q, p, rot = _own(telemetry, lf)

    # phase changes driven by where the vehicle is
    if state.phase is Phase.ENTERING and link_floats.inside_tube(lf, q):
        log.append(LogLine(now_s, "info", f"FOLLOWING {link.link_id}"))
        state = _go(state, Phase.FOLLOWING, now_s)
    if state.phase is Phase.FOLLOWING:
        nxt_id = (
            state.route[state.route_index + 1] if state.route_index + 1 < len(state.route) else ""
        )
        nxt = state.cache.active(nxt_id, now_s) if nxt_id else None
        if nxt is not None and link_floats.in_junction(lf, link_floats.of(nxt), q):
            window = speed_window(nxt, config.guidance.envelope)
            if isinstance(window, str):
                return _abort(state, "envelope", window, now_s, config, log, alerts)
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
            lf = link_floats.of(link)
            q, p, rot = _own(telemetry, lf)
        else:
            d_in = link_floats.wall_distances(lf, q)
            if any(d < 0.0 for d in d_in):  # fs.left_tube's own test, and its words
                trigger = fs.left_tube(np.array(d_in), link.link_id, config.failsafe)
                if trigger is not None:
                    return _fail(state, trigger, now_s, log, alerts)
            if link_floats.past_exit(lf, q):
                if nxt_id:
                    why = f"past the exit of {link.link_id} without a valid protocol for {nxt_id}"
                    return _abort(state, "protocol", why, now_s, config, log, alerts)
                log.append(LogLine(now_s, "info", f"EXITED {link.link_id}"))
                new = _go(state, Phase.EXITED, now_s, engaged=False)
                return new, Outputs(
                    mode_request=config.exit_action, alerts=tuple(alerts), log=tuple(log)
                )
    if state.phase is Phase.TRANSITION:
        previous = state.cache.links.get(state.from_link_id)
        in_next = link_floats.inside_tube(lf, q)
        in_prev = False
        if previous is not None:
            lf_prev = link_floats.of(previous)
            q_prev, _, _ = _own(telemetry, lf_prev)
            in_prev = link_floats.inside_tube(lf_prev, q_prev)
        if not in_next and not in_prev:
            why = f"left both {state.from_link_id} and {link.link_id} during the transition"
            return _abort(state, "boundary", why, now_s, config, log, alerts)
        if in_next and not in_prev:
            log.append(LogLine(now_s, "info", f"FOLLOWING {link.link_id}"))
            state = _go(state, Phase.FOLLOWING, now_s, from_link_id="")

    window = speed_window(link, config.guidance.envelope)
    if isinstance(window, str):
        return _abort(state, "envelope", window, now_s, config, log, alerts)
    age_s = now_s - telemetry.t_s
    last = state.last_guidance
    if age_s > config.hold_after_s and last is not None and last.link_id == link.link_id:
        # late own telemetry (lost or delayed samples): constant velocity, no new law
        guidance = hold_guidance(last, now_s)
        state = evolve(state, held_steps=state.held_steps + 1)
    else:
        guidance = _law(state, telemetry, q, p, rot, link, window, age_s, now_s, config)
    state = evolve(
        state,
        speed_ref_mps=guidance.speed_mps,
        climb_ref_mps=guidance.climb_mps,
        alt_ref_m=guidance.alt_m - guidance.climb_mps * guidance.lead_s,  # alt_m's definition
        guidance_s=now_s,
        last_guidance=guidance,
    )
    state, mode_request, send = _engagement(state, now_s, config, engage_mode, log)
    out = Outputs(
        guidance=guidance if send else None,
        mode_request=mode_request,
        alerts=tuple(alerts),
        log=tuple(log),
        q_link_m=q,
        p_link_mps=p,
    )
    return state, out


def _own(telemetry: OwnTelemetry, lf: link_floats.LinkFloats) -> tuple[Vec3, Vec3, Mat3]:
    """Own position, velocity and NED rotation in the link frame (guidance.own_in_link)."""
    t = telemetry
    return link_floats.own_state(lf, t.lat_deg, t.lon_deg, t.alt_m, t.vel_ned_mps)


def _law(
    state: ExecutorState,
    telemetry: OwnTelemetry,
    q: Vec3,
    p: Vec3,
    rot: Mat3,
    link: Link,
    window: tuple[float, float],
    age_s: float,
    now_s: float,
    config: ExecutorConfig,
) -> Guidance:
    """The entering law or the link's protocol, on own state predicted to ``now_s`` (where
    the neighbours are predicted too), as setpoints."""
    q_now = predict_own(q, p, age_s, config.failsafe.telemetry_timeout_s)
    gain = link.K_per_s  # the law's velocity gain, for the speed reference (to_guidance)
    if state.phase is Phase.ENTERING:
        u = entering_acceleration(np.array(q_now), np.array(p), link, config.guidance)
        gain = config.guidance.enter_gain_per_s
    else:
        q_nb = nb.positions_as_floats(
            state.neighbours, q_now, link, now_s, merge_m=config.neighbour_merge_m
        )
        u = protocol_acceleration(q_now, p, q_nb, link)
    # the references go on from the last guidance unless it is over a second old. A step on
    # the same clock reading, or one a little behind it (the demo's shared clock stalls with
    # a starved SITL and its extrapolation may step back by up to 50 ms), adds nothing; it
    # used to reset them to v + a lead, which held a fixed-wing at its speed (issue 18)
    since_s = None if state.guidance_s is None else now_s - state.guidance_s
    fresh = since_s is not None and -CLOCK_BACKSTEP_S <= since_s <= 1.0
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
        dt_s=max(since_s, 0.0) if fresh and since_s is not None else 0.0,
        speed_gain_per_s=gain,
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
