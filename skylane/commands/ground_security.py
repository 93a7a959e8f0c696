"""``skylane ground zenoh-security``: a CA, certificates and Zenoh configs for mutual TLS with
an access-control list (docs/zenoh-security.md); a subcommand of ``skylane ground``."""

from __future__ import annotations

from pathlib import Path

import click

from skylane.commands.options import CommandError, path_option, shown


def _endpoint_host(endpoint: str) -> str:
    """``tls/HOST:PORT`` -> HOST (``[::1]`` -> ``::1``)."""
    address = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return host.strip("[]")


@click.command("zenoh-security")
@path_option(
    "--out",
    "out_dir",
    required=True,
    file_okay=False,
    metavar="DIR",
    help="Where to write the CA, the certificates and the configs.",
)
@click.option("--net", "net", required=True, help="Network name (the <net> of the keys).")
@click.option(
    "--listen",
    "listen",
    multiple=True,
    default=("tls/0.0.0.0:7447",),
    show_default=True,
    metavar="ENDPOINT",
    help="Where the ground listens (tls/...).",
)
@click.option(
    "--connect",
    "connect",
    multiple=True,
    required=True,
    metavar="ENDPOINT",
    help="Where vehicles reach the ground, e.g. tls/10.0.0.1:7447; its host goes "
    "into the ground certificate's names.",
)
@click.option(
    "--host",
    "hosts",
    multiple=True,
    metavar="NAME|IP",
    help="More DNS names or addresses for the ground certificate (repeatable).",
)
@click.option(
    "--vehicle",
    "vehicles",
    multiple=True,
    metavar="NAME",
    help="A vehicle to make a certificate and config for (repeatable).",
)
@click.option(
    "--operator",
    "operators",
    multiple=True,
    metavar="NAME",
    help="An operator (skylane ground swap/route) the ACL trusts like the ground (repeatable).",
)
@shown("--days", default=365.0, type=click.FloatRange(min=0.01), help="Certificate validity, days.")
def zenoh_security(
    out_dir: Path,
    net: str,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    hosts: tuple[str, ...],
    vehicles: tuple[str, ...],
    operators: tuple[str, ...],
    days: float,
) -> None:
    """Write a CA, certificates and Zenoh configs for mutual TLS with an access-control list
    under which only the ground (and --operator names) may publish protocols and routes.

    Run `skylane ground --zenoh-config DIR/ground.json5 ...` and `skylane onboard
    --zenoh-config DIR/<vehicle>.json5 ...`; docs/zenoh-security.md explains what the ACL
    allows and its limits. Keep DIR/ca.key offline.
    """
    from skylane.zenoh_security import write_security_set

    for ep in (*listen, *connect):
        if not ep.startswith("tls/"):
            raise CommandError(f"{ep}: the secure configs use tls/HOST:PORT endpoints")
    if (out_dir / "ca.pem").exists():
        raise CommandError(
            f"{out_dir / 'ca.pem'} exists: choose an empty --out (a new CA would "
            "invalidate every certificate signed by the old one)"
        )
    names = list(dict.fromkeys([*(_endpoint_host(e) for e in connect), *hosts]))
    try:
        made = write_security_set(out_dir, net, listen, connect, vehicles, names, operators, days)
    except (ValueError, OSError) as exc:
        raise CommandError(str(exc)) from None
    click.echo(f"CA: {made.ca} (its key {made.ca_key}: keep it offline)")
    click.echo(f"ground: {made.ground_config} (certificate for {', '.join(names)})")
    for name, (_files, path) in made.vehicles.items():
        click.echo(f"{name}: {path}")
