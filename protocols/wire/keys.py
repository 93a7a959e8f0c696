"""Ed25519 key files and the trust store (a directory of ``<key_id>.pub`` files).

Private keys are PKCS#8 PEM files written with mode 0600 (``<key_id>.key``); public keys are
SubjectPublicKeyInfo PEM (``<key_id>.pub``), the formats ``openssl pkey`` reads. Either may
also be one line of base64 holding the 32 raw key bytes.

A :class:`TrustStore` re-reads its directory whenever the directory's listing or a key file
changes, so a ``.pub`` removed from the store stops being trusted at the next verification,
without a restart; rotation is several keys in the store at once, chosen by ``key_id``.
"""

from __future__ import annotations

import base64
import binascii
import os
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
    load_pem_private_key,
    load_pem_public_key,
)

from protocols.errors import FileTooLarge, Problem, ProtocolRejected, read_bounded, unreadable
from protocols.wire.signing import key_id_of

__all__ = [
    "PRIVATE_SUFFIX",
    "PUBLIC_SUFFIX",
    "KeyFileError",
    "KeyPairPaths",
    "TrustStore",
    "generate_private_key",
    "load_private_key",
    "load_public_key",
    "parse_private_key",
    "parse_public_key",
    "private_key_from_seed",
    "private_key_pem",
    "public_key_pem",
    "write_key_pair",
]

PRIVATE_SUFFIX = ".key"
PUBLIC_SUFFIX = ".pub"
#: Key files are a few hundred bytes; refuse to read anything much larger.
MAX_KEY_FILE_BYTES = 16 * 1024


class KeyFileError(ProtocolRejected):
    """A key file or trust directory that cannot be used.

    A :class:`ProtocolRejected` (``source`` is the path) so every command line prints it as
    one line and exits 2.
    """

    def __init__(self, source: str, reason: str) -> None:
        super().__init__([Problem("", reason)], source)


def generate_private_key() -> Ed25519PrivateKey:
    """A new random Ed25519 private key (from the operating system's CSPRNG)."""
    return Ed25519PrivateKey.generate()


def private_key_from_seed(seed: bytes) -> Ed25519PrivateKey:
    """The Ed25519 private key of a 32-byte seed (reproducible test keys only)."""
    return Ed25519PrivateKey.from_private_bytes(seed)


def private_key_pem(key: Ed25519PrivateKey) -> bytes:
    """Unencrypted PKCS#8 PEM of ``key``."""
    return key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption())


def public_key_pem(key: Ed25519PublicKey) -> bytes:
    """SubjectPublicKeyInfo PEM of ``key``."""
    return key.public_bytes(Encoding.PEM, PublicFormat.SubjectPublicKeyInfo)


def _raw_b64(data: bytes) -> bytes | None:
    try:
        raw = base64.b64decode(data.strip(), validate=True)
    except (binascii.Error, ValueError):
        return None
    return raw if len(raw) == 32 else None


def _parse_key(data: bytes, source: str, private: bool) -> Ed25519PrivateKey | Ed25519PublicKey:
    """The one rule of both key forms: PEM, or base64 of the 32 raw bytes."""
    kind = "private" if private else "public"
    wanted = Ed25519PrivateKey if private else Ed25519PublicKey
    if data.lstrip().startswith(b"-----BEGIN"):
        try:
            key = load_pem_private_key(data, None) if private else load_pem_public_key(data)
        except (ValueError, TypeError) as exc:
            raise KeyFileError(source, f"not a usable {kind} key ({exc})") from None
        if not isinstance(key, wanted):
            raise KeyFileError(source, f"not an Ed25519 key (a {type(key).__name__})")
        return key
    raw = _raw_b64(data)
    if raw is None:
        raise KeyFileError(source, f"not an Ed25519 {kind} key (PEM or base64 of 32 bytes)")
    if private:
        return Ed25519PrivateKey.from_private_bytes(raw)
    return Ed25519PublicKey.from_public_bytes(raw)


def parse_private_key(data: bytes, source: str = "") -> Ed25519PrivateKey:
    """An Ed25519 private key from PEM (PKCS#8, unencrypted) or base64 of its 32 raw bytes.

    Raises
    ------
    KeyFileError
        If the bytes hold no unencrypted Ed25519 private key.
    """
    key = _parse_key(data, source, private=True)
    assert isinstance(key, Ed25519PrivateKey)
    return key


def parse_public_key(data: bytes, source: str = "") -> Ed25519PublicKey:
    """An Ed25519 public key from PEM (SubjectPublicKeyInfo) or base64 of its 32 raw bytes.

    Raises
    ------
    KeyFileError
        If the bytes hold no Ed25519 public key.
    """
    key = _parse_key(data, source, private=False)
    assert isinstance(key, Ed25519PublicKey)
    return key


def read_key_file(
    path: str | Path, limit_bytes: int = MAX_KEY_FILE_BYTES, what: str = "key file"
) -> bytes:
    """The bytes of a key file, refusing one over ``limit_bytes`` unread.

    Raises
    ------
    KeyFileError
        Missing, a directory, unreadable, or too large (``source`` is the path).
    """
    source = str(path)
    try:
        return read_bounded(path, limit_bytes, what)
    except FileTooLarge:
        raise KeyFileError(source, f"larger than {limit_bytes} bytes; not a {what}") from None
    except OSError as exc:
        raise KeyFileError(source, unreadable(exc, what)) from None


