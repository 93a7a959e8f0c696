"""Zenoh with mutual TLS and the ground's access-control list (issue 6 item 3).

Everything runs on 127.0.0.1 on a free port, with certificates made here: a CA, ``ground``,
two vehicles and an operator written by ``skylane ground zenoh-security``, and a second CA
whose certificate claims the CN ``ground``. The ground is the real ``GroundStation`` behind
``GroundNode`` on a session opened from the generated ``ground.json5``; vehicles open
sessions from their generated client configs.

No sleeps: every wait is a poll on a condition with a deadline. Where a message must NOT
arrive, the test sends a sentinel after it on the same path (same sender, same session,
same priority, reliable, so Zenoh delivers in order) and waits for the sentinel: once the
sentinel is there, anything sent before it that was going to arrive has arrived. The one
exception is a query the ACL drops, which can only end by its own timeout (1 s), after a
positive control showed the same query from a trusted certificate is answered.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

zenoh = pytest.importorskip("zenoh")

from ground.network import load_network_file  # noqa: E402
from ground.station import GroundStation  # noqa: E402
from ground.zenoh_io import GroundNode, open_session, send_route  # noqa: E402
from onboard.zenoh_io import ZenohIO, session_config  # noqa: E402
from protocols.wire.keys import generate_private_key  # noqa: E402
from protocols.wire.signing import Signer, key_id_of, open_envelope  # noqa: E402
from protocols.wire.zenoh_config import ZenohSettings  # noqa: E402
from skylane.cli import main  # noqa: E402
from skylane.zenoh_security import (  # noqa: E402
    make_ca,
    make_certificate,
    vehicle_config,
    write_config,
)
from tests.kit.waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
NETWORK_FILE = ROOT / "examples" / "network-demo.json"
NET = "purdue-demo"
pytestmark = pytest.mark.timeout(60)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Pki:
    dir: Path
    endpoint: str
    other_dir: Path


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    out = tmp_path_factory.mktemp("pki")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    args = ["ground", "zenoh-security", "--out", str(out), "--net", NET]
    args += ["--listen", endpoint, "--connect", endpoint, "--host", "localhost"]
    args += ["--vehicle", "uav1", "--vehicle", "uav2", "--operator", "ops"]
    assert main(args) == 0
    other = tmp_path_factory.mktemp("other-ca")
    ca, ca_key = make_ca(other, common_name="not-skylane")
    make_certificate(other, "ground", ca, ca_key)  # claims the ground's CN, wrong CA
    return Pki(out, endpoint, other)


@dataclass
class Ground:
    station: GroundStation
    node: GroundNode
    session: Any
    public_key: Any
    heard: list[bytes]  # payloads the ground's own session received on skylane/<net>/**


@pytest.fixture(scope="module")
def ground(pki: Pki) -> Iterator[Ground]:
    key = generate_private_key()
    station = GroundStation(
        load_network_file(NETWORK_FILE),
        clock=time.time,
        lambda_for=lambda link: 2.0,
        c_star_for=lambda link: 8.0,
        signer=Signer(key),
    )
    session = open_session(ZenohSettings(config_file=pki.dir / "ground.json5"))
    heard: list[bytes] = []
    sub = session.declare_subscriber(
        f"skylane/{NET}/**", lambda s: heard.append(s.payload.to_bytes())
    )
    stop = threading.Event()
    try:
        with GroundNode(station, session) as node:
            thread = threading.Thread(target=node.run, args=(stop, 0.05), daemon=True)
            thread.start()
            yield Ground(station, node, session, key.public_key(), heard)
            stop.set()
            thread.join(5.0)
    finally:
        stop.set()
        sub.undeclare()
        session.close()


def open_client(config: Path) -> Any:
    return zenoh.open(session_config(ZenohSettings(config_file=str(config))))


@pytest.fixture
def uav1(pki: Pki, ground: Ground) -> Iterator[Any]:
    s = open_client(pki.dir / "uav1.json5")
    yield s
    s.close()


@pytest.fixture
def uav2(pki: Pki, ground: Ground) -> Iterator[Any]:
    s = open_client(pki.dir / "uav2.json5")
    yield s
    s.close()


class Inbox:
    """What a subscriber on ``skylane/<net>/**`` received, as (key, payload) in order."""

    def __init__(self, session: Any) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(f"skylane/{NET}/**", self._on)

    def _on(self, sample: Any) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p in self.items]


# -- (a) a vehicle receives the ground's signed protocols over mutual TLS -----------------


def test_a_vehicle_gets_the_signed_protocols_over_mutual_tls(pki: Pki, ground: Ground) -> None:
    trusted = {key_id_of(ground.public_key): ground.public_key}
    uav1_config = ZenohSettings(config_file=str(pki.dir / "uav1.json5"))
    io = ZenohIO(NET, "uav1", clock=time.time, settings=uav1_config)
    offers: list[Any] = []
    with io:
        assert io.connected()
        io.watch_links(["F1", "T1"])  # subscribe + get (the late joiner's path)

        def got_both() -> bool:
            offers.extend(io.drain()[0])
            return {o.key for o in offers} >= {
                f"skylane/{NET}/link/{i}/protocol" for i in ("F1", "T1")
            }

        wait_for(got_both, what="the late joiner's protocols over TLS")
        # a new version put while the vehicle listens arrives through its subscriber too
        # the same document again: the ground raises its version above the current one
        reply, pubs = ground.station.on_swap("F1", json.dumps(_link_doc("F1")).encode())
        assert json.loads(reply)["ok"], reply
        ground.node.publish(pubs)
        version = json.loads(reply)["version"]

        def got_new() -> bool:
            offers.extend(io.drain()[0])
            return any(_payload(o.document, trusted).get("version") == version for o in offers)

        wait_for(got_new, what="the swapped protocol")
    for offer in offers:
        payload = _payload(offer.document, trusted)
        assert payload["network"] == NET and payload["link"] in ("F1", "T1")


def _payload(envelope: Any, trusted: dict[str, Any]) -> dict[str, Any]:
    payload, problems = open_envelope(envelope, trusted)
    assert problems == [] and payload is not None, problems
    return payload


def _link_doc(link_id: str) -> dict[str, Any]:
    links: list[dict[str, Any]] = json.loads(NETWORK_FILE.read_text())["links"]
    return next(d for d in links if d["link"] == link_id)


# -- (b) no certificate, a certificate of another CA, or plain TCP: no session ------------


def _client_config(tmp: Path, name: str, pki: Pki, tls: dict[str, Any]) -> Path:
    from skylane.zenoh_security import TlsFiles

    files = TlsFiles(pki.dir / "ca.pem", pki.dir / "uav1.pem", pki.dir / "uav1.key")
    conf = vehicle_config([pki.endpoint], files, connect_timeout_s=1.0)
    conf["transport"]["link"]["tls"] = tls
    return write_config(tmp / f"{name}.json5", conf)


def _other_ca_tls(pki: Pki) -> dict[str, Any]:
    """TLS settings of a client that trusts our CA but holds a certificate of another CA."""
    return {
        "root_ca_certificate": str(pki.dir / "ca.pem"),
        "connect_certificate": str(pki.other_dir / "ground.pem"),
        "connect_private_key": str(pki.other_dir / "ground.key"),
        "enable_mtls": True,
    }


def _impostor_config(tmp: Path, pki: Pki) -> Path:
    """A client config the ground must refuse: its certificate is of another CA."""
    return _client_config(tmp, "impostor", pki, _other_ca_tls(pki))


def test_only_a_certificate_of_the_ca_opens_a_session(
    pki: Pki, ground: Ground, tmp_path: Path
) -> None:
    good = open_client(pki.dir / "uav2.json5")  # positive control: same port, same shape
    try:
        assert list(good.info.peers_zid()) or list(good.info.routers_zid())
    finally:
        good.close()
    ca = str(pki.dir / "ca.pem")
    bad = {
        "no-certificate": {"root_ca_certificate": ca, "enable_mtls": True},
        "other-ca": _other_ca_tls(pki),
        "server-not-trusted": {  # the vehicle does not trust the ground's CA
            "root_ca_certificate": str(pki.other_dir / "ca.pem"),
            "connect_certificate": str(pki.dir / "uav1.pem"),
            "connect_private_key": str(pki.dir / "uav1.key"),
            "enable_mtls": True,
        },
    }
    for name, tls in bad.items():
        config = _client_config(tmp_path, name, pki, tls)
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_client(config).close()
    # plain TCP to the TLS port
    plain = zenoh.Config()
    plain.insert_json5("mode", '"client"')
    plain.insert_json5("scouting/multicast/enabled", "false")
    plain.insert_json5("connect/endpoints", json.dumps([pki.endpoint.replace("tls/", "tcp/")]))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(plain).close()


def test_the_executor_says_so_in_one_line(pki: Pki, ground: Ground, tmp_path: Path) -> None:
    """What ``skylane onboard`` prints (skylane: <OSError>) when the ground refuses it."""
    config = _impostor_config(tmp_path, pki)
    io = ZenohIO(NET, "uav9", clock=time.time, settings=ZenohSettings(config_file=str(config)))
    with pytest.raises(OSError) as err:
        io.__enter__()
    text = str(err.value)
    assert text.startswith("cannot open the Zenoh session: Unable to connect"), text
    assert pki.endpoint in text and "\n" not in text and ".rs:" not in text


# -- (c) the ACL: only the ground publishes link/** and route/** --------------------------


def test_a_vehicle_cannot_publish_protocols_or_routes(
    pki: Pki, ground: Ground, uav1: Any, uav2: Any
) -> None:
    inbox = Inbox(uav2)
    link_key = f"skylane/{NET}/link/F1/protocol"
    state_key = f"skylane/{NET}/vehicle/uav1/state"

    def probe() -> bool:  # until uav2's subscription has reached the ground, puts miss it
        ground.node.publish(ground.station.protocol_publications()[:1])
        return bool(inbox.items)

    wait_for(probe, what="uav2's subscription to reach the ground")
    cell_key = f"skylane/{NET}/state/5174_-11126/82787_-178015/uav1"  # its cell's key
    # positive control: uav1's state goes through the ground to uav2, on both keys
    uav1.put(state_key, b"state-1")
    uav1.put(cell_key, b"cell-state-1")
    wait_for(lambda: b"cell-state-1" in inbox.payloads(), what="uav1's states at uav2")
    assert b"state-1" in inbox.payloads()
    forged = {
        link_key: b"forged-protocol",
        f"skylane/{NET}/link/X/protocol": b"forged-new-link",
        f"skylane/{NET}/route/uav2": b'{"links": ["F1"]}',
        f"skylane/{NET}/route/Y": b"forged-route",
        f"skylane/{NET}/**": b"forged-wildcard",  # a wildcard put, which a deny rule misses
        f"skylane/{NET}/vehicle/uav2/state": b"forged-state",  # posing as another vehicle
        f"skylane/{NET}/state/5174_-11126/82787_-178015/uav2": b"forged-cell-state",
        f"skylane/{NET}/state/5174_-11126/82787_-178015/*": b"forged-cell-wildcard",
        f"skylane/{NET}/alert/stale/uav2": b"forged-alert",
    }
    for key, payload in forged.items():
        uav1.put(key, payload)
    uav1.put(f"skylane/{NET}/alert/stale/uav1", b"alert-1")  # a vehicle's alert: allowed
    uav1.put(state_key, b"state-2")  # the sentinel
    wait_for(lambda: b"state-2" in inbox.payloads(), what="the sentinel state")
    got = inbox.payloads()
    assert b"alert-1" in got
    assert [
        p for p in got if p.startswith(b"forged") or p == forged[f"skylane/{NET}/route/uav2"]
    ] == []
    # the ground's own session did not take them either (ingress is filtered at the ground)
    assert b"state-2" in ground.heard and b"alert-1" in ground.heard
    assert not set(ground.heard) & set(forged.values())
    # while the same puts from a trusted certificate (the operator's) do go through
    ops = open_client(pki.dir / "ops.json5")
    try:
        ops.put(f"skylane/{NET}/route/Y", b"operator-route")
        wait_for(lambda: b"operator-route" in inbox.payloads(), what="the operator's put")
    finally:
        ops.close()
    inbox.sub.undeclare()


def test_a_vehicle_cannot_answer_for_the_ground(
    pki: Pki, ground: Ground, uav1: Any, uav2: Any
) -> None:
    forged = b'{"forged": true}'
    queryable = uav1.declare_queryable(
        f"skylane/{NET}/**", lambda q: q.reply(str(q.key_expr).replace("*", "F1"), forged)
    )
    try:
        replies = [r.ok for r in uav2.get(f"skylane/{NET}/link/*/protocol", timeout=5.0) if r.ok]
        keys = sorted(str(r.key_expr) for r in replies)
        assert keys == sorted(k for k, _ in ground.station.protocol_publications())
        assert all(r.payload.to_bytes() != forged for r in replies)
    finally:
        queryable.undeclare()


