"""``skylane ground``: the ground station (broadcaster, admission, monitor) and its operator
commands ``skylane ground swap LINK FILE`` and ``skylane ground route VEHICLE L1,L2``."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import click
import zenoh

from ground.certificates import Certificates
from ground.monitor import MonitorConfig
from ground.network import load_network_file, load_routes
from ground.shard import Shard, shard_of
from ground.station import GroundStation, estimate_lambda_s
from ground.zenoh_io import GroundNode, claim_links, open_session, send_route, send_swap
from protocols import Problem, ProtocolRejected, load_link
from protocols.wire.keys import load_private_key
from protocols.wire.signing import Signer
from protocols.wire.zenoh_config import ZenohSettings, build_config, config_endpoints
from skylane.certificate.options import certificate_option
from skylane.commands.ground_security import zenoh_security
from skylane.commands.journal import default_journal_path, open_journal
from skylane.commands.options import (
    DEFAULT_ZENOH_ENDPOINT,
    CommandError,
    F,
    config_option,
    path_option,
    shown,
    zenoh_option,
    zenoh_settings,
)
from skylane.commands.web import serve_station, web_options

log = logging.getLogger("skylane.ground")
RELOAD_POLL_S = 1.0
#: the monitor's default state rate per vehicle (docs/deploy.md "Sharding the ground": with
#: stale_after_s 0.5 s a state every 0.2 s leaves room for one lost state, the malfunction
#: test's 1 s hold sees 5 samples, and a C1-C3 breach is sampled within 0.2 s)
DEFAULT_MONITOR_RATE_HZ = 5.0


def _link_ids(values: tuple[str, ...]) -> list[str]:
    """``--links L1,L2 --links L3`` (or a TOML list) as one list of ids."""
    return [x.strip() for v in values for x in v.split(",") if x.strip()]


def monitor_config_for(rate_hz: float) -> MonitorConfig:
    """The monitor's thresholds at ``rate_hz`` states per vehicle: a vehicle is stale after
    2.5 state periods, never less than the default 0.5 s."""
    stale = MonitorConfig().stale_after_s
    return MonitorConfig(stale_after_s=max(stale, 2.5 / rate_hz) if rate_hz > 0 else stale)


def _zenoh_config_option(what: str) -> Callable[[F], F]:
    return zenoh_option(
        "config",
        f"Zenoh JSON5 config file (TLS, access control: docs/zenoh-security.md, "
        f"`skylane ground zenoh-security`); {what} Multicast scouting stays off.",
        metavar="FILE",
    )


def _shown_endpoints(settings: ZenohSettings) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(listen, connect) the session uses, for the log line and the view: the options',
    else the config file's."""
    if settings.config_file is None:
        return settings.listen, settings.connect
    file_only = ZenohSettings(config_file=settings.config_file)
    f_listen, f_connect = config_endpoints(build_config(file_only, zenoh).get_json)
    return settings.listen or tuple(f_listen), settings.connect or tuple(f_connect)


@click.group(
    name="ground",
    invoke_without_command=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)
