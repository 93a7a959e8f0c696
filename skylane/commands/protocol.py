"""``skylane protocol``: sign a link document and verify a signed one (docs/signing.md).

``protocol sign FILE --key KEYFILE --out SIGNED`` validates FILE as the foundation does
(``link check``'s rules; exit 2 with one line per problem) and writes the signed envelope.
``protocol verify SIGNED --trust DIR`` checks it as a vehicle would: exit 0 and a one-line
summary when it would be flown, exit 2 and the reason otherwise.
"""

from __future__ import annotations

import os
import time
from datetime import UTC, datetime
from pathlib import Path

import click

from protocols.document.loader import load_link
from protocols.errors import read_document
from protocols.wire.keys import TrustStore, load_private_key
from protocols.wire.signing import (
    DEFAULT_SKEW_S,
    MAX_ENVELOPE_BYTES,
    canonical_json,
    decode_json,
    key_id_of,
    sign_document,
    verify_envelope,
)
from skylane.commands.options import CommandError, path_option, shown


@click.group()
def protocol() -> None:
    """Sign and verify protocol documents."""


def _utc(t_s: float) -> str:
    try:
        return datetime.fromtimestamp(t_s, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    except (OverflowError, OSError, ValueError):
        return f"{t_s:g}"


@protocol.command("sign")
@click.argument("file", type=click.Path(path_type=Path, dir_okay=False))
@path_option("--key", "key_file", required=True, dir_okay=False,
             help="Private key file (from `skylane keys new`).")  # fmt: skip
@path_option("--out", "out_file", required=True, dir_okay=False,
             help="Where to write the signed envelope (replaced if it exists).")  # fmt: skip
def sign(file: Path, key_file: Path, out_file: Path) -> None:
    """Validate a skylane.link/1 FILE and write it signed to --out."""
    if out_file.resolve() == file.resolve():
        raise CommandError(f"--out {out_file} is the input file; write the signed copy elsewhere")
    link = load_link(file)
    private_key = load_private_key(key_file)
    data = canonical_json(sign_document(link.document, private_key, str(file))) + b"\n"
    tmp = out_file.with_name(f".{out_file.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(out_file)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CommandError(f"cannot write {out_file}: {exc.strerror}") from None
    key_id = key_id_of(private_key.public_key())
    click.echo(
        f"signed {link.network}/{link.link_id} v{link.version} with key {key_id} -> {out_file}"
    )


@protocol.command("verify")
@click.argument("signed", type=click.Path(path_type=Path, dir_okay=False))
@path_option("--trust", "trust_dir", required=True, file_okay=False,
             help="Trust store: a directory of <key_id>.pub files.")  # fmt: skip
@click.option(
    "--flown-version",
    type=click.IntRange(min=0),
    default=None,
    help="Version of this link being flown; older or equal versions are refused (replay).",
)
@click.option(
    "--now",
    "now_unix_s",
    type=float,
    default=None,
    help="Check validity at this Unix time, s (default: this machine's clock).",
)
@shown("--skew-s", type=click.FloatRange(min=0.0), default=DEFAULT_SKEW_S,
       help="How far valid_from may lie ahead of now, s.")  # fmt: skip
def verify(
    signed: Path,
    trust_dir: Path,
    flown_version: int | None,
    now_unix_s: float | None,
    skew_s: float,
) -> None:
    """Verify SIGNED as a vehicle would: exit 0 if it would be flown, 2 with the reason if not."""
    store = TrustStore(trust_dir)
    for problem in store.problems:
        click.echo(f"skylane: warning: trust store: {problem}", err=True)
    now = time.time() if now_unix_s is None else now_unix_s
    data = read_document(signed, MAX_ENVELOPE_BYTES)
    link = verify_envelope(
        data,
        store,
        now_unix_s=now,
        flown_version=flown_version,
        skew_s=skew_s,
        source=str(signed),
    )
    key_id = decode_json(data)["key_id"]  # authentic: verify_envelope just checked it
    click.echo(
        f"valid: {link.network}/{link.link_id} v{link.version}, key {key_id}, "
        f"valid {_utc(link.valid_from_unix_s)} .. {_utc(link.valid_until_unix_s)} "
        f"(expires in {link.valid_until_unix_s - now:.0f} s)"
    )
