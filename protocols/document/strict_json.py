"""Strict decoding of untrusted JSON bytes: the one way a file or a received message
becomes a value. Pure.

Size limit first, strict UTF-8, no duplicate member names (``json.loads`` would keep the
last one silently, so two readers could see two documents), bounded nesting. Every refusal
is one :class:`~protocols.errors.ProtocolRejected` problem on the document as a whole.
"""

from __future__ import annotations

import json
from typing import Any

from protocols.document.schema import MAX_LINK_DOCUMENT_BYTES
from protocols.errors import Problem, ProtocolRejected

__all__ = ["MAX_DEPTH", "MAX_DOCUMENT_BYTES", "DuplicateKey", "decode_json"]

#: A link document nests four deep; anything much deeper is not a protocol.
MAX_DEPTH = 32
#: A signed link document: the link (64 KiB at most) and about 300 bytes of envelope.
MAX_DOCUMENT_BYTES = MAX_LINK_DOCUMENT_BYTES + 1024


class DuplicateKey(ValueError):
    """A JSON object names the same key twice (``json.loads`` would keep the last silently)."""


def no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKey(key)
        out[key] = value
    return out


def _bad_json(reason: str, source: str) -> ProtocolRejected:
    return ProtocolRejected([Problem("", f"bad JSON: {reason}")], source)


def decode_json(data: bytes, source: str = "", limit_bytes: int = MAX_DOCUMENT_BYTES) -> Any:
    """Decode untrusted bytes: size limit first, strict UTF-8, no duplicate keys.

    Also refuses values nested deeper than ``MAX_DEPTH``, so that what it returns is safe to
    hand to recursive code.

    Raises
    ------
    ProtocolRejected
        With one problem on the document as a whole (``field == ""``).
    """
    if len(data) > limit_bytes:
        raise ProtocolRejected(
            [Problem("", f"document is {len(data)} bytes; the limit is {limit_bytes} bytes")],
            source,
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolRejected(
            [Problem("", f"not UTF-8 text (byte {exc.start} is {data[exc.start]:#04x})")], source
        ) from None
    try:
        value = json.loads(text, object_pairs_hook=no_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise _bad_json(f"{exc.msg} at line {exc.lineno} column {exc.colno}", source) from None
    except DuplicateKey as exc:
        raise _bad_json(f"key {exc.args[0]!r} appears twice in one object", source) from None
    except RecursionError:
        raise _bad_json(f"nested too deeply (more than {MAX_DEPTH} levels)", source) from None
    except ValueError as exc:  # e.g. an integer literal longer than Python's digit limit
        raise _bad_json(f"number out of range ({str(exc).split(':')[0]})", source) from None
    if _depth(value) > MAX_DEPTH:
        # Deep values make later recursive code (json.dumps, pydantic) hit the stack limit.
        raise _bad_json(f"nested too deeply (more than {MAX_DEPTH} levels)", source)
    return value


def _depth(value: Any) -> int:
    """Nesting depth of a decoded JSON value (iterative: the value may be ~1000 deep)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, level = stack.pop()
        deepest = max(deepest, level)
        if isinstance(item, dict):
            stack.extend((v, level + 1) for v in item.values())
        elif isinstance(item, list):
            stack.extend((v, level + 1) for v in item)
    return deepest