def test_only_the_operator_may_command_the_ground(pki: Pki, ground: Ground, uav1: Any) -> None:
    ops = open_client(pki.dir / "ops.json5")
    try:
        reply = send_route(ops, NET, "uav7", ["F1", "T1"], timeout_s=5.0)
        assert reply is not None and reply["ok"], reply  # positive control
    finally:
        ops.close()
    assert ground.station.route_publications()
    # the same command from a vehicle is dropped at the ground: no reply within its timeout
    assert send_route(uav1, NET, "uav8", ["F1", "T1"], timeout_s=1.0) is None
    assert all("uav8" not in key for key, _ in ground.station.route_publications())


# -- (d) the command line with a bad --zenoh-config ----------------------------------------


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (None, "No such file or directory"),
        ('{ mode: "peer", \n', "line 2, column 1"),
        ("{ nosuchkey: 1 }", "unknown field `nosuchkey`"),
        ('{ mode: "bogus" }', "unknown variant `bogus`"),
    ],
)
@pytest.mark.parametrize("command", ["ground", "onboard", "swap"])
def test_a_bad_config_file_is_one_line_and_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    command: str,
    content: str | None,
    reason: str,
) -> None:
    path = tmp_path / "zenoh.json5"
    if content is not None:
        path.write_text(content)
    args = {
        "ground": ["ground", "--network", str(NETWORK_FILE), "--no-view"],
        "onboard": [
            "onboard",
            "--mavlink",
            "udpin://127.0.0.1:9",
            "--vehicle",
            "v",
            "--network",
            NET,
        ],
        "swap": ["ground", "swap", "F1", "LINKFILE"],
    }[command] + ["--zenoh-config", str(path)]
    if command == "swap":
        link = tmp_path / "f1.json"
        link.write_text(json.dumps(_link_doc("F1")))
        args[3] = str(link)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"skylane: Zenoh config {path}: ") and reason in err[0], err[0]


