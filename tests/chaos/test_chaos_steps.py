"""The chaos steps' notation (``PART@T[+DOWN]``), fast: in the default suite."""

from __future__ import annotations

import pytest

from skylane.cli import main
from skylane.demo.chaos import ChaosStep, parse_step, sessions_back


def test_parse_step_reads_steps_and_names_bad_ones() -> None:
    assert parse_step("ground@60+10") == ChaosStep("ground", 60.0, 10.0)
    assert parse_step("host1@5") == ChaosStep("host1", 5.0, 5.0)
    assert parse_step("router@150+5") == ChaosStep("router", 150.0, 5.0)
    for bad in ("ground", "ground@x", "world@5", "host@5", "ground@5+-1"):
        with pytest.raises(ValueError, match="PART"):
            parse_step(bad)


def test_a_router_step_needs_a_router(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--chaos", "router@10"]) == 2
    err = capsys.readouterr().err
    assert err == "skylane: --chaos router@...: there is a router only with --router\n"
    assert main(["demo", "--router", "--fast"]) == 2
    assert "--router" in capsys.readouterr().err


def _event(sim_s: float, pid: int, what: str) -> dict[str, object]:
    return {"sim_s": sim_s, "wall_s": sim_s / 3, "pid": pid, "event": what}


def test_sessions_back_says_when_each_kind_was_back_on_the_new_router() -> None:
    timeline = [
        {"sim_s": 150.0, "wall_s": 50.0, "part": "router", "event": "killed (SIGKILL)", "pid": 1},
        {"sim_s": 155.0, "wall_s": 52.0, "part": "router", "event": "started again", "pid": 2},
    ]
    events = [
        _event(1.0, 1, "session opened: client a"),
        _event(2.0, 1, "session opened: client b"),
        _event(3.0, 1, "session opened: peer r"),
        _event(4.0, 1, "session closed: peer r"),  # gone before the kill: not awaited
        _event(5.0, 1, "session opened: client c"),
        _event(6.0, 1, "session closed: client a"),  # two clients open at the kill
        _event(158.0, 2, "session opened: client b"),
        _event(158.5, 2, "session opened: client c"),
    ]
    back = sessions_back(events, timeline)
    assert back == [
        {"sim_s": 158.5, "wall_s": 158.5 / 3, "part": "router", "sessions": "2 client",
         "event": "client sessions back", "after_restart_sim_s": 3.5},
    ]  # fmt: skip
    missing = sessions_back(events[:-1], timeline)
    assert [b["event"] for b in missing] == ["client sessions NOT all back"]
