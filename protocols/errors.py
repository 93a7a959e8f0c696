"""Typed errors a user can cause. Each carries every problem found, not just the first.

Every error a user can cause and fix (a bad document, file, endpoint, option or config)
derives from :class:`UserError`; the command line turns each one into one line on stderr
and exit status 2 (a traceback only with ``--debug``). Code that must tell them apart
catches the subclass.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


class UserError(Exception):
    """An error the user caused and can fix: printed as one line (or :meth:`lines`), exit 2."""

    def lines(self) -> list[str]:
        """The lines the command line prints for this error (one by default)."""
        return [str(self)]


@dataclass(frozen=True)
class Problem:
    """One reason a document is refused.

    Attributes
    ----------
    field : str
        Dotted path of the offending field (``walls.b_m``, ``links[2].v_hat_mps``), or ``""``
        for the document as a whole.
    reason : str
        Human-readable reason, phrased so that ``f"{field}: {reason}"`` reads as a sentence.
    """

    field: str
    reason: str

    def __str__(self) -> str:
        return f"{self.field}: {self.reason}" if self.field else self.reason


class ProtocolRejected(UserError, ValueError):
    """A protocol or network document failed validation; ``problems`` lists every reason."""

    def __init__(self, problems: list[Problem] | tuple[Problem, ...], source: str = "") -> None:
        self.problems: tuple[Problem, ...] = tuple(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__("; ".join(prefix + str(p) for p in self.problems) or "rejected")

    def lines(self) -> list[str]:
        """One ``SOURCE: field: reason`` line per problem, for the command line."""
        prefix = f"{self.source}: " if self.source else ""
        return [prefix + str(p) for p in self.problems]


class LinkInfeasible(UserError, ValueError):
    """A link or junction whose safety conditions cannot be met (e.g. T <= lambda)."""


class FileTooLarge(UserError, ValueError):
    """A file larger than the limit for what it should hold (never read whole).

    Attributes
    ----------
    size_bytes, limit_bytes : int
        The file's size and the limit it broke, bytes.
    """

    def __init__(self, path: str | Path, size_bytes: int, limit_bytes: int, what: str) -> None:
        self.size_bytes = size_bytes
        self.limit_bytes = limit_bytes
        super().__init__(f"{path}: {what} larger than {limit_bytes} bytes")


def read_bounded(path: str | Path, limit_bytes: int, what: str = "file") -> bytes:
    """The bytes of ``path``, refusing a file over ``limit_bytes`` without reading it whole.

    Raises
    ------
    FileTooLarge
        The file holds more than ``limit_bytes``.
    OSError
        It cannot be opened or read (its message names the path); :func:`unreadable` words
        it for a :class:`Problem`.
    """
    with open(path, "rb") as f:
        data = f.read(limit_bytes + 1)
        if len(data) > limit_bytes:
            raise FileTooLarge(
                path, max(len(data), os.fstat(f.fileno()).st_size), limit_bytes, what
            )
    return data


def unreadable(exc: OSError, what: str = "file") -> str:
    """Why a file that :func:`read_bounded` could not read is refused, as a problem's reason."""
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return f"is a directory, not a {what}"
    if isinstance(exc, PermissionError):
        return "permission denied"
    return f"cannot read: {exc.strerror}"


def read_document(path: str | Path, limit_bytes: int) -> bytes:
    """The bytes of a document file (a link, network, routes or signed file), bounded.

    Raises
    ------
    ProtocolRejected
        One problem on the file as a whole (``source`` is the path): missing, a directory,
        unreadable, or larger than ``limit_bytes``.
    """
    try:
        return read_bounded(path, limit_bytes, "document")
    except FileTooLarge as exc:
        reason = f"document is {exc.size_bytes} bytes; the limit is {limit_bytes} bytes"
        raise ProtocolRejected([Problem("", reason)], str(path)) from None
    except OSError as exc:
        raise ProtocolRejected([Problem("", unreadable(exc))], str(path)) from None