def test_a_config_zenoh_refuses_at_open_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "acl.json5"
    path.write_text('{ access_control: { enabled: true, rules: [{ id: "r", messages: ["put"], '
                    'permission: "deny", key_exprs: ["a/**"] }] } }')  # fmt: skip
    args = ["ground", "--network", str(NETWORK_FILE), "--no-view", "--zenoh-config", str(path)]
    args += ["--lambda-trials", "1"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"skylane: cannot open Zenoh with config {path}"), err
    assert "rules/subjects/policies" in err[-1]


def test_zenoh_security_refuses_to_overwrite_a_ca(
    pki: Pki, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (pki.dir / "ca.pem").read_bytes()
    args = ["ground", "zenoh-security", "--out", str(pki.dir), "--net", NET]
    assert main([*args, "--connect", pki.endpoint]) == 2
    assert "exists" in capsys.readouterr().err
    assert (pki.dir / "ca.pem").read_bytes() == before
    assert (pki.dir / "uav1.key").stat().st_mode & 0o077 == 0  # private keys are 0600


@pytest.mark.timeout(90)
def test_skylane_ground_serves_a_vehicle_with_the_generated_configs(
    tmp_path: Path,
) -> None:
    """The command line end to end: `skylane ground --zenoh-config` and a vehicle client."""
    import subprocess
    import sys

    endpoint = f"tls/127.0.0.1:{free_port()}"
    args = ["ground", "zenoh-security", "--out", str(tmp_path), "--net", NET]
    assert main([*args, "--listen", endpoint, "--connect", endpoint, "--vehicle", "uav1"]) == 0
    cmd = [sys.executable, "-m", "skylane", "ground", "--network", str(NETWORK_FILE)]
    cmd += ["--zenoh-config", str(tmp_path / "ground.json5"), "--no-view", "--lambda-trials", "1"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    keys: list[str] = []
    try:

        def served() -> bool:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            try:
                session = open_client(tmp_path / "uav1.json5")
            except zenoh.ZError:  # not listening yet
                return False
            try:
                replies = session.get(f"skylane/{NET}/link/*/protocol", timeout=2.0)
                keys[:] = sorted(str(r.ok.key_expr) for r in replies if r.ok)
            finally:
                session.close()
            return len(keys) == len(json.loads(NETWORK_FILE.read_text())["links"])

        wait_for(served, timeout_s=60.0, what="skylane ground over TLS")
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert f"listen {endpoint}" in err, err
    assert f"skylane/{NET}/link/F1/protocol" in keys


def test_a_vehicle_cannot_pose_as_another_in_liveliness(ground: Ground, uav1: Any) -> None:
    forged = uav1.liveliness().declare_token(f"skylane/{NET}/alive/uav2")
    own = uav1.liveliness().declare_token(f"skylane/{NET}/alive/uav1")  # after: the sentinel
    alive: list[str] = []

    def seen() -> bool:
        replies = ground.session.liveliness().get(f"skylane/{NET}/alive/*", timeout=2.0)
        alive[:] = [str(r.ok.key_expr) for r in replies if r.ok]
        return f"skylane/{NET}/alive/uav1" in alive

    try:
        wait_for(seen, what="uav1's own liveliness token at the ground")
        assert f"skylane/{NET}/alive/uav2" not in alive
    finally:
        own.undeclare()
        forged.undeclare()


def test_a_vehicle_sees_which_ground_shards_are_up(ground: Ground, uav1: Any) -> None:
    """The executor's ground watch (onboard.ground_watch) asks for the liveliness history of
    ``ground/link/*``: the ACL lets a vehicle ask that, as it lets it ask ``alive/*``."""
    served: list[str] = []

    def seen() -> bool:
        replies = uav1.liveliness().get(f"skylane/{NET}/ground/link/*", timeout=2.0)
        served[:] = sorted(str(r.ok.key_expr) for r in replies if r.ok)
        return bool(served)

    wait_for(seen, what="the ground's link tokens at uav1")
    links = [lk["link"] for lk in json.loads(NETWORK_FILE.read_text())["links"]]
    assert served == sorted(f"skylane/{NET}/ground/link/{lk}" for lk in links)


def test_a_vehicle_may_still_ask_for_admission(ground: Ground, uav1: Any) -> None:
    """The ACL lets an entry request through and its answer back (here a refusal: the
    request is empty, so the ground's admission says why)."""
    from ground.zenoh_io import query_json

    replies = query_json(uav1, f"skylane/{NET}/admission/F1", b"{}", timeout_s=5.0)
    assert [key for key, _ in replies] == [f"skylane/{NET}/admission/F1"]
    assert replies[0][1]["granted"] is False and replies[0][1]["reason"]


class Heartbeats:
    """An ArduCopter's HEARTBEAT every 50 ms to 127.0.0.1:port: all ``start()`` needs to
    get past the autopilot and open Zenoh (it asks for parameters and times out on them)."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.frame = bytes(mav.heartbeat_encode(2, 3, 1, 5, 4).pack(mav))
        self.port, self.stop = port, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(0.05):
            self.sock.sendto(self.frame, ("127.0.0.1", self.port))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


def test_the_executor_joins_the_ground_with_its_config(pki: Pki, ground: Ground) -> None:
    """``onboard.startup.start`` with ``zenoh_config``: a TLS client whose connect endpoint
    comes from the file, past the ACL: the ground then sees its liveliness token."""
    import asyncio
    import contextlib

    from onboard.config import RunnerConfig
    from onboard.startup import start

    port = free_port()
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{port}",
        vehicle="uav1",
        network=NET,
        route=("F1",),
        zenoh_config=str(pki.dir / "uav1.json5"),
        param_timeout_s=0.5,
    )
    beats = Heartbeats(port)

    def alive() -> bool:
        replies = ground.session.liveliness().get(f"skylane/{NET}/alive/uav1", timeout=2.0)
        return any(r.ok for r in replies)

    async def scenario() -> None:
        async with contextlib.AsyncExitStack() as stack:
            runner = await start(cfg, stack)
            assert runner.zio is not None and runner.zio.connected()
            await asyncio.to_thread(wait_for, alive, 10.0, "uav1's token at the ground")

    try:
        asyncio.run(scenario())
    finally:
        beats.close()


def test_skylane_onboard_refused_by_the_ground_is_one_line(
    pki: Pki, ground: Ground, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = _impostor_config(tmp_path, pki)
    port = free_port()
    beats = Heartbeats(port)
    try:
        args = ["onboard", "--mavlink", f"udpin://127.0.0.1:{port}", "--vehicle", "uav1"]
        status = main([*args, "--network", NET, "--zenoh-config", str(config)])
    finally:
        beats.close()
    assert status == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("skylane:")]
    assert len(err) == 1, err
    assert err[0].startswith("skylane: no Zenoh peer or router reachable at tls/"), err
    assert "does it accept this vehicle's certificate?" in err[0], err
    assert pki.endpoint in err[0]


def test_the_onboard_toml_key_is_the_long_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "missing.json5"
    toml = tmp_path / "onboard.toml"
    toml.write_text(
        f'mavlink = "udpin://127.0.0.1:9"\nvehicle = "v"\nnetwork = "{NET}"\n'
        f'zenoh-config = "{missing}"\n'
    )
    assert main(["onboard", "--config", str(toml)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"skylane: Zenoh config {missing}: No such file or directory (os error 2)"]
