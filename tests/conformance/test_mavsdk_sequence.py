"""Issue 21's check, in the default suite: MAVSDK's usual take-off sequence (wait for global
and home position health, arm at once, take off, offboard velocity, land) passes against the
emulated PX4 multicopter and the real PX4 v1.16 SIH, and the two transcripts agree.

The real half is marked ``real_autopilot`` (skipped without ../shared/firmware). The whole
conformance suite (tests/conformance, marker ``conformance``) runs with ``make conformance``.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from tests.conformance import mavsdk_scenarios, targets
from tests.conformance.transcript import Tolerance, Transcript, compare, unexplained
from tests.real import px4_kit

pytestmark = pytest.mark.timeout(240)
TIMEOUT_S = 90.0  # wall seconds for any one wait (boot, health, climb) on a loaded host
# what MAVSDK shows of the sequence: the emulation must show the same
MAVSDK_TOLERANCE = Tolerance(health_tie_s=2.0)
_RECORDED: dict[str, Transcript] = {}


def run_emulated() -> Transcript:
    tr = Transcript("mavsdk px4-multicopter", "emulated")
    port = free_udp_port_base(1)
    config = SitlConfig(Geodesy(*targets.HOME), (VehicleSpec(FLAVOURS["px4-multicopter"], 1),))
    with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", targets.EMULATED_SPEED):
        asyncio.run(mavsdk_scenarios.px4_multicopter(tr, f"udpin://127.0.0.1:{port}", TIMEOUT_S))
    return tr


def run_real(firmware: Path, workdir: Path) -> Transcript:
    tr = Transcript("mavsdk px4-multicopter", "real")
    with px4_kit.port_lock():
        proc = px4_kit.start_px4(
            firmware, workdir, 0, "sihsim_quadx", targets.HOME, speed_factor=targets.PX4_SPEED
        )
        try:
            url = f"udpin://127.0.0.1:{px4_kit.API_PORT_BASE}"
            asyncio.run(mavsdk_scenarios.px4_multicopter(tr, url, TIMEOUT_S))
        finally:
            px4_kit.kill_group(proc.proc)
    return tr


def _passed(tr: Transcript) -> None:
    failed = {k: v for k, v in tr.steps.items() if v != "ok"}
    assert not failed, f"{tr.target}: {failed}; modes {tr.modes}"
    assert "disarmed after landing" in tr.steps, f"{tr.target}: stopped after {tr.steps}"
    assert tr.armed == [False, True, False], tr.armed


def test_mavsdk_sequence_on_the_emulated_px4_multicopter() -> None:
    tr = run_emulated()
    _passed(tr)
    assert "OFFBOARD" in tr.modes and tr.modes[-1] in ("LAND", "HOLD"), tr.modes
    _RECORDED["emulated"] = tr


@pytest.mark.real_autopilot
def test_mavsdk_sequence_on_the_real_px4_matches_the_emulation(
    px4_firmware: Path, tmp_path: Path
) -> None:
    real = run_real(px4_firmware, tmp_path)
    _passed(real)
    emu = _RECORDED.get("emulated") or run_emulated()
    found = unexplained(compare(real, emu, MAVSDK_TOLERANCE))
    assert not found, "\n".join(str(d) for d in found)
