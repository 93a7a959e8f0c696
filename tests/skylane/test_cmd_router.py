"""``skylane router``: a Zenoh router process that clients and peers reach, that meshes with
another (one router per region, docs/scaling.md), that stops cleanly on SIGTERM and refuses
bad input in one line. Everything on 127.0.0.1, routers on port 0 (the real port printed)."""

from __future__ import annotations

import contextlib
import json
import re
import socket
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from skylane.cli import main
from tests.kit.processes import skylane_process, stop
from tests.kit.waiting import wait_for

pytestmark = pytest.mark.timeout(120)


class RouterProcess:
    """A ``skylane router`` child whose stdout is read on a thread (its id and endpoints)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []  # stdout: its id and endpoints
        self.log: list[str] = []  # stderr: sessions opened and closed, stopped
        for stream, into in ((proc.stdout, self.lines), (proc.stderr, self.log)):
            threading.Thread(target=self._read, args=(stream, into), daemon=True).start()

    @staticmethod
    def _read(stream: Any, into: list[str]) -> None:
        for line in stream:
            into.append(line.rstrip("\n"))

    def endpoint(self) -> str:
        found = wait_for(
            lambda: next((m for ln in self.lines if (m := re.search(r"listening on (\S+)", ln))),
                         None),
            timeout_s=30.0, what=lambda: f"the router's endpoint (stdout so far {self.lines})",
        )  # fmt: skip
        return found.group(1)

    def zid(self) -> str:
        found = wait_for(
            lambda: next((m for ln in self.lines if (m := re.search(r"zenoh id (\w+)", ln))), None),
            timeout_s=30.0, what="the router's id",
        )  # fmt: skip
        return found.group(1)


@contextlib.contextmanager
def router(*args: str) -> Iterator[RouterProcess]:
    with skylane_process(
        "router", *args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as proc:
        yield RouterProcess(proc)


@contextlib.contextmanager
def session(mode: str, endpoint: str) -> Iterator[Any]:
    """A client or (connect-only) peer session of the router at ``endpoint``."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")  # no direct link: only via the router
    with zenoh.open(c) as s:
        yield s


def delivered(pub: Any, sub: Any, key: str) -> list[str]:
    """Subscribe on ``sub``, put on ``pub`` until one arrives (a subscription takes a moment
    to reach the publisher's side through the routers); what ``sub`` received."""
    got: list[str] = []
    sub.declare_subscriber(key, lambda s: got.append(s.payload.to_string()))
    n = [0]

    def put_and_check() -> bool:
        n[0] += 1
        pub.put(key, f"hello {n[0]}")
        return bool(got)

    wait_for(put_and_check, timeout_s=15.0, what=f"a put on {key} delivered")
    return got


