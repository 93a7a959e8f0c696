"""The tlog record: what MAVProxy writes and pymavlink's ``mavlogdump.py`` reads (pure).

A tlog file is a sequence of records, each a big-endian uint64 of microseconds since the
Unix epoch followed by one MAVLink frame as it was on the wire. The SITL's tlogs
(``sitl.tlog_io``) and the executor's own tlog of its autopilot link
(``onboard.flightlog.writer_io``) both write these records.
"""

from __future__ import annotations

import struct

_TLOG_TIME = struct.Struct(">Q")


def tlog_record(time_unix_s: float, frame: bytes) -> bytes:
    """One tlog record: big-endian uint64 microseconds since the epoch, then the frame.

    Parameters
    ----------
    time_unix_s : float
        When the frame was sent or received, Unix seconds (negative times clamp to 0).
    frame : bytes
        The whole MAVLink frame (header, payload, CRC and any signature).
    """
    return _TLOG_TIME.pack(max(0, int(time_unix_s * 1e6))) + frame
