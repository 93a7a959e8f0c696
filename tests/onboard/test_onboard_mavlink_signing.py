"""The executor with ``--mavlink-key`` against the SITL with ``--mavlink-key``, over real UDP.

Same key: the executor meets the autopilot, its signed GUIDED commands are executed, nothing
is dropped on either side. Another key, or an autopilot that does not sign: start() fails
with a line that says which, not "no HEARTBEAT". ``--setup-signing`` gives an unsigned
SITL the key (refused while armed, as ArduPilot does). Every wait is a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from onboard.config import RunnerConfig
from onboard.startup import start
from onboard.state import Phase
from protocols.wire.endpoints import EndpointError
from protocols.wire.mavlink_signing import write_mavlink_key
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from skylane.cli import main
from tests.kit.waiting import async_wait_for

pytestmark = pytest.mark.timeout(90)
KEY = hashlib.sha256(b"skylane onboard test").digest()
OTHER = hashlib.sha256(b"somebody else").digest()


def _key_file(tmp_path: Path, key: bytes, name: str = "mav.key") -> str:
    path = tmp_path / name
    write_mavlink_key(path, key)
    return str(path)


def _runner_config(tmp_path: Path, doc: dict[str, Any], port: int, **kw: Any) -> RunnerConfig:
    proto = tmp_path / "l1.json"
    proto.write_text(json.dumps(doc))
    return RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{port}",
        vehicle="uav1",
        network="purdue-demo",
        route=("L1",),
        zenoh=False,
        protocol_files=(str(proto),),
        **kw,
    )


def test_same_key_flies_and_nothing_is_dropped(tmp_path: Path, make_doc, arduplane_sitl) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc()
    port = free_udp_port_base(1)
    cfg = _runner_config(tmp_path, doc, port, mavlink_key=_key_file(tmp_path, KEY))

    async def scenario(server: BackgroundSitl) -> None:
        stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            runner = await start(cfg, stack)
            assert runner.adapter.envelope is not None  # PARAM_VALUEs came through, signed
            running = asyncio.create_task(runner.run(stop))
            try:
                await async_wait_for(lambda: runner.state.phase == Phase.FOLLOWING, 20, "following")
                ap = server.sitl.autopilots[0]
                # the executor's GUIDED_CHANGE_HEADING (signed) was executed
                await async_wait_for(lambda: ap.g_heading is not None, 10, "heading command taken")
            finally:
                stop.set()
                await running
            guard = runner.mav.guard
            assert guard is not None and guard.rejected_total == 0
            assert runner.mav.store.status is not None

    with BackgroundSitl(arduplane_sitl(doc, KEY), f"udpout://127.0.0.1:{port}", 2.0) as server:
        asyncio.run(scenario(server))
        link = server.sitl.links[0]
        assert server.sitl.signing_rejected == 0
        # the executor's stream (link id 0, the autopilot's sysid, compid 191) was accepted
        assert link.signing.signer is not None and (0, 1, 191) in link.signing.signer.streams


@pytest.mark.parametrize(
    ("sitl_key", "needle"),
    [(OTHER, "are signed with another key than --mavlink-key"), (None, "are unsigned")],
    ids=["another-key", "unsigned"],
)
def test_wrong_key_or_unsigned_autopilot_is_a_specific_error(
    tmp_path: Path,
    make_doc,  # type: ignore[no-untyped-def]
    arduplane_sitl,
    sitl_key: bytes | None,
    needle: str,
) -> None:
    doc = make_doc()
    port = free_udp_port_base(1)
    cfg = _runner_config(
        tmp_path, doc, port, mavlink_key=_key_file(tmp_path, KEY), connect_timeout_s=3.0
    )

    async def scenario() -> str:
        async with contextlib.AsyncExitStack() as stack:
            with pytest.raises(EndpointError) as info:
                await start(cfg, stack)
        return str(info.value)

    with BackgroundSitl(arduplane_sitl(doc, sitl_key), f"udpout://127.0.0.1:{port}", 2.0) as server:
        message = asyncio.run(scenario())
        assert needle in message and "sysid 1 compid 1" in message, message
        assert "no autopilot HEARTBEAT" not in message
        # the executor's own frames changed nothing in a keyed SITL
        if sitl_key is not None:
            assert server.sitl.signing_rejected > 0
            assert server.sitl.autopilots[0].g_heading is None


def test_no_heartbeat_at_all_is_still_its_own_error(tmp_path: Path, make_doc) -> None:  # type: ignore[no-untyped-def]
    port = free_udp_port_base(1)
    cfg = _runner_config(
        tmp_path, make_doc(), port, mavlink_key=_key_file(tmp_path, KEY), connect_timeout_s=0.5
    )

    async def scenario() -> str:
        async with contextlib.AsyncExitStack() as stack:
            with pytest.raises(EndpointError) as info:
                await start(cfg, stack)
        return str(info.value)

    assert "no autopilot HEARTBEAT" in asyncio.run(scenario())


@pytest.mark.parametrize("armed", [False, True])
def test_setup_signing_gives_the_sitl_the_key_unless_armed(
    tmp_path: Path,
    make_doc,  # type: ignore[no-untyped-def]
    arduplane_sitl,
    armed: bool,
) -> None:
    doc = make_doc()
    port = free_udp_port_base(1)
    cfg = _runner_config(
        tmp_path,
        doc,
        port,
        mavlink_key=_key_file(tmp_path, KEY),
        setup_signing=True,
        connect_timeout_s=3.0,
    )

    async def scenario() -> str:
        async with contextlib.AsyncExitStack() as stack:
            try:
                runner = await start(cfg, stack)
            except EndpointError as exc:
                return str(exc)
            assert runner.mav.store.status is not None  # a correctly signed HEARTBEAT
            return ""

    config = arduplane_sitl(doc, None, flying=armed)  # spawned flying = armed
    with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", 2.0) as server:
        message = asyncio.run(scenario())
        signer = server.sitl.links[0].signing.signer
        if armed:
            assert "are unsigned" in message and "--setup-signing was sent" in message, message
            assert signer is None
        else:
            assert message == ""
            assert signer is not None and signer.key == KEY


# ------------------------------------------------------------------ command line
def test_help_lists_the_signing_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["onboard", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--mavlink-key" in out and "--setup-signing" in out


@pytest.mark.parametrize(
    ("content", "mode", "needle"),
    [
        (None, 0o600, "no such file"),
        ("12" * 31, 0o600, "64 hex digits"),
        ("xy" * 32, 0o600, "not hex"),
        (KEY.hex(), 0o640, "chmod 600"),
    ],
)
def test_bad_key_file_is_one_line_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: str | None,
    mode: int,
    needle: str,
) -> None:
    path = tmp_path / "k.key"
    if content is not None:
        path.write_text(content)
        path.chmod(mode)
    toml = tmp_path / "onboard.toml"
    toml.write_text(f'mavlink-key = "{path}"\n')  # the TOML key, too
    argv = ["onboard", "--config", str(toml), "--mavlink", "udpout://127.0.0.1:9",
            "--vehicle", "v", "--network", "n", "--no-zenoh"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and str(path) in err[0], err


def test_setup_signing_needs_a_key(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["onboard", "--mavlink", "udpout://127.0.0.1:9", "--vehicle", "v", "--network", "n",
            "--no-zenoh", "--setup-signing"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--setup-signing needs --mavlink-key" in err[0], err


def test_wrong_key_on_the_command_line_is_one_line_exit_2(  # type: ignore[no-untyped-def]
    tmp_path: Path, make_doc, arduplane_sitl
) -> None:
    port = free_udp_port_base(1)
    key_file = _key_file(tmp_path, KEY)
    with BackgroundSitl(arduplane_sitl(make_doc(), OTHER), f"udpout://127.0.0.1:{port}", 2.0):
        proc = subprocess.run(
            [sys.executable, "-m", "skylane", "onboard", "--mavlink", f"udpin://127.0.0.1:{port}",
             "--vehicle", "v", "--network", "n", "--no-zenoh", "--mavlink-key", key_file,
             "--connect-timeout-s", "3"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("skylane: HEARTBEATs from sysid 1"), lines
    assert "are signed with another key than --mavlink-key" in lines[0]
