"""Canonical JSON (RFC 8785, JSON Canonicalization Scheme). Pure.

The bytes a signature covers must be a function of the JSON value alone, whoever wrote it:
:func:`canonical_json` gives them. Its way back, for untrusted bytes, is
:func:`protocols.document.strict_json.decode_json`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from decimal import Decimal
from typing import Any

from protocols.document.strict_json import MAX_DEPTH

__all__ = ["CanonicalError", "canonical_json"]

#: Integers beyond this are not all exact IEEE doubles (I-JSON, RFC 7493).
MAX_SAFE_INTEGER = 2**53


# ---------------------------------------------------------------------------- canonical JSON


class CanonicalError(ValueError):
    """A value that has no canonical JSON form (NaN, a lone surrogate, a non-string key...)."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}" if path else reason)


def _number(x: float) -> str:
    """ECMAScript ``Number::toString`` of a finite double (RFC 8785 section 3.2.2.3)."""
    if x == 0.0:
        return "0"  # also -0
    sign = "-" if x < 0 else ""
    # repr is the shortest string that round-trips, which is the digit string ES wants.
    _, digit_tuple, exponent = Decimal(repr(abs(x))).as_tuple()
    assert isinstance(exponent, int)
    digits = "".join(map(str, digit_tuple))
    stripped = digits.rstrip("0")
    exponent += len(digits) - len(stripped)
    k = len(stripped)
    n = exponent + k  # x = 0.d1d2...dk * 10^n
    if k <= n <= 21:
        text = stripped + "0" * (n - k)
    elif 0 < n <= 21:
        text = stripped[:n] + "." + stripped[n:]
    elif -6 < n <= 0:
        text = "0." + "0" * (-n) + stripped
    else:
        e = n - 1
        mantissa = stripped if k == 1 else stripped[0] + "." + stripped[1:]
        text = f"{mantissa}e{'+' if e >= 0 else '-'}{abs(e)}"
    return sign + text


def _string(s: str, path: str) -> str:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        raise CanonicalError(
            path, "string holds a lone surrogate (not encodable as UTF-8)"
        ) from None
    # JSON.stringify escaping: \" \\ \b \f \n \r \t, other C0 controls as \u00xx, rest literal.
    return json.dumps(s, ensure_ascii=False)


def _describe_number(x: float) -> str:
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def _encode(value: Any, path: str, depth: int, out: list[str]) -> None:
    if depth > MAX_DEPTH:
        raise CanonicalError(path, f"nested deeper than {MAX_DEPTH} levels")
    if value is None:
        out.append("null")
    elif value is True:
        out.append("true")
    elif value is False:
        out.append("false")
    elif isinstance(value, int):
        if abs(value) <= MAX_SAFE_INTEGER:
            out.append(str(value))
        else:
            # Beyond 2^53 a number is a double (RFC 8785): accept the integer only when its
            # digits already are that double's canonical text, so that signer and receiver
            # read the same integer back.
            try:
                text = _number(float(value))
            except OverflowError:
                text = ""
            if text != str(value):
                raise CanonicalError(
                    path, "integer is not exactly representable as an IEEE double (|n| > 2^53)"
                )
            out.append(text)
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise CanonicalError(path, f"{_describe_number(value)} is not allowed (finite only)")
        out.append(_number(value))
    elif isinstance(value, str):
        out.append(_string(value, path))
    elif isinstance(value, list | tuple):
        out.append("[")
        for i, item in enumerate(value):
            if i:
                out.append(",")
            _encode(item, f"{path}[{i}]", depth + 1, out)
        out.append("]")
    elif isinstance(value, Mapping):
        for key in value:
            if not isinstance(key, str):
                raise CanonicalError(path, f"object key {key!r} is not a string")
            _string(key, f"{path}.{key!r}" if path else repr(key))
        out.append("{")
        # RFC 8785: members sorted by the UTF-16 code units of their names.
        for i, key in enumerate(sorted(value, key=lambda k: k.encode("utf-16-be"))):
            if i:
                out.append(",")
            out.append(_string(key, path))
            out.append(":")
            _encode(value[key], f"{path}.{key}" if path else key, depth + 1, out)
        out.append("}")
    else:
        raise CanonicalError(path, f"{type(value).__name__} is not a JSON value")


def canonical_json(value: Any) -> bytes:
    """The canonical JSON bytes of ``value`` (RFC 8785, JSON Canonicalization Scheme).

    Object members sorted by UTF-16 code units, no insignificant whitespace, numbers in
    ECMAScript form (``1.0`` -> ``1``, ``1e21`` -> ``1e+21``), UTF-8 output.

    Raises
    ------
    CanonicalError
        For NaN or infinities, integers that are not exact doubles, lone surrogates,
        non-string keys, non-JSON types, or nesting deeper than ``MAX_DEPTH``; ``path`` names
        the offending member in dotted form.
    """
    out: list[str] = []
    _encode(value, "", 0, out)
    return "".join(out).encode("utf-8")
