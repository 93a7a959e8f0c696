"""One SITL vehicle's MAVLink 2 signing state, as ArduPilot keeps it per channel.

The signature math and the replay guard are :mod:`protocols.wire.mavlink_signing`'s; this module
adds what the emulated autopilot does around them: its key (``--mavlink-key`` or
SETUP_SIGNING, applied as ``GCS_Signing.cpp``'s ``load_signing_key`` does), outgoing
timestamps on the simulated clock, and counting and logging what it drops. Bytes in, bytes
out: ``sitl.mavlink_io.VehicleLink`` owns the parsing.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from protocols.wire.mavlink_signing import (
    MavlinkSigner,
    Verdict,
    key_fingerprint,
    timestamp_of_unix,
)

log = logging.getLogger("sitl.mavlink_io")

#: the link id this SITL writes into its signatures: ArduPilot's channel number. A SITL
#: vehicle's one link behaves like its chan 1 (TELEM1), not chan 0 (USB), which ArduPilot
#: lets through unsigned
SITL_LINK_ID = 1
#: ArduPilot starts a key's outgoing timestamp 1 minute past initial_timestamp
#: (``load_signing_key``: key.timestamp + 60 s, in 10 us units)
SETUP_TIMESTAMP_LEAD = 60 * 100_000
#: at most one log line about dropped frames per vehicle per this many simulated seconds
REJECT_LOG_PERIOD_S = 10.0


@dataclass(frozen=True)
class SetupSigning:
    """SETUP_SIGNING (msg 256) addressed to this vehicle: handled by the server, not the
    autopilot emulation (ArduPilot's ``GCS_MAVLINK::handle_setup_signing``)."""

    secret_key: bytes
    initial_timestamp: int
    src_system: int = 0
    src_component: int = 0


class LinkSigning:
    """Key, outgoing timestamps, stream table and drop counters of one vehicle's link.

    Parameters
    ----------
    sysid : int
        For log lines.
    time_unix : callable
        The SITL's simulated unix time, s (its GPS time): outgoing timestamps never fall
        below it, and the new-stream window is measured from it.
    """

    def __init__(self, sysid: int, time_unix: Callable[[], float] = lambda: 0.0) -> None:
        self.sysid = sysid
        self.time_unix = time_unix
        self.signer: MavlinkSigner | None = None  # None: signing off
        self.rejected: dict[Verdict, int] = {}
        self._streams: dict[tuple[int, int, int], int] = {}  # survives key changes
        self._logged_s = -math.inf
        self._logged_n = 0

    def set_key(self, key: bytes | None, timestamp: int | None = None) -> None:
        """Sign everything sent and accept only correctly signed frames (None: off).

        ``timestamp`` is the first outgoing timestamp (default: the simulated time now).
        """
        if key is None:
            self.signer = None
            return
        ts = timestamp_of_unix(self.time_unix()) if timestamp is None else timestamp
        self.signer = MavlinkSigner(key, SITL_LINK_ID, ts, self._streams)
        log.info("vehicle %d: MAVLink signing on (key %s)", self.sysid, key_fingerprint(key))

    def setup(self, req: SetupSigning) -> None:
        """SETUP_SIGNING as ArduPilot's ``load_signing_key`` applies it: the new key at once,
        outgoing timestamps from initial_timestamp + 1 minute; an all-zero key *and* a zero
        initial_timestamp switch signing off (a zero key with a timestamp is a key)."""
        if req.initial_timestamp == 0 and not any(req.secret_key):
            self.signer = None
            log.info("vehicle %d: MAVLink signing off (SETUP_SIGNING all zero)", self.sysid)
            return
        self.set_key(req.secret_key, req.initial_timestamp + SETUP_TIMESTAMP_LEAD)

    def sign(self, frame: bytes) -> bytes:
        """``frame`` (incompat flag 0x01 set before its CRC) with its 13 signature bytes."""
        assert self.signer is not None
        return self.signer.sign(frame, timestamp_of_unix(self.time_unix()))

    def accept(self, frame: bytes, describe: Callable[[], str]) -> bool:
        """Whether a received whole frame passes; a drop is counted and (rate-limited) logged.

        ``describe`` names the frame for the log line ("COMMAND_LONG from 255/190").
        """
        assert self.signer is not None
        now_s = self.time_unix()
        verdict = self.signer.check(frame, timestamp_of_unix(now_s))
        if verdict.accepted:
            return True
        self.rejected[verdict] = self.rejected.get(verdict, 0) + 1
        if now_s - self._logged_s >= REJECT_LOG_PERIOD_S:
            total = self.rejected_total
            log.warning(
                "vehicle %d: dropped %d MAVLink frame(s) failing the signature check since "
                "the last report (%s; last: %s)",
                self.sysid,
                total - self._logged_n,
                ", ".join(f"{v.value} {n}" for v, n in self.rejected.items()),
                describe(),
            )
            self._logged_s, self._logged_n = now_s, total
        return False

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())
