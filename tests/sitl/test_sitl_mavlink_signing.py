"""MAVLink 2 signing in the SITL: what it signs verifies with pymavlink, and once it has a key
every unsigned, forged, replayed or too-old frame changes nothing while the same frame
correctly signed is executed. SETUP_SIGNING behaves as ArduPilot's handle_setup_signing
(GCS_Signing.cpp at 64a9c7877b). Lockstep core, no sockets.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocols.wire.mavlink_signing import (
    IFLAG_SIGNED,
    WINDOW_TICKS,
    MavlinkSigner,
    Verdict,
    load_mavlink_key,
    timestamp_of_unix,
)
from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.link_signing import SETUP_TIMESTAMP_LEAD, SITL_LINK_ID
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from skylane.cli import main
from tests.kit.processes import skylane_process, stop

pytestmark = pytest.mark.timeout(60)
HOME = Geodesy(40.4144, -86.9290, 180.0)
START_UNIX_S = 1_765_000_000.0
KEY = hashlib.sha256(b"skylane test key").digest()
OTHER_KEY = hashlib.sha256(b"another key").digest()
ARM = 400


class Client:
    """A ground station's pymavlink MAVLink object, signing with ``key`` (None: unsigned)."""

    def __init__(self, key: bytes | None, *, ts: int | None = None, link_id: int = 0) -> None:
        self.mav = mavlink.MAVLink(None, 255, 190)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = (
                timestamp_of_unix(START_UNIX_S + 10.0) if ts is None else ts
            )

    def arm(self, arm: bool = True) -> bytes:
        msg = self.mav.command_long_encode(1, 1, ARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)
        return bytes(msg.pack(self.mav))

    def set_mode(self, custom_mode: int) -> bytes:
        msg = self.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        return bytes(msg.pack(self.mav))

    def setup_signing(self, key: bytes, initial_ts: int, target: int = 1) -> bytes:
        return bytes(self.mav.setup_signing_encode(target, 1, key, initial_ts).pack(self.mav))


class Bench:
    """One ArduPlane SITL core, its datagrams collected."""

    def __init__(self, key: bytes | None) -> None:
        config = SitlConfig(
            HOME,
            (VehicleSpec(FLAVOURS["arduplane"], 1),),
            autopilot=AutopilotConfig(prearm_delay_s=0.0),
            start_unix_s=START_UNIX_S,
            mavlink_key=key,
        )
        self.out: list[bytes] = []
        self.sitl = Sitl(config, sink=lambda i, d: self.out.append(d))
        self.sitl.advance(3.0)  # booted, past INITIALISING
        self.out.clear()

    @property
    def ap(self) -> Any:
        return self.sitl.autopilots[0]

    def send(self, frame: bytes) -> list[Any]:
        """Feed one datagram; the messages it answered (decoded without a key check)."""
        self.out.clear()
        self.sitl.receive(0, frame)
        parser = mavlink.MAVLink(None, 255, 190)
        parser.robust_parsing = True
        return [m for d in self.out for m in parser.parse_buffer(d) or []]


def _acks(msgs: list[Any]) -> list[int]:
    return [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == ARM]


def _frames(datagrams: list[bytes]) -> list[Any]:
    parser = mavlink.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    return [m for d in datagrams for m in parser.parse_buffer(d) or []]


# ------------------------------------------------------------------ what the SITL sends
def test_signed_frames_verify_with_pymavlink_byte_for_byte() -> None:
    bench = Bench(KEY)
    bench.sitl.advance(3.0)
    msgs = _frames(bench.out)
    assert len(msgs) > 10 and all(m.get_type() != "BAD_DATA" for m in msgs)
    bufs = [bytes(m.get_msgbuf()) for m in msgs]
    assert all(b[2] & IFLAG_SIGNED for b in bufs)
    # pymavlink with the key accepts every frame; with another key none
    good = mavlink.MAVLink(None, 255, 190)
    good.signing.secret_key = KEY
    good.robust_parsing = True
    assert all(good.parse_buffer(b)[0].get_type() != "BAD_DATA" for b in bufs)
    assert good.signing.goodsig_count == len(bufs) and good.signing.badsig_count == 0
    bad = mavlink.MAVLink(None, 255, 190)
    bad.signing.secret_key = OTHER_KEY
    bad.robust_parsing = True
    assert all(bad.parse_buffer(b)[0].get_type() == "BAD_DATA" for b in bufs)
    # pymavlink's own signing of the same message, seq, link id and timestamp: same bytes
    for m, b in zip(msgs, bufs, strict=True):
        ts = int.from_bytes(b[-12:-6], "little")
        packer = mavlink.MAVLink(None, m.get_srcSystem(), m.get_srcComponent())
        packer.seq = m.get_seq()
        packer.signing.secret_key = KEY
        packer.signing.sign_outgoing = True
        packer.signing.link_id = SITL_LINK_ID
        packer.signing.timestamp = ts
        assert bytes(m.pack(packer)) == b, m.get_type()
    # timestamps: strictly increasing, on the simulated clock (10 us units since 2015)
    stamps = [int.from_bytes(b[-12:-6], "little") for b in bufs]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    t_unix = START_UNIX_S + bench.sitl.time_s
    assert timestamp_of_unix(START_UNIX_S + 3.0) <= stamps[0]
    assert stamps[-1] <= timestamp_of_unix(t_unix) + len(stamps)


