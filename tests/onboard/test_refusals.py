"""Refused commands count per command: one command refused forever fails safe even while the
autopilot accepts the others (ArduPlane gets three GUIDED_CHANGE_* per step; the real one
refused _SPEED above AIRSPEED_MAX while it accepted _ALTITUDE and _HEADING)."""

from __future__ import annotations

from test_executor import Flight, config

from onboard.state import Phase
from onboard.types import CommandAck

SPEED, ALTITUDE, HEADING = 43000, 43001, 43002
FAILED, ACCEPTED = 4, 0


def test_one_command_refused_forever_fails_safe_among_accepted_ones(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    max_refusals = f.cfg.failsafe.max_refusals
    for i in range(max_refusals):
        acks = (CommandAck(f.now, SPEED, FAILED), CommandAck(f.now, ALTITUDE, ACCEPTED),
                CommandAck(f.now, HEADING, ACCEPTED))  # fmt: skip
        out = f.run((100, 0, 0), (10, 0, 0), acks=acks)
        assert (f.state.phase is Phase.FAILSAFE) == (i == max_refusals - 1)
    assert f.state.failsafe_kind == "command" and "43000" in f.state.failsafe_reason
    assert out.mode_request is not None  # handed back with the failsafe action


def test_an_accept_resets_only_its_own_command(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    # SPEED and HEADING refused alternately with accepts of the other: neither reaches 3
    for command, other in ((SPEED, HEADING), (HEADING, SPEED)) * 2:
        f.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(f.now, command, FAILED),
                                             CommandAck(f.now, other, ACCEPTED)))  # fmt: skip
    assert f.state.phase is Phase.FOLLOWING
    assert dict(f.state.refusals_by_command) == {HEADING: 1}
    # two refusals of SPEED, one accept of SPEED, two more: still not three in a row
    for result in (FAILED, FAILED, ACCEPTED, FAILED, FAILED):
        f.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(f.now, SPEED, result),))
    assert f.state.phase is Phase.FOLLOWING and f.state.refusals == 2


def test_setpoints_refused_after_the_hand_back_are_no_alert_but_its_mode_command_is(
    make_doc,
) -> None:  # type: ignore[no-untyped-def]
    """In-flight GUIDED_CHANGE_* reach an autopilot that already left GUIDED (a jittered link
    delivers them after the hand-back's DO_SET_MODE): refused as they should be, an info line,
    not a `command` alert; a refused DO_SET_MODE after the hand-back still is one."""
    f = Flight(config(), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    for _ in range(f.cfg.failsafe.max_refusals):
        f.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(f.now, SPEED, FAILED),))
    assert f.state.phase is Phase.FAILSAFE
    late = (CommandAck(f.now, ALTITUDE, FAILED), CommandAck(f.now, HEADING, FAILED))
    out = f.run((100, 0, 0), (10, 0, 0), acks=late)
    assert not [a for a in out.alerts if a.kind == "command"]
    assert [x for x in out.log if x.level == "info" and "before the hand-back" in x.text]
    assert f.state.refusals_by_command.get(ALTITUDE) is None
    out = f.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(f.now, 176, FAILED),))
    assert [a for a in out.alerts if a.kind == "command" and "176" in a.reason]