def load_private_key(path: str | Path) -> Ed25519PrivateKey:
    """Read a private key file (see :func:`parse_private_key`)."""
    return parse_private_key(read_key_file(path), str(path))


def load_public_key(path: str | Path) -> Ed25519PublicKey:
    """Read a public key file (see :func:`parse_public_key`)."""
    return parse_public_key(read_key_file(path), str(path))


@dataclass(frozen=True)
class KeyPairPaths:
    """What :func:`write_key_pair` wrote."""

    key_id: str
    private_path: Path
    public_path: Path


def _write_new(path: Path, data: bytes, mode: int) -> None:
    # O_EXCL: never overwrite; fchmod: the mode is exact whatever the umask.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        os.fchmod(fd, mode)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
    finally:
        os.close(fd)


def write_key_pair(
    directory: str | Path, private_key: Ed25519PrivateKey | None = None
) -> KeyPairPaths:
    """Write ``<key_id>.key`` (mode 0600) and ``<key_id>.pub`` (0644) into ``directory``.

    The directory is created (mode 0700) if missing. Refuses to overwrite either file.

    Raises
    ------
    KeyFileError
        If a file of that name exists or the directory cannot be written.
    """
    key = generate_private_key() if private_key is None else private_key
    key_id = key_id_of(key.public_key())
    folder = Path(directory)
    private_path = folder / f"{key_id}{PRIVATE_SUFFIX}"
    public_path = folder / f"{key_id}{PUBLIC_SUFFIX}"
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        for path in (private_path, public_path):
            if path.exists() or path.is_symlink():
                raise KeyFileError(str(path), "exists; refusing to overwrite a key file")
        _write_new(private_path, private_key_pem(key), 0o600)
        try:
            _write_new(public_path, public_key_pem(key.public_key()), 0o644)
        except OSError:
            private_path.unlink()
            raise
    except FileExistsError as exc:
        raise KeyFileError(str(exc.filename), "exists; refusing to overwrite") from None
    except NotADirectoryError:
        raise KeyFileError(str(folder), "is not a directory") from None
    except OSError as exc:
        raise KeyFileError(str(folder), f"cannot write: {exc.strerror}") from None
    return KeyPairPaths(key_id, private_path, public_path)


_Fingerprint = tuple[tuple[str, int, int, int, int], ...]


class TrustStore(Mapping[str, Ed25519PublicKey]):
    """The public keys in a directory of ``<key_id>.pub`` files, kept current.

    Every lookup first checks whether the directory changed (its ``.pub`` names and each
    file's inode, size, mtime and ctime) and re-reads it if so. A file whose name is not its
    key's id, or that holds no Ed25519 public key, is skipped and listed in :attr:`problems`;
    the other keys stay trusted. A directory that disappears trusts nothing.

    Parameters
    ----------
    directory : str or Path
        Must exist when the store is made.

    Raises
    ------
    KeyFileError
        If ``directory`` is not an existing directory.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise KeyFileError(str(directory), "trust store is not an existing directory")
        self._fingerprint: _Fingerprint | None = None
        self._keys: dict[str, Ed25519PublicKey] = {}
        self._problems: tuple[Problem, ...] = ()
        self.refresh()

    def _scan(self) -> _Fingerprint | None:
        entries = []
        try:
            with os.scandir(self.directory) as it:
                for entry in it:
                    if not entry.name.endswith(PUBLIC_SUFFIX):
                        continue
                    try:
                        st = entry.stat()
                    except OSError:
                        continue  # removed while listing, or a dangling symlink
                    if stat.S_ISREG(st.st_mode):
                        entries.append(
                            (entry.name, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
                        )
        except OSError:
            return None
        return tuple(sorted(entries))

    def refresh(self) -> bool:
        """Re-read the directory if it changed since the last reading; True if it did."""
        fingerprint = self._scan()
        if fingerprint == self._fingerprint and self._fingerprint is not None:
            return False
        keys: dict[str, Ed25519PublicKey] = {}
        problems: list[Problem] = []
        if fingerprint is None:
            problems.append(Problem(str(self.directory), "cannot list the trust store"))
        for name, *_ in fingerprint or ():
            path = self.directory / name
            try:
                key = load_public_key(path)
            except KeyFileError as exc:
                problems.append(Problem(str(path), "; ".join(p.reason for p in exc.problems)))
                continue
            key_id = key_id_of(key)
            stem = name[: -len(PUBLIC_SUFFIX)]
            if stem != key_id:
                problems.append(
                    Problem(str(path), f"skipped: the file name must be its key id {key_id!r}")
                )
                continue
            keys[key_id] = key
        self._keys, self._problems, self._fingerprint = keys, tuple(problems), fingerprint
        return True

    @property
    def problems(self) -> tuple[Problem, ...]:
        """Files skipped at the latest reading (``field`` is the path)."""
        self.refresh()
        return self._problems

    def snapshot(self) -> dict[str, Ed25519PublicKey]:
        """The trusted keys now, by key id (a copy)."""
        self.refresh()
        return dict(self._keys)

    def __getitem__(self, key_id: str) -> Ed25519PublicKey:
        self.refresh()
        return self._keys[key_id]

    def __iter__(self) -> Iterator[str]:
        return iter(self.snapshot())

    def __len__(self) -> int:
        self.refresh()
        return len(self._keys)

    def __contains__(self, key_id: object) -> bool:
        self.refresh()
        return key_id in self._keys
