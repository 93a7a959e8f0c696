"""``skylane router``: a Zenoh router (zenohd's engine), one per region (docs/scaling.md)."""

from __future__ import annotations

import logging
import re
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import click

from skylane.commands.options import (
    DEFAULT_ZENOH_ENDPOINT,
    CommandError,
    config_option,
    zenoh_settings,
)

log = logging.getLogger("skylane.router")


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@config_option
@click.option("--listen", "listen", multiple=True, metavar="ENDPOINT",
              help="Where clients, peers and other routers reach it (repeatable; port 0: a "
              "free port, printed). Default tcp/127.0.0.1:7447 unless --zenoh-config gives "
              "its own; a given --listen replaces the file's list.")  # fmt: skip
@click.option("--connect", "connect", multiple=True, metavar="ENDPOINT",
              help="Another router to mesh with, e.g. the next region's "
              "tcp/10.0.1.1:7447 (repeatable; dialled again until it answers, and after it "
              "goes).")  # fmt: skip
@click.option("--zenoh-config", "zenoh_config", metavar="FILE",
              help="Zenoh 1.x JSON5/JSON/YAML config to start from: TLS and the ACL of "
              "docs/zenoh-security.md (put the same access_control in every router that "
              "vehicles reach). Opened as a router whatever its mode says.")  # fmt: skip
def router(listen: tuple[str, ...], connect: tuple[str, ...], zenoh_config: str | None) -> None:
    """Run a Zenoh router: the ground, its shards and the executors of a region connect to it
    (as Zenoh clients, docs/scaling.md), and it meshes with the routers of the other regions
    (--connect).

    It is eclipse-zenoh opened in router mode, the engine of zenohd (not a broker of
    skylane's own). At start it prints its Zenoh id and the endpoints it listens on, then
    one line per session that opens or closes; SIGINT or SIGTERM stops it cleanly (exit 0).
    A malformed endpoint, a port already in use or a config Zenoh cannot read is one line
    and exit status 2. Example: ``skylane router --listen tcp/0.0.0.0:7447 --connect
    tcp/10.0.1.1:7447``; the same from ``--config router.toml``: ``listen =
    ["tcp/0.0.0.0:7447"]`` and ``connect = ["tcp/10.0.1.1:7447"]``."""
    if not listen and zenoh_config is None:
        listen = (DEFAULT_ZENOH_ENDPOINT,)
    settings = zenoh_settings(connect=connect, listen=listen, config_file=zenoh_config)
    for endpoint in connect:  # Zenoh takes any string here and retries it for ever
        check_dial(endpoint)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve(settings, stop, on_ready=_print_ready, on_event=_echo)
    _echo("stopped")


def serve(
    settings: Any,
    stop: threading.Event,
    *,
    on_ready: Callable[[Any], None] | None = None,
    on_event: Callable[[str], None] | None = None,
) -> Any:
    """Open the router for ``settings`` (a ``ZenohSettings``), call ``on_ready(info)`` with
    its :class:`skylane.router_io.RouterInfo`, and route until ``stop`` is set.

    Raises
    ------
    protocols.wire.endpoints.EndpointError
        An endpoint is malformed or cannot be bound (in use), or a router cannot be opened.
    protocols.wire.zenoh_config.ZenohConfigError
        The config file cannot be read or Zenoh refuses it.
    """
    from skylane.router_io import Router

    with Router(settings, on_event=on_event) as r:
        info = r.info()
        if on_ready is not None:
            on_ready(info)
        t0 = time.monotonic()
        stop.wait()
        links = r.links()
        (on_event or log.info)(
            f"stopping after {time.monotonic() - t0:.1f} s with {len(links)} open session(s)"
        )
    return info


def check_dial(endpoint: str) -> None:
    """Raise :class:`CommandError` unless an IP endpoint (tcp, udp, tls, quic, ws) to dial
    reads ``PROTO/HOST:PORT`` with a port in 1..65535 (Zenoh checks listeners when it binds
    them, but keeps dialling a malformed ``--connect`` without a word)."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic", "ws"):
        return
    host, colon, port = re.split(r"[#?]", address, maxsplit=1)[0].rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CommandError(f"bad Zenoh endpoint {endpoint!r} to connect to: expected "
                           f"{proto}/HOST:PORT with PORT in 1..65535")  # fmt: skip


def _echo(line: str) -> None:
    click.echo(f"skylane router: {line}", err=True)


def _print_ready(info: Any) -> None:
    click.echo(f"skylane router: zenoh id {info.zid}")
    for ep in info.listen:
        click.echo(f"skylane router: listening on {ep}")
    for ep in info.connect:
        click.echo(f"skylane router: connecting to {ep}")