@config_option
@path_option(
    "--network",
    "network_path",
    dir_okay=False,
    metavar="FILE",
    help="Network file (skylane.network/1) or a single link file (skylane.link/1) to "
    "broadcast. Edit it while running and the ground publishes new versions of the links "
    "that changed (it checks the file's mtime every second, or on SIGHUP).",
)
@zenoh_option(
    "listen",
    f"Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable). Default "
    f"{DEFAULT_ZENOH_ENDPOINT} when neither --zenoh-listen nor --zenoh-connect is given.",
    metavar="ENDPOINT",
)
@zenoh_option(
    "connect",
    "Zenoh endpoint (a router or peer) to connect to, e.g. tcp/10.0.0.2:7447 "
    "(repeatable). Multicast scouting is off: peers are found only through these.",
    metavar="ENDPOINT",
)
@path_option(
    "--routes",
    "routes_path",
    dir_okay=False,
    metavar="FILE",
    help='JSON object {"vehicle": ["L1", "L2"], ...}: routes published on '
    "skylane/<net>/route/<vehicle> (more with `skylane ground route`).",
)
@path_option(
    "--key",
    "key_path",
    dir_okay=False,
    metavar="KEYFILE",
    help="Ed25519 private key (skylane keys new): sign every protocol published "
    "(skylane.signed/1, docs/signing.md). Vehicles run with --trust DIR holding its .pub.",
)
@certificate_option
@_zenoh_config_option(
    "its mode and endpoints apply unless --zenoh-listen / --zenoh-connect replace them "
    f"(no default {DEFAULT_ZENOH_ENDPOINT} with a file)."
)
@path_option(
    "--journal",
    "journal_path",
    dir_okay=False,
    metavar="FILE",
    help="The ground's journal (SQLite): every protocol version, route, admission, alert and "
    "operator action is recorded there before it is acted on, and a ground started on it "
    "resumes (docs/reliability.md). Default: $SKYLANE_STATE_DIR (else "
    "~/.local/state/skylane)/<net>-<hash of the network file's path>.journal (with --links or "
    "--name: <net>-<shard name>-<hash>.journal), printed at start.",
)
@click.option("--no-journal", is_flag=True, help="Keep nothing: a restart starts afresh.")
@click.option(
    "--links",
    "links",
    multiple=True,
    metavar="L1,L2,...",
    help="Serve only these links of the network (a ground shard: their protocols, admission "
    "and monitor; repeatable). Default: every link. Each link is served by one shard: a "
    "shard started for a link another one serves exits with status 2 (docs/deploy.md).",
)
@click.option(
    "--name",
    "shard_name",
    default=None,
    metavar="NAME",
    help="The shard's name, in ground/stats/<NAME> and its default journal's file name. "
    "Default: the first of --links, or 'ground' without --links.",
)
@shown(
    "--monitor-rate-hz",
    default=DEFAULT_MONITOR_RATE_HZ,
    type=click.FloatRange(0.0, 100.0),
    help="At most this many states per vehicle per second into the monitor (0: every "
    "state); executors keep their full neighbour rate. Below 5 Hz the stale threshold "
    "grows to 2.5 state periods.",
)
@click.option(
    "--legacy-states/--no-legacy-states",
    default=True,
    show_default=True,
    help="Also hear states on the legacy skylane/<net>/vehicle/*/state key (older "
    "executors; one release). Off where every publisher puts cell keys: a shard then "
    "receives only its tiles' states.",
)
@click.option("--no-view", is_flag=True, help="No live terminal view; log lines only.")
@web_options("the ground's live picture (links, aircraft, alerts)")
@shown(
    "--lambda-trials",
    default=16,
    type=click.IntRange(1, 1000),
    help="Simulated trials per link for Prop. 1's lambda, estimated once at start.",
)
@shown("--tick-s", default=0.1, type=click.FloatRange(0.01, 1.0),
       help="Monitor period, seconds (alerts come within about one period).")  # fmt: skip
@shown("--admission", default="fixed", type=click.Choice(["fixed", "adaptive"]),
       help="fixed: admit by each link's certified lambda and the requests' kappa; adaptive: "
       "by the larger of those and what the live traffic shows, never more than certified "
       "(docs/admission.md).")  # fmt: skip
@click.pass_context
def ground(
    ctx: click.Context,
    network_path: Path | None,
    zenoh_listen: tuple[str, ...],
    zenoh_connect: tuple[str, ...],
    routes_path: Path | None,
    key_path: Path | None,
    certificate_paths: tuple[Path, ...],
    zenoh_config: str | None,
    journal_path: Path | None,
    no_journal: bool,
    no_view: bool,
    lambda_trials: int,
    tick_s: float,
    admission: str,
    links: tuple[str, ...],
    shard_name: str | None,
    monitor_rate_hz: float,
    legacy_states: bool,
    **web: Any,
) -> None:
    """Run the ground station: broadcast the network's protocols and routes, admit vehicles
    into links (M per T, Prop. 3), and monitor every vehicle's state, publishing alerts.

    With --links it is one shard of the network's ground: it serves those links only, and
    others serve the rest (docs/deploy.md). Stop it with Ctrl-C (SIGINT) or SIGTERM.
    """
    if ctx.invoked_subcommand is not None:
        return
    if network_path is None:
        raise CommandError("ground: --network FILE is required (see skylane ground --help)")
    network = load_network_file(network_path)
    shard = shard_of(network, _link_ids(links), shard_name)
    routes = load_routes(routes_path, network) if routes_path is not None else {}
    signer = Signer(load_private_key(key_path)) if key_path is not None else None
    certificates = Certificates.load(certificate_paths, network) if certificate_paths else None
    settings = zenoh_settings(
        zenoh_connect, zenoh_listen, zenoh_config, default_listen=(DEFAULT_ZENOH_ENDPOINT,)
    )
    listen, connect = _shown_endpoints(settings)
    if journal_path is None and not no_journal and (links or shard_name):
        # two shards on one machine never share a journal: the shard's name is in the file's
        journal_path = default_journal_path(network_path, f"{network.name}-{shard.name}")
    with open_session(settings) as session:
        claim_links(session, network.name, shard.links)  # before anything is estimated
        journal = open_journal(journal_path, no_journal, network_path, network.name)
        with journal:
            _run(
                network_path,
                network,
                routes=routes,
                session=session,
                listen=listen,
                connect=connect,
                view=not no_view,
                lambda_trials=lambda_trials,
                tick_s=tick_s,
                signer=signer,
                journal=None if isinstance(journal, contextlib.nullcontext) else journal,
                web=web,
                certificates=certificates,
                admission=admission,
                shard=shard,
                monitor_rate_hz=monitor_rate_hz,
                legacy_states=legacy_states,
            )


