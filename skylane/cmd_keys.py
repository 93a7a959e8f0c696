"""``skylane keys``: Ed25519 keys that sign protocol documents.

``keys new --out DIR`` writes ``<key_id>.key`` (the private key, mode 0600: it stays with the
ground station) and ``<key_id>.pub`` (copy it into every vehicle's trust directory), and
prints the key id. ``keys id FILE`` prints the key id of a key file.
"""

from __future__ import annotations

from pathlib import Path

import click

from protocols.keys import KeyFileError, load_private_key, load_public_key, write_key_pair
from protocols.signing import key_id_of


@click.group()
def keys() -> None:
    """Ed25519 signing keys for protocol documents."""


@keys.command("new")
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path, file_okay=False),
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
