"""An executor through a ground outage (issue 18 item 3), on the pure step: it keeps flying
the protocol it holds, says in its state that the ground is gone, takes the ground back
without a jump in its commands, and fails safe the documented way when the protocol expires
during the outage."""

from __future__ import annotations

from typing import Any

import numpy as np

from onboard.executor import step
from onboard.state import Phase
from onboard.types import AutopilotStatus, Inputs
from tests.onboard.test_executor import T0, Flight, config, telemetry


def run(f: Flight, q: Any, p: Any, ground_seen_s: float | None) -> Any:
    """One 10 Hz step, with the ground's liveliness as the Zenoh edge reports it."""
    link = f.links["L1"]
    seen = () if ground_seen_s is None else (("ground", ground_seen_s),)
    inputs = Inputs(
        telemetry=telemetry(link, q, p, f.now),
        status=AutopilotStatus(f.now, f.mode, True, f.cfg.autopilot),
        protocols=tuple(f.pending),
        source_seen_s=seen,
    )
    f.pending = []
    f.state, out = step(f.state, inputs, f.now, f.cfg)
    f.now += 0.1
    return out


def fly(f: Flight, seconds: float, ground: str, q0: list[float]) -> list[Any]:
    """Fly straight at 10 m/s along x; ``ground`` up (seen now) or down (seen at T0 + 1)."""
    outs = []
    for _ in range(round(seconds / 0.1)):
        x = q0[0] + 10.0 * (f.now - T0)
        outs.append(run(f, (x, q0[1], q0[2]), (10, 0, 0), f.now if ground == "up" else T0 + 1.0))
    return outs


def test_flies_on_through_the_outage_and_says_so(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc(valid_until_unix_s=T0 + 600)], mode="GUIDED")
    before = fly(f, 1.0, "up", [100.0, 5.0, 0.0])
    assert f.state.phase is Phase.FOLLOWING and f.state.ground_silent_since_s is None
    during = fly(f, 20.0, "down", [100.0, 5.0, 0.0])
    assert f.state.phase is Phase.FOLLOWING  # no failsafe: the protocol is valid for 10 min
    assert f.state.ground_silent_since_s == T0 + 1.0
    lines = [ln.text for o in during for ln in o.log]
    assert any("ground silent" in t and "L1 v1" in t and "valid_until" in t for t in lines)
    assert all(o.guidance is not None for o in during)  # commanded throughout
    after = fly(f, 1.0, "up", [100.0, 5.0, 0.0])
    assert f.state.ground_silent_since_s is None
    assert any("ground back" in ln.text for o in after for ln in o.log)
    # no jump: the speed and course commanded across the outage change as before it
    speeds = np.array([o.guidance.speed_mps for o in before + during + after])
    courses = np.array([o.guidance.course_deg for o in before + during + after])
    assert np.max(np.abs(np.diff(speeds))) <= np.max(np.abs(np.diff(speeds[:10]))) + 0.05
    assert np.max(np.abs(np.diff(courses))) <= 1.0


def test_a_protocol_that_expires_during_the_outage_ends_in_the_failsafe(make_doc) -> None:  # type: ignore[no-untyped-def]
    cfg = config()
    f = Flight(cfg, [make_doc(valid_until_unix_s=T0 + 5.0)], mode="GUIDED")
    fly(f, 1.0, "up", [100.0, 5.0, 0.0])
    outs = fly(f, 6.0, "down", [100.0, 5.0, 0.0])
    assert f.state.phase is Phase.FAILSAFE and f.state.failsafe_kind == "protocol"
    assert "expired" in f.state.failsafe_reason
    k = next(i for i, o in enumerate(outs) if o.mode_request is not None)
    assert outs[k].mode_request is cfg.failsafe.action  # the configured hand-back (LOITER)
    t_fail = T0 + 1.0 + 0.1 * k
    assert T0 + 5.0 <= t_fail <= T0 + 5.15  # at its valid_until, not before


def test_no_ground_ever_seen_says_nothing(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], mode="GUIDED")
    for k in range(30):
        run(f, (100.0 + k, 5.0, 0.0), (10, 0, 0), None)
    assert f.state.phase is Phase.FOLLOWING and f.state.ground_silent_since_s is None


def test_a_stalled_clock_keeps_the_fixed_wing_speed_reference(make_doc) -> None:  # type: ignore[no-untyped-def]
    """Issue 18 item 6: two steps on one clock reading (the demo's shared clock stalls with a
    starved SITL; it may even step back by its 50 ms extrapolation cap) reset the speed
    reference to v + a lead, so a fixed-wing 3 m/s below v_hat was held there: the monitor
    saw it not follow the law (false malfunction alerts) and H stayed high (H > c*)."""

    def ramp(repeat: bool) -> float:
        f = Flight(config(), [make_doc()], mode="GUIDED")
        speeds = []
        for _ in range(40):
            x = 100.0 + 7.0 * (f.now - T0)
            out = run(f, (x, 5.0, 0.0), (7.0, 0, 0), None)
            if repeat:  # the same step again, the clock not advanced (or 20 ms back)
                f.now -= 0.12
                out = run(f, (x, 5.0, 0.0), (7.0, 0, 0), None)
                f.now += 0.02
            if out.guidance is not None:
                speeds.append(out.guidance.speed_mps)
        return speeds[-1] - speeds[5]

    assert ramp(repeat=False) > 0.5  # the law pulls toward |v_hat| = 10 m/s
    assert ramp(repeat=True) >= 0.9 * ramp(repeat=False)
