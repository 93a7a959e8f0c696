"""An executor that dies mid-flight, on the emulated autopilots (issue 18, item 4).

In lockstep (lockstep_kit: the SITL core and the executor's real MAVLink link in memory, on
simulated time): the executor, built from its configuration (route and protocol file, as
``skylane onboard`` is restarted by systemd with the same config), flies the paper's link;
then it is dropped without a word, as ``kill -9`` leaves it (no hand-back, its link gone).
What the emulated autopilot does then is its own guard, read from the emulation's state:

- ArduCopter: GUID_TIMEOUT (3 s) after the last velocity setpoint it stops and holds, in
  GUIDED (``ModeGuided::velaccel_control_run``);
- PX4 multicopter: COM_OF_LOSS_T (1 s) after the last setpoint it leaves OFFBOARD for its
  COM_OBL_RC_ACT mode (0: POSCTL, PX4's default);
- ArduPlane: no guard for the GUIDED_CHANGE_* targets (ArduPlane resets their timer every
  loop; only a SET_ATTITUDE_TARGET expires after 3 s): it flies on at its last speed and
  course, in GUIDED.

A new executor with the same configuration is then attached: it must be FOLLOWING and
engaged (the autopilot in GUIDED / OFFBOARD again) within 5 s of simulated time of its
start, and every setpoint it sends starts from the measured state, within what the entering
law allows (reengage.py).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lockstep_kit import STEP_S, Lockstep
from reengage import angle_deg, course_of, step_bound_mps

from onboard.autopilot.adapters import envelope_from_params, envelope_param_names
from onboard.autopilot.commands import CommandInt, PositionTargetLocalNed
from onboard.autopilot.mavlink_io import MavlinkLink
from onboard.config import RunnerConfig
from onboard.guidance import own_in_link
from onboard.runner import Runner
from onboard.state import Phase
from protocols.wire.mavlink_ids import Cmd
from skylane.lockstep import MEMORY_ENDPOINT

REENGAGE_S = 5.0  # issue 18: FOLLOWING and engaged within this long of the restart
FLY_ON_S = 3.0
START = (60.0, 6.0, -3.0)  # inside the set A of the paper's link (|y|, |z| <= 20)


def _step(world: Lockstep) -> None:
    world.sitl.advance(STEP_S)
    world.harness.exchange()
    for r in world.runners:
        r.tick()
    world.harness.exchange()


def _until(world: Lockstep, cond: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Step until ``cond``; the simulated time it took."""
    t0 = world.sitl.time_s
    while not cond():
        assert world.sitl.time_s - t0 <= timeout_s, f"{what}: not within {timeout_s} s"
        _step(world)
    return world.sitl.time_s - t0


def _engaged(runner: Runner) -> Callable[[], bool]:
    return lambda: runner.state.phase is Phase.FOLLOWING and runner.state.engaged


def _speed(world: Lockstep) -> float:
    return float(np.hypot(*world.sitl.swarm.vel_enu_mps[0][:2]))


def _course(world: Lockstep) -> float:
    ve, vn = world.sitl.swarm.vel_enu_mps[0][:2]
    return math.degrees(math.atan2(ve, vn)) % 360.0


def _met(world: Lockstep, mav: MavlinkLink) -> bool:
    """One step of meeting the autopilot; done when ``onboard.startup.start`` would be: its
    HEARTBEAT heard, the streams asked for, an airspeed envelope read (fixed-wing). The
    harness's ``meet`` waits for every envelope parameter name (ArduPlane's ARSPD_FBW_* pair
    too, which the emulation does not have), so 3 s on an ArduPlane."""
    done = world.harness.meet(0)
    status = mav.store.status
    if status is None or status.kind is None:
        return False
    found = envelope_from_params(status.kind, mav.store.params) is not None
    return done or not envelope_param_names(status.kind) or found


def _tap(runner: Runner) -> list[tuple[Any, Any]]:
    """Record every command with the telemetry the step that sent it was taken on."""
    sent: list[tuple[Any, Any]] = []
    send = runner.mav.send_command

    def record(cmd: Any) -> None:
        sent.append((cmd, runner.state.telemetry))
        send(cmd)

    runner.mav.send_command = record  # type: ignore[method-assign]
    return sent


