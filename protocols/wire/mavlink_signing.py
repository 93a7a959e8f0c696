"""MAVLink 2 message signing: the signature, the replay guard and the key file.

The MAVLink 2 signing scheme (mavlink.io/en/guide/message_signing.html, and the C library's
``mavlink_sign_packet`` / ``mavlink_signature_check`` that ArduPilot runs): a signed frame has
bit 0x01 in ``incompat_flags`` and ends with 13 bytes::

    link_id (1) | timestamp (6, little-endian, 10 us units since 2015-01-01 00:00 UTC)
    | first 6 bytes of SHA-256(secret_key + header + payload + crc + link_id + timestamp)

A receiver accepts a signed frame when the signature matches and the timestamp is newer than
the last one accepted on its stream, a stream being (link_id, sysid, compid); a stream it has
not seen yet is accepted only if its timestamp is at most one minute behind the receiver's
own. The signature is checked *before* any stream state changes (the C library's order;
pymavlink 2.4.50 records a new stream's timestamp before checking the signature, so one
forged frame could block a real sender). Pure: no clocks, callers pass timestamps in.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path

from protocols.errors import unreadable
from protocols.wire.keys import KeyFileError, read_key_file

__all__ = [
    "EPOCH_2015_UNIX_S",
    "IFLAG_SIGNED",
    "MAX_STREAMS",
    "SIGNATURE_LEN",
    "TICKS_PER_S",
    "UNSIGNED_ALLOWED_MSGIDS",
    "WINDOW_TICKS",
    "MavlinkSigner",
    "Verdict",
    "key_fingerprint",
    "key_from_passphrase",
    "load_mavlink_key",
    "parse_mavlink_key",
    "signature_block",
    "timestamp_of_unix",
    "write_mavlink_key",
]

#: 2015-01-01 00:00:00 UTC, the signing timestamp's epoch (unix seconds)
EPOCH_2015_UNIX_S = 1_420_070_400
#: signing timestamp units per second (10 us)
TICKS_PER_S = 100_000
#: a new stream may start at most this far behind the receiver's timestamp (1 minute)
WINDOW_TICKS = 60 * TICKS_PER_S
#: streams remembered per receiver (MAVLINK_MAX_SIGNING_STREAMS of the C library)
MAX_STREAMS = 16
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
KEY_LEN = 32
#: A key file is 65 bytes; refuse to read anything much larger.
MAX_KEY_FILE_BYTES = 4096
#: RADIO_STATUS (109) and RADIO (166): ArduPilot accepts them unsigned (a radio cannot sign)
UNSIGNED_ALLOWED_MSGIDS = frozenset((109, 166))
_TS_MAX = (1 << 48) - 1
_HEADER_V2 = 10


class Verdict(enum.Enum):
    """What a receiver with a key decides about one frame."""

    OK = "ok"
    UNSIGNED_ALLOWED = "unsigned, allowed for this message id"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAY = "replayed timestamp"
    OLD_TIMESTAMP = "new stream older than the 1 minute window"
    TOO_MANY_STREAMS = "too many streams"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.OK, Verdict.UNSIGNED_ALLOWED)


def timestamp_of_unix(t_unix_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 UTC) of a unix time in seconds."""
    ticks = int((t_unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)
    return min(max(ticks, 0), _TS_MAX)


def signature_block(key: bytes, frame: bytes, link_id: int, timestamp: int) -> bytes:
    """The 13 signature bytes of ``frame`` (magic .. CRC, incompat flag 0x01 already set)."""
    tail = bytes((link_id & 0xFF,)) + (timestamp & _TS_MAX).to_bytes(6, "little")
    return tail + hashlib.sha256(key + frame + tail).digest()[:6]


@dataclass
class MavlinkSigner:
    """One receiver's and sender's signing state (a link of an autopilot or of the executor).

    Parameters
    ----------
    key : bytes
        The 32-byte secret.
    link_id : int
        Written into every signature this side sends (0..255).
    timestamp : int
        The next outgoing timestamp at least (10 us units since 2015); also "now" for the
        new-stream window. Raised by every accepted incoming timestamp (as the C library does).
    """

    key: bytes
    link_id: int = 0
    timestamp: int = 0
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    rejected: dict[Verdict, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes, got {len(self.key)}")

    def next_timestamp(self, now_ticks: int = 0) -> int:
        """Use a timestamp for one outgoing frame: ``max(previous + 1, now_ticks)``."""
        ts = min(max(self.timestamp, now_ticks), _TS_MAX)
        self.timestamp = ts + 1
        return ts

    def sign(self, frame: bytes, now_ticks: int = 0) -> bytes:
        """``frame`` (flag 0x01 set, CRC computed over it) with its signature appended."""
        return frame + signature_block(
            self.key, frame, self.link_id, self.next_timestamp(now_ticks)
        )

    def check(self, frame: bytes, now_ticks: int = 0) -> Verdict:
        """Judge one whole received frame; only an accepted signed frame changes state.

        ``now_ticks`` is the receiver's clock as a signing timestamp; the window for a new
        stream is measured from ``max(now_ticks, self.timestamp)``.
        """
        verdict = self._check(frame, now_ticks)
        if not verdict.accepted:
            self.rejected[verdict] = self.rejected.get(verdict, 0) + 1
        return verdict

    def _check(self, frame: bytes, now_ticks: int) -> Verdict:
        if len(frame) < 8:
            return Verdict.UNSIGNED
        v2 = frame[0] == 0xFD
        msgid = int.from_bytes(frame[7:10], "little") if v2 else frame[5]
        if not v2 or not frame[2] & IFLAG_SIGNED:
            return (
                Verdict.UNSIGNED_ALLOWED if msgid in UNSIGNED_ALLOWED_MSGIDS else Verdict.UNSIGNED
            )
        if len(frame) < _HEADER_V2 + 2 + SIGNATURE_LEN:
            return Verdict.BAD_SIGNATURE
        expected = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return Verdict.BAD_SIGNATURE
        link_id = frame[-SIGNATURE_LEN]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return Verdict.TOO_MANY_STREAMS
            if ts + WINDOW_TICKS < max(now_ticks, self.timestamp):
                return Verdict.OLD_TIMESTAMP
        elif ts <= last:
            return Verdict.REPLAY
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return Verdict.OK

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


# ---------------------------------------------------------------------- key files
def key_fingerprint(key: bytes) -> str:
    """A short id for logs (first 8 hex digits of SHA-256 of the key); never the key."""
    return hashlib.sha256(key).hexdigest()[:8]


def key_from_passphrase(passphrase: str) -> bytes:
    """SHA-256 of the UTF-8 passphrase: the key MAVProxy's ``signing setup PASSPHRASE`` sets."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def parse_mavlink_key(text: bytes, source: str = "") -> bytes:
    """The 32-byte key of a key file's bytes: 64 hex digits, surrounding whitespace ignored.

    Raises
    ------
    KeyFileError
        Wrong length, not hex, or all zero (which on ArduPilot means "signing off").
    """
    s = text.strip()
    if len(s) != 2 * KEY_LEN:
        raise KeyFileError(
            source, f"a MAVLink signing key file holds 64 hex digits (32 bytes), got {len(s)} "
            "characters",
        )  # fmt: skip
    try:
        key = bytes.fromhex(s.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(source, "not hex: a MAVLink signing key is 64 hex digits") from None
    if not any(key):
        raise KeyFileError(source, "an all-zero key (that disables signing on ArduPilot)")
    return key


def load_mavlink_key(path: str | Path) -> bytes:
    """Read a MAVLink signing key file (see :func:`parse_mavlink_key`).

    Refuses a file that others than its owner may read or write (mode & 0o077), as ssh
    does with private keys: ``chmod 600 FILE``.
    """
    source = str(path)
    try:
        st = Path(path).stat()
    except OSError as exc:
        raise KeyFileError(source, unreadable(exc)) from None
    if stat.S_ISDIR(st.st_mode):
        raise KeyFileError(source, "is a directory, not a key file")
    if st.st_mode & 0o077:
        raise KeyFileError(
            source, f"mode {stat.S_IMODE(st.st_mode):04o} lets others read it; chmod 600 {source}"
        )
    return parse_mavlink_key(read_key_file(path, MAX_KEY_FILE_BYTES, "MAVLink key file"), source)


def write_mavlink_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Write a new key file (64 hex digits and a newline), mode 0600, never overwriting.

    ``key`` defaults to 32 bytes from the operating system's CSPRNG. Returns the key.
    """
    key = secrets.token_bytes(KEY_LEN) if key is None else key
    if len(key) != KEY_LEN or not any(key):
        raise ValueError("a MAVLink signing key is 32 bytes, not all zero")
    source = str(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(source, "already exists; not overwritten") from None
    except OSError as exc:
        raise KeyFileError(source, f"cannot create: {exc.strerror}") from None
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key