def _run(
    network_path: Path,
    network: Any,
    *,
    routes: dict[str, tuple[str, ...]],
    session: Any,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    view: bool,
    lambda_trials: int,
    tick_s: float,
    signer: Signer | None = None,
    journal: Any = None,
    web: dict[str, Any] | None = None,
    certificates: Certificates | None = None,
    admission: str = "fixed",
    shard: Shard | None = None,
    monitor_rate_hz: float = DEFAULT_MONITOR_RATE_HZ,
    legacy_states: bool = True,
) -> None:
    import os

    stop = threading.Event()
    reload_now = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, lambda *_: reload_now.set())
    n_links = len(shard.links) if shard is not None else len(network.links)
    click.echo(f"skylane ground: estimating lambda for {n_links} link(s)...", err=True)
    station = GroundStation(
        network,
        clock=time.time,
        routes=routes,
        lambda_for=partial(estimate_lambda_s, trials=lambda_trials),
        signer=signer,
        journal=journal,
        start_doc={"pid": os.getpid(), "journal": str(getattr(journal, "path", "")),
                   "shard": shard.name if shard else "ground"},
        admission=admission,
        shard=shard,
        monitor_config=monitor_config_for(monitor_rate_hz),
    )  # fmt: skip
    if admission == "adaptive":
        click.echo("skylane ground: adaptive admission (docs/admission.md)", err=True)
    if journal is None:
        click.echo("skylane ground: no journal (--no-journal): a restart starts afresh", err=True)
    else:
        click.echo(f"skylane ground: journal {journal.path}", err=True)
    if station.recovered.last_seq:
        r = station.recovered
        click.echo(
            f"skylane ground: resumed from the journal ({r.last_seq} events, "
            f"{len(r.grants)} grant(s), {len(r.routes)} route(s), {len(r.open_alerts)} open "
            f"alert(s){'' if r.clean_stop else '; the last run did not stop cleanly'})",
            err=True,
        )
    if signer is not None:
        click.echo(f"skylane ground: signing protocols with key {signer.key_id}", err=True)
    for line in certificates.describe() if certificates is not None else ():
        click.echo(f"skylane ground: {line}", err=True)
    endpoints = " ".join([f"listen {e}" for e in listen] + [f"connect {e}" for e in connect])
    mtime = _mtime(network_path)
    last_poll = time.monotonic()
    # the tokens were listened for at start (claim_links); one more look before declaring
    node = GroundNode(station, session, certificates, period_s=tick_s, claim_window_s=0.0,
                      monitor_rate_hz=monitor_rate_hz, legacy_states=legacy_states)  # fmt: skip
    with node, serve_station(station, **(web or {})):
        rate = f"{monitor_rate_hz:g} Hz per vehicle" if monitor_rate_hz else "every state"
        click.echo(
            f"skylane ground: shard {node.shard.name} serving {network.name} "
            f"({', '.join(node.shard.links)}) on {endpoints}; monitor {rate}"
            f"{', legacy state key too' if legacy_states else ''}",
            err=True,
        )
        live: Any = contextlib.nullcontext()
        if view:
            from rich.live import Live

            # alerts show in the view; log lines would tear it
            logging.getLogger("ground").setLevel(logging.ERROR)
            from ground.view import render

            live = Live(
                render(station.snapshot(), network.name, endpoints),
                refresh_per_second=4,
                screen=False,
            )
        with live:
            while not stop.wait(tick_s):
                node.step()
                if station.journal_failure is not None:
                    station.close()
                    raise CommandError(
                        f"ground stopped: the journal cannot be written ({station.journal_failure})"
                    )
                if reload_now.is_set() or time.monotonic() - last_poll >= RELOAD_POLL_S:
                    last_poll = time.monotonic()
                    now_mtime = _mtime(network_path)
                    if reload_now.is_set() or now_mtime != mtime:
                        reload_now.clear()
                        mtime = now_mtime
                        _reload(network_path, station, node)
                if view:
                    live.update(
                        render(
                            station.snapshot(), network.name, endpoints, station.upcoming_entries()
                        )
                    )
    station.close("stopped by a signal")
    click.echo("skylane ground: stopped", err=True)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return -1.0


