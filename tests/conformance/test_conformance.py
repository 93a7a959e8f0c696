"""The differential conformance suite: each client scenario against the real firmware, then
against the emulation, transcripts compared (``make conformance``; marker ``conformance``).

The real firmware's transcript is recorded here, at run time, never checked in. A failure
lists every unexplained divergence as "scenario: item: difference". Divergences that are
simplifications on purpose are in :data:`ALLOWED` with their reason (docs/sitl.md lists
them with the scenario that shows them). ``SKYLANE_CONFORMANCE_OUT=DIR`` writes each pair of
transcripts and the divergences found to DIR (for the closing note of a run).

Tolerances (hold on this loaded 2-core host): message rates within 0.5x-2x of the real
firmware's over the measured window (autopilot seconds, so the speed factor drops out);
ATTITUDE 0.3x-2x (the emulation sends at most once per 20 ms step and the real PX4 at 100 Hz
loses frames on a loaded host); health flags that first hold within 2 s of each other count
as simultaneous. ACK results, mode and armed sequences, parameter outcomes: exact.
"""

from __future__ import annotations

import asyncio
import json
import os
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from sitl.firmware.flavours import STREAMABLE
from sitl.udp_io import free_udp_port_base
from tests.conformance import mavproxy_io, mavsdk_scenarios, scenarios, targets
from tests.conformance.client_io import Client
from tests.conformance.transcript import Tolerance, Transcript, compare, unexplained

pytestmark = [pytest.mark.conformance, pytest.mark.real_autopilot, pytest.mark.timeout(600)]

EMULATED_MESSAGES = frozenset(m.name for m in STREAMABLE)
#: "scenario: item" -> why the emulation is simpler there on purpose (docs/sitl.md,
#: "Conformance: what differs on purpose")
ALLOWED: dict[str, str] = {
    "mavproxy arducopter: step wp list": "no mission protocol: ArduPilot counts home as item 0"
    " once it is set; the emulation reports an empty list a GCS can download",
    "gcs-connect arducopter: message LOCAL_POSITION_NED": "the real ArduCopter sends it only"
    " once EKF3 uses GPS (after PREARM_CHECK, by 0-20 s); the emulation has no EKF",
}
TOLERANCE = Tolerance(
    rate_ratio=(0.5, 2.0),
    rate_overrides={"ATTITUDE": (0.3, 2.0)},
    health_tie_s=2.0,
    compared_messages=EMULATED_MESSAGES,
    allowed=ALLOWED,
)
FLAVOURS = ["arduplane", "arducopter", "px4-multicopter", "px4-fixedwing"]


def _run(kind, flavour, name, scenario, firmware, workdir):  # type: ignore[no-untyped-def]
    tr = Transcript(name, kind)
    with targets.target(kind, flavour, tr, firmware, workdir / kind) as client:
        scenario(client)
    return tr


def _differential(name, flavour, scenario, firmware, tmp_path):  # type: ignore[no-untyped-def]
    real = _run("real", flavour, name, scenario, firmware, tmp_path)
    emu = _run("emulated", flavour, name, scenario, firmware, tmp_path)
    _check(name, real, emu)


def _check(name: str, real: Transcript, emu: Transcript, tol: Tolerance = TOLERANCE) -> None:
    found = compare(real, emu, tol)
    out = os.environ.get("SKYLANE_CONFORMANCE_OUT")
    if out:
        path = Path(out) / f"{name.replace(' ', '_')}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        only_real = sorted(set(real.messages) - set(emu.messages))
        path.write_text(json.dumps({
            "real": asdict(real), "emulated": asdict(emu),
            "divergences": [str(d) for d in found],
            "messages only the real firmware sends": only_real,
        }, indent=1, default=str))  # fmt: skip
    bad = unexplained(found)
    assert not bad, "\n".join(str(d) for d in bad)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_gcs_connect(flavour: str, firmware: Path, tmp_path: Path) -> None:
    _differential(
        f"gcs-connect {flavour}", flavour,
        lambda c: scenarios.gcs_connect(c, flavour), firmware, tmp_path,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("name", "flavour"),
    [("px4-multicopter offboard", "px4-multicopter"), ("arducopter guided", "arducopter"),
     ("arduplane guided", "arduplane")],
)  # fmt: skip
def test_modes_arming_and_timeouts(name: str, flavour: str, firmware: Path, tmp_path: Path) -> None:
    _differential(name, flavour, scenarios.SCENARIOS[name], firmware, tmp_path)


# ---------------------------------------------------------------------- MAVSDK, MAVProxy
def _via(kind, flavour, name, firmware, tmp_path, drive):  # type: ignore[no-untyped-def]
    """``drive(url, transcript)`` against one target sending to a port the client binds."""
    tr = Transcript(name, kind)
    port = free_udp_port_base(1)
    with targets.sending_to(kind, flavour, port, firmware, tmp_path / kind) as url:
        drive(url, tr)
    return tr


@pytest.mark.parametrize(
    ("flavour", "run"),
    [("px4-fixedwing", mavsdk_scenarios.fixed_wing), ("arducopter", mavsdk_scenarios.arducopter)],
)
def test_mavsdk(flavour: str, run, firmware: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    name = f"mavsdk {flavour}"

    def drive(url: str, tr: Transcript) -> None:
        asyncio.run(run(tr, url, scenarios.T))

    real = _via("real", flavour, name, firmware, tmp_path, drive)
    emu = _via("emulated", flavour, name, firmware, tmp_path, drive)
    _check(name, real, emu)


@pytest.mark.skipif(not mavproxy_io.MAVPROXY.exists(), reason="no mavproxy in this venv")
@pytest.mark.parametrize("flavour", ["arducopter"])
def test_mavproxy(flavour: str, firmware: Path, tmp_path: Path) -> None:
    name = f"mavproxy {flavour}"

    def drive(url: str, tr: Transcript) -> None:
        with Client(tr, flavour) as c:
            mp = mavproxy_io.MavProxy(url, c.port, tmp_path)
            try:
                mavproxy_io.scenario(mp, c, scenarios.PARAM[flavour][0], scenarios.T)
            finally:
                mp.close()

    real = _via("real", flavour, name, firmware, tmp_path, drive)
    emu = _via("emulated", flavour, name, firmware, tmp_path, drive)
    # MAVProxy asks for the streams itself, once connected: the emulation has booted by
    # then (0.4 s of wall time) and its health flags arrive at once; their order is the
    # gcs-connect scenario's to check
    _check(name, real, emu, replace(TOLERANCE, compare_health=False))