# ------------------------------------------------------------------ what the SITL accepts
def test_badly_signed_arm_and_mode_change_nothing_then_signed_ones_execute() -> None:
    bench = Bench(KEY)
    mode0 = bench.ap.mode
    forged = Client(OTHER_KEY)
    for frame in (forged.arm(), forged.set_mode(15)):
        before = bench.sitl.signing_rejected
        assert bench.send(frame) == []  # not even an ACK
        assert bench.sitl.signing_rejected == before + 1
        assert not bench.ap.armed and bench.ap.mode == mode0
    # the right key's signature over a changed payload (CRC fixed up): still refused
    good = Client(KEY)
    frame = bytearray(good.set_mode(15))
    frame[10 + 4] ^= 0x01  # custom_mode's low byte
    crc = mavlink.x25crc(bytes(frame[1:-15]))
    crc.accumulate(bytes((mavlink.MAVLink_set_mode_message.crc_extra,)))
    frame[-15:-13] = crc.crc.to_bytes(2, "little")
    assert bench.send(bytes(frame)) == []
    assert bench.ap.mode == mode0
    assert bench.sitl.links[0].signing.rejected == {Verdict.BAD_SIGNATURE: 3}
    # the same requests, correctly signed, are executed
    assert _acks(bench.send(good.arm())) == [mavlink.MAV_RESULT_ACCEPTED]
    assert bench.ap.armed
    bench.send(good.set_mode(15))
    assert bench.ap.mode == FLAVOURS["arduplane"].mode("GUIDED")
    assert bench.sitl.signing_rejected == 3


def test_unsigned_frames_are_refused_once_a_key_is_set() -> None:
    bench = Bench(KEY)
    assert bench.send(Client(None).arm()) == []
    assert not bench.ap.armed
    assert bench.sitl.links[0].signing.rejected == {Verdict.UNSIGNED: 1}
    # without a key the same unsigned frame arms
    plain = Bench(None)
    assert _acks(plain.send(Client(None).arm())) == [mavlink.MAV_RESULT_ACCEPTED]
    assert plain.ap.armed and plain.sitl.signing_rejected == 0