def test_help_explains_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["router", "--help"]) == 0
    out = capsys.readouterr().out
    for word in ("--listen", "--connect", "--zenoh-config", "--config", "router mode", "SIGTERM"):
        assert word in out, word


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--listen", "nonsense"], "expected PROTOCOL/ADDRESS"),
        (["--listen", "tcp/127.0.0.1:99999"], "invalid port"),
        (["--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1"], "to connect to"),
        (["--zenoh-config", "/nonexistent/router.json5"], "No such file"),
        (["--config", "/nonexistent/router.toml"], "cannot read config"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["router", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("skylane: ") and says in err, err
    assert "Traceback" not in err


def test_a_port_in_use_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["router", "--listen", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Address already in use" in err, err


@pytest.fixture(scope="module")
def region_a(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RouterProcess]:
    """One router, set up from a --config TOML file, listening on a free port."""
    toml = tmp_path_factory.mktemp("router") / "router.toml"
    toml.write_text('listen = ["tcp/127.0.0.1:0"]\n')
    with router("--config", str(toml)) as r:
        yield r


def test_clients_and_peers_exchange_through_it(region_a: RouterProcess) -> None:
    endpoint = region_a.endpoint()
    assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", endpoint) and not endpoint.endswith(":0")
    zid = region_a.zid()
    with session("client", endpoint) as client, session("peer", endpoint) as peer:
        assert [str(z) for z in client.info.routers_zid()] == [zid]
        assert delivered(client, peer, "skylane/t/vehicle/a/state")
        assert delivered(peer, client, "skylane/t/vehicle/b/state")
        wait_for(lambda: any("session opened: peer" in ln for ln in region_a.log), 10.0,
                 lambda: f"the router's log of the peer's session: {region_a.log}")  # fmt: skip
        assert any("session opened: client" in ln for ln in region_a.log), region_a.log


def test_two_peers_that_do_not_listen_do_not_hear_each_other_through_it(
    region_a: RouterProcess,
) -> None:
    """Why the demo's ground is a client of its router (docs/scaling.md): a queryable on a
    non-listening peer answers a client of the same router (the positive control), but not
    another non-listening peer of it (eclipse-zenoh 1.10; a failure here means Zenoh now
    brokers between such peers, and the docs should say so)."""
    endpoint = region_a.endpoint()
    with session("peer", endpoint) as server, session("client", endpoint) as client:
        server.declare_queryable("skylane/t/q", lambda q: q.reply("skylane/t/q", "answer"))

        def answers(s: Any) -> list[str]:
            return [r.ok.payload.to_string() for r in s.get("skylane/t/q", timeout=1.0) if r.ok]

        wait_for(lambda: answers(client) == ["answer"], 10.0, "the client's answer")
        with session("peer", endpoint) as other_peer:
            wait_for(lambda: list(other_peer.info.routers_zid()), 10.0, "the peer's router")
            assert answers(other_peer) == []
            assert answers(client) == ["answer"]  # still there, still answering


def test_two_meshed_routers_carry_a_region_to_the_other_and_sigterm_stops_one(
    region_a: RouterProcess,
) -> None:
    """The deployment of docs/scaling.md: a publisher on region A's router, a subscriber on
    region B's, the two routers meshed by B's --connect; then B stops on SIGTERM."""
    a_ep = region_a.endpoint()
    with router("--listen", "tcp/127.0.0.1:0", "--connect", a_ep) as b:
        b_ep = b.endpoint()
        wait_for(lambda: f"skylane router: connecting to {a_ep}" in b.lines, 10.0, "b's line")
        with session("client", a_ep) as in_a, session("client", b_ep) as in_b:
            assert [str(z) for z in in_a.info.routers_zid()] == [region_a.zid()]
            assert [str(z) for z in in_b.info.routers_zid()] == [b.zid()]
            got = delivered(in_a, in_b, "skylane/t/vehicle/c/state")
            assert got[0].startswith("hello")
        assert any("session opened: router" in ln for ln in b.log), b.log
        assert stop(b.proc) == 0
        wait_for(lambda: "skylane router: stopped" in b.log, 10.0, lambda: f"b's log {b.log}")
        assert not any("Traceback" in ln for ln in b.log), b.log


def test_a_tls_router_with_the_acl_carries_a_vehicle_and_drops_its_forgeries(
    tmp_path: Path,
) -> None:
    """``--zenoh-config`` with the ground's TLS listener and ACL of docs/zenoh-security.md
    (the router's own code in-process, skylane.commands.router.serve): a vehicle's own state
    reaches another vehicle through it; the same vehicle's forged state of another and its
    protocol put are dropped (sent before a sentinel that arrives: on the same path in
    order); plain TCP to the TLS port gets no session."""
    from protocols.wire.zenoh_config import ZenohSettings
    from skylane.commands.router import serve
    from skylane.zenoh_security import write_security_set

    pki = write_security_set(tmp_path, "t", ["tls/127.0.0.1:0"], ["tls/127.0.0.1:7447"],
                             ["uav1", "uav2"])  # fmt: skip
    stop, ready = threading.Event(), []
    settings = ZenohSettings(config_file=str(pki.ground_config))
    t = threading.Thread(target=serve, args=(settings, stop), kwargs={"on_ready": ready.append})
    t.start()
    try:
        wait_for(lambda: ready, 15.0, "the TLS router")
        (endpoint,) = ready[0].listen
        assert endpoint.startswith("tls/127.0.0.1:") and not endpoint.endswith(":0")

        def vehicle(name: str) -> Any:
            c = zenoh.Config.from_file(str(pki.vehicles[name][1]))
            c.insert_json5("connect/endpoints", json.dumps([endpoint]))
            return zenoh.open(c)

        with vehicle("uav1") as uav1, vehicle("uav2") as uav2:
            got: list[tuple[str, str]] = []
            uav2.declare_subscriber(
                "skylane/t/**", lambda s: got.append((str(s.key_expr), s.payload.to_string()))
            )
            own = "skylane/t/vehicle/uav1/state"
            wait_for(lambda: uav1.put(own, "1") or got, 15.0, "uav1's own state")
            uav1.put("skylane/t/vehicle/uav2/state", "forged")
            uav1.put("skylane/t/link/L1/protocol", "forged")
            uav1.put(own, "sentinel")
            wait_for(lambda: (own, "sentinel") in got, 15.0, "the sentinel")
            assert {key for key, _ in got} == {own} and "forged" not in {p for _, p in got}
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", json.dumps([endpoint.replace("tls/", "tcp/")]))
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(plain)
    finally:
        stop.set()
        t.join(timeout=15.0)
    assert not t.is_alive()
