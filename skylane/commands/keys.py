"""``skylane keys``: Ed25519 keys that sign protocol documents.

``keys new --out DIR`` writes ``<key_id>.key`` (the private key, mode 0600: it stays with the
ground station) and ``<key_id>.pub`` (copy it into every vehicle's trust directory), and
prints the key id. ``keys id FILE`` prints the key id of a key file.

``keys mavlink-new --out FILE`` writes a MAVLink 2 signing key (a shared 32-byte secret as
64 hex digits, mode 0600) for ``skylane sitl --mavlink-key`` and ``skylane onboard
--mavlink-key``; ``--passphrase-stdin`` derives it as SHA-256 of a passphrase read from
standard input, the key MAVProxy's ``signing setup PASSPHRASE`` gives (docs/signing.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from protocols.wire.keys import KeyFileError, load_private_key, load_public_key, write_key_pair
from protocols.wire.mavlink_signing import key_fingerprint, key_from_passphrase, write_mavlink_key
from protocols.wire.signing import key_id_of
from skylane.commands.options import path_option


@click.group()
def keys() -> None:
    """Ed25519 signing keys for protocol documents."""


@keys.command("new")
@path_option(
    "--out",
    "out_dir",
    required=True,
    file_okay=False,
    help="Directory for <key_id>.key (mode 0600) and <key_id>.pub; created if missing.",
)
def new(out_dir: Path) -> None:
    """Make a key pair; print its key id. Never overwrites a file."""
    paths = write_key_pair(out_dir)
    click.echo(paths.key_id)
    click.echo(f"private key {paths.private_path} (mode 0600, keep it secret)", err=True)
    click.echo(f"public key  {paths.public_path} (copy into each trust directory)", err=True)


@keys.command("id")
@click.argument("file", type=click.Path(path_type=Path, dir_okay=False))
def key_id(file: Path) -> None:
    """Print the key id of a public (.pub) or private (.key) key file."""
    try:
        public = load_public_key(file)
    except KeyFileError:
        public = load_private_key(file).public_key()
    click.echo(key_id_of(public))


@keys.command("mavlink-new")
@path_option(
    "--out",
    "out_file",
    required=True,
    dir_okay=False,
    help="The key file to create (64 hex digits, mode 0600); never overwritten.",
)
@click.option(
    "--passphrase-stdin",
    is_flag=True,
    help="Derive the key as SHA-256 of the first line of standard input (MAVProxy's "
    "'signing setup PASSPHRASE' key) instead of 32 random bytes.",
)
def mavlink_new(out_file: Path, passphrase_stdin: bool) -> None:
    """Make a MAVLink 2 signing key file; print its fingerprint (not the key)."""
    key = None
    if passphrase_stdin:
        passphrase = sys.stdin.readline().rstrip("\r\n")
        if not passphrase:
            raise KeyFileError("<stdin>", "empty passphrase")
        key = key_from_passphrase(passphrase)
    key = write_mavlink_key(out_file, key)
    click.echo(key_fingerprint(key))
    click.echo(
        f"MAVLink signing key {out_file} (mode 0600; the same file goes to the autopilot "
        "side and the executor)",
        err=True,
    )