def test_drops_are_logged_at_most_once_per_10_simulated_s(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bench = Bench(KEY)
    with caplog.at_level(logging.WARNING, logger="sitl.mavlink_io"):
        for _ in range(5):
            bench.send(Client(None).arm())
        bench.sitl.advance(10.0)
        bench.send(Client(OTHER_KEY).arm())
    lines = [r.getMessage() for r in caplog.records if "failing the signature" in r.getMessage()]
    assert bench.sitl.signing_rejected == 6
    assert len(lines) == 2, lines
    assert "dropped 1 " in lines[0] and "dropped 5 " in lines[1]  # 4 unsigned + 1 forged
    assert "unsigned 5" in lines[1] and "bad signature 1" in lines[1]


def test_a_replayed_frame_is_refused() -> None:
    bench = Bench(KEY)
    client = Client(KEY)
    arm = client.arm()
    assert _acks(bench.send(arm)) == [mavlink.MAV_RESULT_ACCEPTED]
    assert _acks(bench.send(client.arm(False))) == [mavlink.MAV_RESULT_ACCEPTED]
    assert not bench.ap.armed
    assert bench.send(arm) == []  # the captured ARM, same timestamp
    assert not bench.ap.armed
    assert bench.sitl.links[0].signing.rejected == {Verdict.REPLAY: 1}


@pytest.mark.parametrize(("behind_s", "accepted"), [(61.0, False), (59.0, True)])
def test_a_new_stream_must_be_within_one_minute(behind_s: float, accepted: bool) -> None:
    bench = Bench(KEY)
    now = timestamp_of_unix(START_UNIX_S + bench.sitl.time_s)
    client = Client(KEY, ts=now - int(behind_s * 100_000))
    bench.send(client.arm())
    assert bench.ap.armed is accepted
    rejected = {} if accepted else {Verdict.OLD_TIMESTAMP: 1}
    assert bench.sitl.links[0].signing.rejected == rejected


def test_a_forged_frame_does_not_block_a_new_stream() -> None:
    # pymavlink 2.4.50 records a new stream's timestamp before checking the signature; the
    # C library (ArduPilot) and protocols.wire.mavlink_signing check the signature first
    bench = Bench(KEY)
    far = timestamp_of_unix(START_UNIX_S + 1e6)
    assert bench.send(Client(OTHER_KEY, ts=far).arm()) == []  # same stream (link 0, 255/190)
    assert _acks(bench.send(Client(KEY).arm())) == [mavlink.MAV_RESULT_ACCEPTED]


# ------------------------------------------------------------------ SETUP_SIGNING
def test_setup_signing_sets_and_clears_the_key() -> None:
    bench = Bench(None)
    t0 = timestamp_of_unix(START_UNIX_S)
    assert bench.send(Client(None).setup_signing(KEY, t0)) == []  # no reply, as ArduPilot
    link = bench.sitl.links[0]
    assert link.signing.signer is not None and link.signing.signer.key == KEY
    # what it sends now is signed with KEY, from initial_timestamp + 1 minute
    bench.out.clear()
    bench.sitl.advance(1.0)
    bufs = [bytes(m.get_msgbuf()) for m in _frames(bench.out)]
    assert bufs and all(b[2] & IFLAG_SIGNED for b in bufs)
    check = MavlinkSigner(KEY)
    assert all(check.check(b) is Verdict.OK for b in bufs)
    assert int.from_bytes(bufs[0][-12:-6], "little") >= t0 + SETUP_TIMESTAMP_LEAD
    # and unsigned commands are refused, signed ones run
    assert bench.send(Client(None).arm()) == [] and not bench.ap.armed
    signed = Client(KEY, ts=t0 + SETUP_TIMESTAMP_LEAD)
    assert _acks(bench.send(signed.arm())) == [mavlink.MAV_RESULT_ACCEPTED]
    assert _acks(bench.send(signed.arm(False))) == [mavlink.MAV_RESULT_ACCEPTED]
    # while armed SETUP_SIGNING is refused with ArduPilot's STATUSTEXT
    bench.send(signed.arm())
    replies = bench.send(signed.setup_signing(OTHER_KEY, t0))
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    assert texts == ["ERROR: Won't setup signing when armed"]
    assert link.signing.signer is not None and link.signing.signer.key == KEY
    bench.send(signed.arm(False))
    # an unsigned SETUP_SIGNING cannot take the key away
    bench.send(Client(None).setup_signing(bytes(32), 0))
    assert link.signing.signer is not None and link.signing.signer.key == KEY
    # a signed all-zero key with timestamp 0 switches signing off
    bench.send(signed.setup_signing(bytes(32), 0))
    assert link.signing.signer is None
    assert _acks(bench.send(Client(None).arm())) == [mavlink.MAV_RESULT_ACCEPTED]


def test_setup_signing_target_and_zero_key_quirk() -> None:
    bench = Bench(None)
    bench.send(Client(None).setup_signing(KEY, 1, target=7))  # for another system
    assert bench.sitl.links[0].signing.signer is None
    bench.send(Client(None).setup_signing(KEY, 1, target=0))  # broadcast: taken
    assert bench.sitl.links[0].signing.signer is not None
    # ArduPilot disables signing only when key AND timestamp are zero: a zero key with a
    # timestamp is a (weak) key
    other = Bench(None)
    other.send(Client(None).setup_signing(bytes(32), 5))
    zero = other.sitl.links[0].signing.signer
    assert zero is not None and zero.key == bytes(32)


# ------------------------------------------------------------------ key files and the CLI
def test_mavlink_new_writes_a_0600_key_and_never_overwrites(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "link.key"
    assert main(["keys", "mavlink-new", "--out", str(path)]) == 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    key = load_mavlink_key(path)
    assert len(key) == 32 and path.read_text() == key.hex() + "\n"
    assert capsys.readouterr().out.strip() == hashlib.sha256(key).hexdigest()[:8]
    assert main(["keys", "mavlink-new", "--out", str(path)]) == 2
    assert load_mavlink_key(path) == key
    assert "already exists" in capsys.readouterr().err


def test_passphrase_key_is_mavproxys(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("correct horse\n"))
    path = tmp_path / "p.key"
    assert main(["keys", "mavlink-new", "--out", str(path), "--passphrase-stdin"]) == 0
    assert load_mavlink_key(path) == hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize(
    ("content", "mode", "reason"),
    [
        (None, 0o600, "no such file"),
        ("abcd\n", 0o600, "64 hex digits"),
        ("zz" * 32, 0o600, "not hex"),
        ("00" * 32, 0o600, "all-zero"),
        (KEY.hex(), 0o644, "chmod 600"),
        ("dir", 0o700, "directory"),
    ],
)
def test_bad_key_files_are_one_line_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: str | None,
    mode: int,
    reason: str,
) -> None:
    path = tmp_path / "k.key"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_text(content)
    if path.exists():
        os.chmod(path, mode)
    assert main(["sitl", "--mavlink-key", str(path), "--mavlink", "udpout://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and reason in err[0] and str(path) in err[0], err


def test_signing_window_constant_is_one_minute() -> None:
    assert timestamp_of_unix(1_420_070_400 + 60.0) == WINDOW_TICKS


def test_sitl_command_line_signs_with_the_key_file(tmp_path: Path) -> None:
    key_file = tmp_path / "mav.key"
    assert main(["keys", "mavlink-new", "--out", str(key_file)]) == 0
    key = load_mavlink_key(key_file)
    port = free_udp_port_base(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    args = ["sitl", "--mavlink", f"udpout://127.0.0.1:{port}", "--mavlink-key", str(key_file)]
    pipes = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
    try:
        with skylane_process(*args, "--speedup", "5", **pipes) as proc:
            frames: list[bytes] = []
            deadline = time.monotonic() + 20.0
            while len(frames) < 3 and time.monotonic() < deadline:
                try:
                    frames += [bytes(m.get_msgbuf()) for m in _frames([sock.recv(65536)])]
                except TimeoutError:
                    continue
            assert len(frames) >= 3, "no frames from skylane sitl"
            check = MavlinkSigner(key)
            assert [check.check(f) for f in frames] == [Verdict.OK] * len(frames)
            assert stop(proc) == 0
    finally:
        sock.close()


MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy is not installed in this venv")
@pytest.mark.timeout(90)
def test_mavproxy_signing_setup_gives_the_passphrase_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """MAVProxy's `signing setup PASSPHRASE` keys the SITL with the key `skylane keys
    mavlink-new --passphrase-stdin` derives; MAVProxy then flies it signed."""
    import io
    import queue
    import threading

    monkeypatch.setattr("sys.stdin", io.StringIO("open-sesame\n"))
    key_file = tmp_path / "p.key"
    assert main(["keys", "mavlink-new", "--out", str(key_file), "--passphrase-stdin"]) == 0
    port = free_udp_port_base(1)
    config = SitlConfig(HOME, (VehicleSpec(FLAVOURS["arduplane"], 1),))
    with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", 5.0) as server:
        proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), "--master", f"udpin:127.0.0.1:{port}",
             "--default-modules", "mode,signing"],
            cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        seen: list[str] = []
        assert proc.stdout is not None and proc.stdin is not None
        threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]

        def wait_line(text: str, timeout_s: float = 20.0) -> None:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    seen.append(lines.get(timeout=0.2))
                except queue.Empty:
                    continue
                if text in seen[-1]:
                    return
            raise AssertionError(f"MAVProxy never printed {text!r}: {seen[-20:]}")

        try:
            wait_line("Mode MANUAL")
            proc.stdin.write("signing setup open-sesame\n")
            proc.stdin.flush()
            wait_line("Sent secret_key")
            link = server.sitl.links[0]
            deadline = time.monotonic() + 10.0
            while link.signing.signer is None and time.monotonic() < deadline:
                time.sleep(0.02)
            assert link.signing.signer is not None
            assert link.signing.signer.key == load_mavlink_key(key_file)
            proc.stdin.write("mode FBWA\n")  # signed by MAVProxy now: executed
            proc.stdin.flush()
            wait_line("FBWA")
            assert server.sitl.autopilots[0].mode == FLAVOURS["arduplane"].mode("FBWA")
        finally:
            proc.kill()
            proc.wait()
