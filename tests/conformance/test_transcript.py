"""The transcript comparison catches each kind of divergence, names it, and passes agreement."""

from __future__ import annotations

import pytest

from tests.conformance.transcript import Tolerance, Transcript, compare, unexplained


def transcript(target: str, **over: object) -> Transcript:
    """A PX4-like MAVSDK take-off as a client records it (5 s window at the real rates)."""
    tr = Transcript("takeoff", target)
    tr.window_s = (10.0, 15.0)
    for name, hz in {"HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "GLOBAL_POSITION_INT": 50.0}.items():
        for k in range(int(5 * hz)):
            tr.saw(name, 10.0 + k / hz)
    tr.saw("HEARTBEAT", 99.0)  # outside the window: not counted
    tr.acks += [("arm", "ACCEPTED"), ("takeoff", "ACCEPTED")]
    for mode in ("HOLD", "HOLD", "TAKEOFF", "HOLD"):
        tr.mode_is(mode)
    for armed in (False, True, True, False):
        tr.armed_is(armed)
    tr.flags_are(["gyro", "accel"], 2.0)
    tr.flags_are(["global_position", "armable"], 5.0)
    tr.flags_are(["gyro"], 9.0)  # first time counts
    tr.params["read MPC_XY_CRUISE"] = "MPC_XY_CRUISE = 5"
    tr.steps["health ok"] = "ok"
    for key, value in over.items():
        setattr(tr, key, value)
    return tr


def test_recording_collapses_repeats_and_keeps_first_times() -> None:
    tr = transcript("real")
    assert tr.modes == ["HOLD", "TAKEOFF", "HOLD"]
    assert tr.armed == [False, True, False]
    assert tr.health["gyro"] == 2.0
    assert tr.messages["HEARTBEAT"].count == 5
    assert tr.rate_hz("GLOBAL_POSITION_INT") == pytest.approx(50.0)


def test_identical_transcripts_conform() -> None:
    assert compare(transcript("real"), transcript("emulated")) == []


@pytest.mark.parametrize(
    ("change", "item", "says"),
    [
        ({"acks": [("arm", "TEMPORARILY_REJECTED"), ("takeoff", "ACCEPTED")]},
         "COMMAND_ACK of arm", "real ACCEPTED, emulated TEMPORARILY_REJECTED"),
        ({"acks": [("arm", "ACCEPTED")]}, "COMMAND_ACK of takeoff", "emulated (none)"),
        ({"modes": ["HOLD", "OFFBOARD", "HOLD"]}, "mode sequence", "emulated HOLD -> OFFBOARD"),
        ({"armed": [False]}, "armed sequence", "emulated False"),
        ({"params": {"read MPC_XY_CRUISE": "MPC_XY_CRUISE = 6"}}, "param read MPC_XY_CRUISE",
         "emulated 'MPC_XY_CRUISE = 6'"),
        ({"steps": {"health ok": "timed out"}}, "step health ok", "emulated 'timed out'"),
        ({"health": {"gyro": 2.0, "accel": 2.0, "global_position": 0.1, "armable": 5.0}},
         "health order", "accel before global_position on the real firmware, after it in"),
        ({"health": {"gyro": 2.0, "accel": 2.0, "global_position": 5.0}}, "health armable",
         "only on the real firmware"),
    ],
)  # fmt: skip
def test_each_divergence_names_scenario_item_and_difference(
    change: dict[str, object], item: str, says: str
) -> None:
    found = compare(transcript("real"), transcript("emulated", **change))
    assert {d.item for d in found} == {item}
    assert any(says in d.difference for d in found), found
    assert str(found[0]).startswith(f"takeoff: {item}: ")


def test_rates_within_tolerance_conform_and_outside_diverge() -> None:
    real = transcript("real")
    slow = transcript("emulated")
    slow.messages["GLOBAL_POSITION_INT"].count = 150  # 30 Hz of 50: ratio 0.6, inside 0.5-2
    assert compare(real, slow) == []
    slow.messages["GLOBAL_POSITION_INT"].count = 100  # 20 Hz: ratio 0.4
    (d,) = compare(real, slow)
    assert d.item == "rate of GLOBAL_POSITION_INT" and "ratio 0.40" in d.difference
    assert compare(real, slow, Tolerance(rate_overrides={"GLOBAL_POSITION_INT": (0.3, 2)})) == []


def test_missing_and_extra_messages_diverge_unless_not_compared() -> None:
    real = transcript("real")
    emu = transcript("emulated")
    del emu.messages["SYS_STATUS"]
    emu.saw("ODOMETRY", 11.0)
    items = {d.item: d.difference for d in compare(real, emu)}
    assert "never by the emulation" in items["message SYS_STATUS"]
    assert "never by the real firmware" in items["message ODOMETRY"]
    only = Tolerance(compared_messages=frozenset({"HEARTBEAT"}))
    assert compare(real, emu, only) == []


def test_health_ties_within_the_tolerance_are_not_an_order() -> None:
    real = transcript("real", health={"standby": 5.6, "armable": 5.0})
    emu = transcript("emulated", health={"standby": 5.0, "armable": 5.4})
    assert compare(real, emu) == []  # 0.6 s apart: simultaneous within 1 s
    assert [d.item for d in compare(real, emu, Tolerance(health_tie_s=0.1))] == ["health order"]


def test_allowed_divergences_carry_their_reason_and_are_not_unexplained() -> None:
    emu = transcript("emulated", modes=["HOLD"])
    tol = Tolerance(allowed={"takeoff: mode sequence": "the emulation is simpler here"})
    (d,) = compare(transcript("real"), emu, tol)
    assert d.allowed == "the emulation is simpler here" and "(allowed:" in str(d)
    assert unexplained([d]) == []
