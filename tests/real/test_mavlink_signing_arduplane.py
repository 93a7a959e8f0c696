"""A real ArduPlane SITL gets a MAVLink 2 signing key by SETUP_SIGNING, then ignores unsigned
commands and executes signed ones; the executor with the same ``--mavlink-key`` meets it.

The ground station is on ArduPilot's SERIAL1 (MAVLink channel 1). Channel 0 (SERIAL0, the
USB port on a board) accepts unsigned frames by design (``accept_unsigned_callback`` in
GCS_Signing.cpp), so the rejection is shown on channel 1; the executor on SERIAL0 still only
accepts what the autopilot signs.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import sys
import time
from pathlib import Path
from typing import Any
from unittest import mock

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ardupilot_kit
from ardupilot_kit import ArduPilot, Gcs

from onboard.config import RunnerConfig
from onboard.startup import start
from protocols.wire.mavlink_signing import (
    MavlinkSigner,
    Verdict,
    timestamp_of_unix,
    write_mavlink_key,
)
from tests.kit.waiting import wait_for

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(240)]
FBWA, MANUAL = 5, 0
DO_SET_MODE, REQUEST_MESSAGE = 176, 512


class SigningGcs(Gcs):
    """The kit's ground station, also recording whether each HEARTBEAT was signed."""

    heartbeat_flags: list[int]
    heartbeat_bufs: list[bytes]
    last_signed_ts: int = 0

    def __post_init__(self) -> None:
        self.heartbeat_flags, self.heartbeat_bufs = [], []
        super().__post_init__()  # starts the reader thread

    def _handle(self, m: Any, now: float) -> None:
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            buf = bytes(m.get_msgbuf())
            self.heartbeat_flags.append(buf[2])
            if buf[2] & 1:
                self.last_signed_ts = int.from_bytes(buf[-12:-6], "little")
                self.heartbeat_bufs.append(buf)
        super()._handle(m, now)

    def sign_with(self, key: bytes) -> None:
        s = self.mav.signing
        s.secret_key, s.sign_outgoing, s.link_id = key, True, 0
        self.catch_up()

    def catch_up(self) -> None:
        # the SITL's signing clock (its simulated GPS time) runs ahead at --speedup: a new
        # stream more than 1 minute behind it is refused, so start from its newest timestamp
        s = self.mav.signing
        s.timestamp = max(s.timestamp, self.last_signed_ts + 1, timestamp_of_unix(time.time()))


def test_setup_signing_then_unsigned_ignored_signed_executed(
    ardupilot_firmware: Path, tmp_path: Path
) -> None:
    key = secrets.token_bytes(32)
    home = (40.4237, -86.9212, 150.0, 90.0)
    ap = ArduPilot(ardupilot_firmware, "plane", tmp_path / "ap", 7, home, speedup=5.0)
    with mock.patch.object(ardupilot_kit, "Gcs", SigningGcs):  # start() makes its Gcs
        ap.start()
    gcs = ap.g
    assert isinstance(gcs, SigningGcs)
    try:
        try:
            wait_for(lambda: gcs.peer is not None and gcs.mode == MANUAL, 60, "MANUAL heartbeat")
        except AssertionError as exc:
            log = (tmp_path / "ap" / "sitl.log").read_text(errors="replace")[-1500:]
            raise AssertionError(f"{exc}; exit {ap.proc and ap.proc.poll()}; log: {log}") from None
        assert not any(f & 1 for f in gcs.heartbeat_flags)  # no key yet: unsigned
        # SETUP_SIGNING (unsigned: the autopilot has no key yet), disarmed: taken at once
        t0 = timestamp_of_unix(time.time())
        gcs.send(gcs.mav.setup_signing_encode(ap.sysid, 1, key, t0))
        wait_for(lambda: gcs.heartbeat_flags[-1] & 1, 20, "signed heartbeats")
        check = MavlinkSigner(key)
        assert check.check(gcs.heartbeat_bufs[-1]) is Verdict.OK
        assert MavlinkSigner(bytes(32)).check(gcs.heartbeat_bufs[-1]) is Verdict.BAD_SIGNATURE

        # unsigned DO_SET_MODE FBWA, then a signed REQUEST_MESSAGE: the signed one is
        # answered, the unsigned one (sent first, same socket) never is
        since = time.monotonic()
        gcs.command_long(DO_SET_MODE, 1, FBWA)
        gcs.sign_with(key)
        assert gcs.command_acked(REQUEST_MESSAGE, 148) == 0  # AUTOPILOT_VERSION
        assert gcs.ack_of(DO_SET_MODE, since) is None
        assert gcs.mode == MANUAL
        # the same command, signed: executed
        gcs.catch_up()
        assert gcs.command_acked(DO_SET_MODE, 1, FBWA) == 0
        wait_for(lambda: gcs.mode == FBWA, 10, "FBWA")

        # a forged signature (another key) changes nothing either
        gcs.sign_with(secrets.token_bytes(32))
        since = time.monotonic()
        gcs.command_long(DO_SET_MODE, 1, MANUAL)
        gcs.sign_with(key)
        assert gcs.command_acked(REQUEST_MESSAGE, 148) == 0
        assert gcs.ack_of(DO_SET_MODE, since) is None and gcs.mode == FBWA

        # the executor with the same key meets it on SERIAL0
        key_file = tmp_path / "mav.key"
        write_mavlink_key(key_file, key)
        cfg = RunnerConfig(
            mavlink=f"udpin://127.0.0.1:{ap.serial0_port}",
            vehicle="v1",
            network="n",
            zenoh=False,
            mavlink_key=str(key_file),
            connect_timeout_s=30.0,
        )

        async def meet() -> tuple[int, int]:
            async with contextlib.AsyncExitStack() as stack:
                runner = await start(cfg, stack)
                assert runner.mav.guard is not None
                return len(runner.mav.guard.streams), runner.mav.guard.rejected_total

        streams, rejected = asyncio.run(meet())
        assert streams >= 1 and rejected == 0
    finally:
        ap.stop()