def _guard(world: Lockstep, flavour: str) -> dict[str, float]:
    """Step on without an executor through the autopilot's own guard; what it did."""
    ap = world.sitl.autopilots[0]
    t_kill, v_kill, c_kill = world.sitl.time_s, _speed(world), _course(world)
    before = ap.mode.name
    seen: dict[str, float] = {"speed_at_kill_mps": round(v_kill, 2)}
    if flavour == "px4-multicopter":
        loss_s = float(ap.params["COM_OF_LOSS_T"])
        took = _until(world, lambda: ap.mode.name != before, loss_s + 1.0, "leaves OFFBOARD")
        assert before == "OFFBOARD" and ap.mode.name == "POSCTL", (before, ap.mode.name)
        assert loss_s <= took <= loss_s + 0.2, took  # COM_OBL_RC_ACT 0: position mode
        _until(world, lambda: world.sitl.time_s - t_kill >= took + 0.5, 1.0, "a while")
        seen["left_offboard_after_s"] = round(took, 2)
    elif flavour == "arducopter":
        timeout_s = float(ap.params["GUID_TIMEOUT"])
        slowed = _until(world, lambda: _speed(world) < 0.9 * v_kill, timeout_s + 1.0, "slows")
        assert timeout_s <= slowed <= timeout_s + 1.0, slowed  # on until the timeout, then brakes
        _until(world, lambda: _speed(world) < 0.3, 10.0, "stopped")
        assert ap.mode.name == "GUIDED"
        seen["slowed_after_s"] = round(slowed, 2)
    else:  # arduplane: on at its last targets
        _until(world, lambda: world.sitl.time_s - t_kill >= 5.0, 6.0, "5 s")
        assert ap.mode.name == "GUIDED"
        assert abs(_speed(world) - v_kill) < 0.3 and angle_deg(_course(world), c_kill) < 1.0
    assert ap.armed
    return seen


@pytest.mark.parametrize("flavour", ["arduplane", "arducopter", "px4-multicopter"])
def test_a_killed_executor_is_caught_and_its_restart_re_engages_smoothly(
    flavour: str, make_doc: Callable[..., dict[str, Any]], tmp_path: Path
) -> None:
    doc = make_doc()
    path = tmp_path / "L1.json"
    path.write_text(json.dumps(doc))
    speed = 10.0 if flavour == "arduplane" else 8.0
    world = Lockstep([doc], flavour, [(START, speed)], ("L1",))
    link = world.links["L1"]
    cfg = RunnerConfig(mavlink=MEMORY_ENDPOINT, vehicle="v1", network=link.network,
                       route=("L1",), zenoh=False, protocol_files=(str(path),))  # fmt: skip
    world.runners = [world.harness.runner(0, cfg)]  # its route and protocol from cfg
    _until(world, _engaged(world.runners[0]), 10.0, "first executor FOLLOWING")
    _until(world, lambda: world.sitl.time_s >= 8.0, 10.0, "flying on the link")

    world.runners = []  # kill -9: no hand-back, the link gone
    world.harness.detach(0)
    numbers = _guard(world, flavour)

    mav = world.harness.attach(0)  # the restarted process: a new link, met as start() does
    t_start = world.sitl.time_s
    _until(world, lambda: _met(world, mav), 3.0, "the autopilot met")
    runner = world.harness.runner(0, cfg)
    assert runner.mav is mav and runner.state.phase is Phase.WAITING
    sent = _tap(runner)
    world.runners = [runner]
    _until(world, _engaged(runner), REENGAGE_S - (world.sitl.time_s - t_start), "re-engaged")
    numbers["reengaged_after_s"] = round(world.sitl.time_s - t_start, 2)
    _until(world, lambda: world.sitl.time_s - t_start >= REENGAGE_S + FLY_ON_S, 10.0, "on")
    assert runner.state.phase is Phase.FOLLOWING and runner.state.engaged

    # every setpoint starts from the measured state, within what the entering law allows
    g_cfg = runner.config.guidance
    excess, speed_step, course_step = -math.inf, 0.0, 0.0
    setpoints = 0
    for cmd, tel in sent:
        q, p, _ = own_in_link(tel, link)
        bound = step_bound_mps(q, p, link, g_cfg)
        v = math.hypot(*tel.vel_ned_mps[:2])
        if isinstance(cmd, PositionTargetLocalNed):  # copters: the velocity setpoint
            diff = np.subtract(cmd.vel_ned_mps[:2], tel.vel_ned_mps[:2])
            excess = max(excess, float(np.hypot(*diff)) - bound)
            speed_step = max(speed_step, abs(math.hypot(*cmd.vel_ned_mps[:2]) - v))
            course_step = max(course_step, angle_deg(course_of(cmd.vel_ned_mps),
                                                     course_of(tel.vel_ned_mps)))  # fmt: skip
        elif isinstance(cmd, CommandInt) and cmd.command == Cmd.GUIDED_CHANGE_SPEED:
            air = tel.airspeed_mps if tel.airspeed_mps is not None else v
            speed_step = max(speed_step, abs(cmd.param2 - air))
            excess = max(excess, abs(cmd.param2 - air) - bound)
        elif isinstance(cmd, CommandInt) and cmd.command == Cmd.GUIDED_CHANGE_HEADING:
            step = angle_deg(cmd.param2, course_of(tel.vel_ned_mps))
            course_step = max(course_step, step)
            excess = max(excess, math.radians(step) * v - bound)
        else:
            continue
        setpoints += 1
    numbers |= {"setpoints": setpoints, "excess_mps": round(excess, 3),
                "speed_step_mps": round(speed_step, 3),
                "course_step_deg": round(course_step, 2)}  # fmt: skip
    print(f"[{flavour} restart] {numbers}")
    assert setpoints > 0
    assert excess <= 0.02, numbers
