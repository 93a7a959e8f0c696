"""pymavlink client scenarios, each run unchanged against the real firmware and the emulation.

Every scenario takes a connected :class:`tests.conformance.client_io.Client` and drives the
autopilot as a ground station or companion computer would, recording into the client's
transcript: each COMMAND_ACK (labelled), outcomes of steps, parameter reads and writes, the
message rates over a measured window; the HEARTBEAT modes, armed states and health flags
are recorded by the client itself. Waits are conditions on the autopilot's state with wall
timeouts generous for a loaded host (``T``); durations are in the autopilot's seconds.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.conformance.client_io import Client

T = 120.0  # wall seconds for any one wait
ARM, DO_SET_MODE, NAV_TAKEOFF, NAV_LAND = 400, 176, 22, 21
REQUEST_MESSAGE, SET_MESSAGE_INTERVAL = 512, 511
GUIDED_CHANGE_SPEED, GUIDED_CHANGE_ALTITUDE, GUIDED_CHANGE_HEADING = 43000, 43001, 43002
VEL_ONLY = 0b110111000111  # SET_POSITION_TARGET_LOCAL_NED: velocity only
#: a parameter each firmware has, with a value to write (and the emulation's table has)
PARAM = {
    "arduplane": ("TKOFF_ALT", 30.0),
    "arducopter": ("WP_SPD", 7.5),
    "px4-multicopter": ("MPC_XY_CRUISE", 6.0),
    "px4-fixedwing": ("FW_AIRSPD_TRIM", 16.0),
}


def wait_armable(c: Client) -> None:
    """As a careful client does: STANDBY and the PREARM_CHECK bit, then arm."""
    if c.flavour.is_ardupilot and not c.health:  # ArduCopter streams nothing until asked
        c.request_data_streams(4)
    c.wait("armable", lambda: "armable" in c.health and c.state == "STANDBY", T)


@contextmanager
def setpoints(c: Client, vel_ned_mps: tuple[float, float, float], hz: float) -> Iterator[None]:
    """Stream velocity setpoints (LOCAL_NED) at ``hz`` of wall time while inside the block."""
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            c.send(c.mav.set_position_target_local_ned_encode(
                int(c.t_s * 1000) & 0xFFFFFFFF, c.sysid, 1, mav.MAV_FRAME_LOCAL_NED,
                VEL_ONLY, 0, 0, 0, *vel_ned_mps, 0, 0, 0, 0, 0,
            ))  # fmt: skip
            stop.wait(1.0 / hz)  # the stream's own pace

    thread = threading.Thread(target=run, daemon=True, name="setpoints")
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(2.0)


# ---------------------------------------------------------------------- ground station
def gcs_connect(c: Client, flavour: str, window_s: float = 6.0) -> None:
    """What a GCS does on connect: version, full parameter list, streams, missions, a param;
    then (once armable, so that home and the EKF's outputs exist on both) the rates."""
    c.heartbeat()
    c.step("REQUEST_MESSAGE AUTOPILOT_VERSION", REQUEST_MESSAGE, 148.0)
    c.wait("AUTOPILOT_VERSION", lambda: c.versions > 0, T)
    c.tr.steps["AUTOPILOT_VERSION arrives"] = "ok"
    c.param_list(T)
    c.tr.steps["full parameter download"] = "complete"
    if c.flavour.is_ardupilot:
        c.request_data_streams(4)  # no reply: the rates show it
    c.step("SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT 4 Hz", SET_MESSAGE_INTERVAL, 33.0, 250000.0)
    c.step("SET_MESSAGE_INTERVAL HOME_POSITION 1 Hz", SET_MESSAGE_INTERVAL, 242.0, 1e6)
    c.mission_count = None
    c.wait("MISSION_COUNT", lambda: _mission_count(c), T)
    c.tr.steps["MISSION_COUNT"] = f"{c.mission_count}"
    name, value = PARAM[flavour]
    c.param_read(f"read {name}", name)
    c.param_set(f"write {name}", name, value)
    c.param_read(f"read back {name}", name)
    wait_armable(c)
    c.measure(window_s, T)


def _mission_count(c: Client) -> bool:
    c.send(c.mav.mission_request_list_encode(c.sysid, 1, 0))
    return c.mission_count is not None


# ---------------------------------------------------------------------- PX4 multicopter
def px4_offboard(c: Client) -> None:
    """Arming refusal in OFFBOARD without setpoints; takeoff; OFFBOARD in and out; loss; land."""
    wait_armable(c)
    c.set_mode("OFFBOARD while disarmed, no setpoints", "OFFBOARD")
    c.wait_sim(3.0, T)  # heartbeats at 1 Hz: time for three to show the mode
    c.step("arm in OFFBOARD without setpoints", ARM, 1.0)
    c.set_mode("back to AUTO_LOITER", "AUTO_LOITER")
    c.wait("AUTO_LOITER", lambda: c.mode == "AUTO_LOITER", T)
    c.step("arm in AUTO_LOITER", ARM, 1.0)
    c.step("NAV_TAKEOFF", NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    c.wait("climbing past 2 m", lambda: c.rel_alt_m > 2.0, T)
    c.wait("takeoff ends in AUTO_LOITER", lambda: c.mode == "AUTO_LOITER", T)
    with setpoints(c, (2.0, 0.0, 0.0), 50.0):
        c.wait_sim(1.0, T)
        c.set_mode("OFFBOARD with setpoints", "OFFBOARD")
        c.wait("OFFBOARD", lambda: c.mode == "OFFBOARD", T)
        c.wait("flying north > 1 m/s", lambda: c.vel_ned_mps[0] > 1.0, T)
        c.tr.steps["offboard velocity followed"] = "ok"
        c.set_mode("out of OFFBOARD to AUTO_LOITER", "AUTO_LOITER")
        c.wait("AUTO_LOITER", lambda: c.mode == "AUTO_LOITER", T)
        c.set_mode("into OFFBOARD again", "OFFBOARD")
        c.wait("OFFBOARD", lambda: c.mode == "OFFBOARD", T)
    c.wait("the offboard-loss failsafe", lambda: c.mode != "OFFBOARD", T)
    c.tr.steps["offboard loss falls back to"] = c.mode
    c.step("disarm in flight", ARM, 0.0)
    c.step("NAV_LAND", NAV_LAND)
    c.wait("disarmed after landing", lambda: not c.armed, T)


# ---------------------------------------------------------------------- ArduCopter
def arducopter_guided(c: Client) -> None:
    """Refusal in LAND; GUIDED takeoff; velocity setpoints and their timeout; modes; land."""
    wait_armable(c)
    c.set_mode("LAND (disarmed)", "LAND")
    c.wait("LAND", lambda: c.mode == "LAND", T)
    c.step("arm in LAND", ARM, 1.0)
    c.set_mode("GUIDED", "GUIDED")
    c.wait("GUIDED", lambda: c.mode == "GUIDED", T)
    # the real ArduCopter sets PREARM_CHECK before EKF3 uses GPS and refuses GUIDED arming
    # until it does ("Arm: Need Position Estimate"; docs/sitl.md): arm as MAVProxy users do,
    # again until it is taken
    c.wait("arming in GUIDED", lambda: c.command(ARM, 1.0) == 0, T)
    c.tr.steps["arm in GUIDED (repeated until taken)"] = "ok"
    c.step("NAV_TAKEOFF 10 m", NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    c.wait("climbing past 8 m", lambda: c.rel_alt_m > 8.0, T)
    with setpoints(c, (2.0, 0.0, 0.0), 50.0):
        c.wait("flying north > 1 m/s", lambda: c.vel_ned_mps[0] > 1.0, T)
        c.tr.steps["guided velocity followed"] = "ok"
    c.wait("stopped after GUID_TIMEOUT", lambda: abs(c.vel_ned_mps[0]) < 0.3, T)
    c.tr.steps["guided timeout"] = f"stops, mode {c.mode}"
    c.set_mode("LOITER", "LOITER")
    c.set_mode("GUIDED again", "GUIDED")
    c.wait("GUIDED", lambda: c.mode == "GUIDED", T)
    c.step("disarm in flight", ARM, 0.0)
    c.set_mode("LAND", "LAND")
    c.wait("disarmed after landing", lambda: not c.armed, T)


# ---------------------------------------------------------------------- ArduPlane
def arduplane_guided(c: Client) -> None:
    """TAKEOFF mode; GUIDED with GUIDED_CHANGE_*; refusals outside GUIDED; RTL."""
    c.param_set("TKOFF_ALT 30", "TKOFF_ALT", 30.0)
    wait_armable(c)
    c.step("GUIDED_CHANGE_SPEED outside GUIDED", GUIDED_CHANGE_SPEED, 0, 20.0)
    c.set_mode("TAKEOFF", "TAKEOFF")
    c.wait("TAKEOFF", lambda: c.mode == "TAKEOFF", T)
    c.step("arm in TAKEOFF", ARM, 1.0)
    c.wait("climbing past 20 m", lambda: c.rel_alt_m > 20.0, T)
    c.set_mode("GUIDED", "GUIDED")
    c.wait("GUIDED", lambda: c.mode == "GUIDED", T)
    c.step("GUIDED_CHANGE_SPEED 20 m/s", GUIDED_CHANGE_SPEED, 0, 20.0)
    c.step("GUIDED_CHANGE_SPEED 1000 m/s", GUIDED_CHANGE_SPEED, 0, 1000.0)
    alt0 = c.rel_alt_m
    c.step("GUIDED_CHANGE_ALTITUDE +20 m (COMMAND_INT)", GUIDED_CHANGE_ALTITUDE,
           0, 0, 0, 0, 0, 0, alt0 + 20.0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)  # fmt: skip
    c.wait("climbing 10 m on GUIDED_CHANGE_ALTITUDE", lambda: c.rel_alt_m > alt0 + 10.0, T)
    c.tr.steps["GUIDED_CHANGE_ALTITUDE followed"] = "ok"
    c.step("GUIDED_CHANGE_HEADING 90 (course)", GUIDED_CHANGE_HEADING, 0, 90.0, 1.0)
    c.step("GUIDED_CHANGE_HEADING 400 deg", GUIDED_CHANGE_HEADING, 0, 400.0, 1.0)
    c.wait("heading east", lambda: c.vel_ned_mps[1] > 10.0 and abs(c.vel_ned_mps[0]) < 5.0, T)
    c.tr.steps["GUIDED_CHANGE_HEADING followed"] = "ok"
    # GUIDED_TIMEOUT (3 s): does the heading hold outlast it without new commands?
    t_end = c.t_s + 20.0
    c.wait("20 s of autopilot time or a turn off east",
           lambda: c.t_s > t_end or c.vel_ned_mps[1] < 5.0, T)  # fmt: skip
    c.tr.steps["heading 20 s after the last GUIDED_CHANGE_HEADING"] = (
        "turned off east" if c.vel_ned_mps[1] < 5.0 else "still east"
    )
    c.step("disarm in flight", ARM, 0.0)
    c.set_mode("RTL", "RTL")
    c.wait("RTL", lambda: c.mode == "RTL", T)


SCENARIOS: dict[str, Callable[[Client], None]] = {
    "px4-multicopter offboard": px4_offboard,
    "arducopter guided": arducopter_guided,
    "arduplane guided": arduplane_guided,
}