def _reload(path: Path, station: GroundStation, node: GroundNode) -> None:
    try:
        network = load_network_file(path)
        pubs = station.reload(network)
    except ProtocolRejected as exc:
        for line in exc.lines():
            log.error("reload refused, keeping the current protocols: %s", line)
        return
    node.publish(pubs)
    log.warning("reloaded %s: %d link(s) changed", path, len(pubs))


def _refused(reply: dict[str, Any], source: str) -> ProtocolRejected:
    """The ground's refusal as the typed error the command line prints one line per reason."""
    problems = [Problem("", str(p)) for p in reply.get("problems", [])] or [
        Problem("", "refused by the ground station")
    ]
    return ProtocolRejected(problems, source)


def _operator_options(f: F) -> F:
    """``--zenoh-connect``, ``--zenoh-config`` and ``--timeout-s`` of the operator commands."""
    for option in reversed([
        zenoh_option("connect", "Where the running ground listens (repeatable). Default "
                     f"{DEFAULT_ZENOH_ENDPOINT}.", metavar="ENDPOINT"),
        _zenoh_config_option("e.g. an operator's TLS client config."),
        shown("--timeout-s", default=5.0, help="How long to wait for it."),
    ]):  # fmt: skip
        f = option(f)
    return f


def _ask_ground(
    zenoh_connect: tuple[str, ...],
    zenoh_config: str | None,
    ask: Callable[[Any], dict[str, Any] | None],
    source: str,
    silence: str,
) -> dict[str, Any]:
    """Open an operator's session, ``ask`` the running ground, and return its grant.

    Raises
    ------
    CommandError
        No ground answered (``silence`` says what was asked of whom).
    ProtocolRejected
        The ground refused, with every reason (``source`` names what it refused).
    """
    settings = zenoh_settings(
        zenoh_connect, (), zenoh_config, default_connect=(DEFAULT_ZENOH_ENDPOINT,)
    )
    with open_session(settings) as session:
        reply = ask(session)
    if reply is None:
        raise CommandError(silence)
    if not reply.get("ok"):
        raise _refused(reply, source)
    return reply


@ground.command("swap")
@click.argument("link_id", metavar="LINK")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path), metavar="FILE")
@_operator_options
def swap(
    link_id: str,
    file: Path,
    zenoh_connect: tuple[str, ...],
    zenoh_config: str | None,
    timeout_s: float,
) -> None:
    """Replace LINK's protocol with the link document in FILE, on the running ground.

    The ground publishes it with a version above the current one (raised if FILE's is not
    higher). An invalid FILE is refused, with every reason, and exit status 2.
    """
    link = load_link(file)
    if link.link_id != link_id:
        raise CommandError(f"{file}: link: is {link.link_id!r}, not {link_id!r}")
    reply = _ask_ground(
        zenoh_connect,
        zenoh_config,
        lambda s: send_swap(s, link.network, link_id, file.read_bytes(), timeout_s),
        str(file),
        f"no ground station of {link.network!r} answered within {timeout_s:g} s "
        f"(is `skylane ground` running and reachable?)",
    )
    click.echo(f"{link_id}: version {reply.get('version')} published")


@ground.command("route")
@click.argument("vehicle")
@click.argument("links", metavar="L1,L2,...")
@click.option("--net", "net", required=True, help="Network name (the <net> of the keys).")
@_operator_options
def route(
    vehicle: str,
    links: str,
    net: str,
    zenoh_connect: tuple[str, ...],
    zenoh_config: str | None,
    timeout_s: float,
) -> None:
    """Assign VEHICLE the route L1,L2,... on the running ground, which publishes it on
    skylane/<net>/route/VEHICLE. Each link must be in the `next` of the one before."""
    ids = [x.strip() for x in links.split(",") if x.strip()]
    _ask_ground(
        zenoh_connect,
        zenoh_config,
        lambda s: send_route(s, net, vehicle, ids, timeout_s),
        f"route {vehicle}",
        f"no ground station of {net!r} answered within {timeout_s:g} s",
    )
    click.echo(f"{vehicle}: route {','.join(ids)} published")


ground.add_command(zenoh_security)  # skylane/commands/ground_security.py
