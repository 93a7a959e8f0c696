"""The JSON shape of a protocol document (design.md section 3) and its structural checks.

Pydantic (strict, ``extra="forbid"``, finite numbers only) checks types, required and unknown
fields and plain ranges; :func:`structural_problems` turns every pydantic error, and every
shape error pydantic cannot express (rows of three, ``len(A) == len(b)``, zero normals), into
a :class:`~protocols.errors.Problem` with a dotted field path. Semantic checks that need the
geometry live in :mod:`protocols.document.loader`; they run only once the structure is sound.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from protocols.document.link import Link
from protocols.errors import Problem

LINK_SCHEMA = "skylane.link/1"
NETWORK_SCHEMA = "skylane.network/1"
#: A link document is broadcast to every vehicle; keep it small (design.md section 3).
MAX_LINK_DOCUMENT_BYTES = 64 * 1024
#: A network file holds many links; it is never broadcast whole.
MAX_NETWORK_DOCUMENT_BYTES = 4 * 1024 * 1024

# Names end up in Zenoh key expressions (design.md section 4): no '/', '*', '$', '?', '#'.
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
Name = Annotated[str, Field(pattern=NAME_PATTERN)]

_STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


class OriginModel(BaseModel):
    """Geodetic origin of the link frame (WGS-84)."""

    model_config = _STRICT
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)]
    # From the Dead Sea shore to well above any sUAS ceiling.
    alt_m: Annotated[float, Field(ge=-1000.0, le=100_000.0)]


class YawAxesModel(BaseModel):
    """Link x-axis at ``yaw_deg`` clockwise from true north."""

    model_config = _STRICT
    yaw_deg: Annotated[float, Field(ge=-360.0, le=360.0)]


# Bounds that keep the LPs well conditioned: 10 000 km of offset, normals of any sane scale.
Coefficient = Annotated[float, Field(ge=-1e6, le=1e6)]
Offset = Annotated[float, Field(ge=-1e7, le=1e7)]
# Magnitudes far outside anything a small aircraft flies; they also keep the arithmetic finite.
Speed = Annotated[float, Field(ge=-1000.0, le=1000.0)]
Distance = Annotated[float, Field(le=1e7)]
Gain = Annotated[float, Field(le=1e6)]
#: A face normal shorter than this is treated as the zero vector.
MIN_NORMAL = 1e-9


class FacesModel(BaseModel):
    """Half-spaces ``A q <= b_m``; the row shapes are checked in :func:`shape_problems`."""

    model_config = _STRICT
    A: list[list[Coefficient]]
    b_m: list[Offset]


class LinkDocument(BaseModel):
    """One link's unsigned protocol document (design.md section 3)."""

    model_config = _STRICT
    schema_: Literal["skylane.link/1"] = Field(alias="schema")
    network: Name
    link: Name
    version: Annotated[int, Field(ge=0)]
    valid_from_unix_s: Annotated[float, Field(ge=0.0)]
    valid_until_unix_s: Annotated[float, Field(ge=0.0)]
    origin: OriginModel
    axes: Literal["ENU"] | YawAxesModel
    walls: FacesModel
    entrance: FacesModel
    exit: FacesModel
    v_hat_mps: list[Speed]
    v_max_mps: Speed
    v_min_mps: Annotated[Speed, Field(ge=0.0)]
    d_min_m: Distance
    d_hat_m: Distance
    d_b_min_m: Annotated[Distance, Field(ge=0.0)]
    d_hat_b_m: Distance
    K_per_s: Gain
    eps: Gain
    entry_period_s: Annotated[float, Field(le=1e9)]
    entries_per_period: int
    next: list[Name] = Field(default_factory=list)

    @field_validator("axes", mode="before")
    @classmethod
    def _axes_shape(cls, value: Any) -> Any:
        # One clear message instead of one error per member of the union.
        if value == "ENU" or isinstance(value, Mapping):
            return value
        raise ValueError('must be "ENU" or {"yaw_deg": <number>}')

    @property
    def yaw_deg(self) -> float:
        """Yaw of the link x-axis clockwise from north; ``"ENU"`` (x east) is 90."""
        if isinstance(self.axes, YawAxesModel):
            return float(self.axes.yaw_deg % 360.0)
        return 90.0


class NetworkDocument(BaseModel):
    """A network file: a name and the documents of its links."""

    model_config = _STRICT
    schema_: Literal["skylane.network/1"] = Field(alias="schema")
    network: Name
    links: Annotated[list[LinkDocument], Field(min_length=1)]


def field_path(loc: Sequence[int | str], prefix: str = "") -> str:
    """Dotted path from a pydantic location: ``("walls", "A", 1)`` -> ``walls.A[1]``."""
    path = prefix
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        else:
            path = f"{path}.{part}" if path else str(part)
    return path


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"a string ({shown!r})"
    if value is None:
        return "null"
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, list | tuple):
        return "a list"
    return repr(value)


#: pydantic errors whose reason is always the same
_FIXED_REASONS = {
    "missing": "missing (required)",
    "extra_forbidden": "unknown field (not in the schema)",
    "too_short": "must not be empty",
}
#: pydantic type errors -> what the value must be instead
_MUST_BE = {
    "float_type": "a number",
    "finite_number": "a finite number",
    "int_type": "an integer",
    "string_type": "a string",
    "list_type": "a list",
    "model_type": "an object",
    "dict_type": "an object",
    "model_attributes_type": "an object",
}


def _reason(error: Mapping[str, Any]) -> str:
    """Plain-English reason for one pydantic error."""
    kind = error["type"]
    value = error.get("input")
    ctx = error.get("ctx") or {}
    if kind in _FIXED_REASONS:
        return _FIXED_REASONS[kind]
    if kind in _MUST_BE:
        return f"must be {_MUST_BE[kind]}, got {_describe(value)}"
    if kind == "string_pattern_mismatch":
        return (
            f"{value!r} is not a valid name (1-64 characters: letters, digits, '.', '_', '-', "
            "starting with a letter or digit)"
        )
    if kind == "literal_error":
        shown = repr(value) if isinstance(value, str) else _describe(value)
        return f"expected {str(ctx.get('expected', '?')).strip(chr(39))}, got {shown}"
    if kind == "greater_than_equal":
        return f"must be >= {ctx['ge']:g}, got {value:g}"
    if kind == "less_than_equal":
        return f"must be <= {ctx['le']:g}, got {value:g}"
    if kind == "value_error":
        return str(ctx.get("error", error["msg"]))
    return str(error["msg"])


def pydantic_problems(exc: ValidationError, prefix: str = "") -> list[Problem]:
    """Every pydantic error as a :class:`Problem` (dotted path, English reason)."""
    problems = []
    for error in exc.errors():
        loc = tuple(error["loc"])
        # Errors inside the ``axes`` union carry the member type name in their location.
        if loc[:1] == ("axes",) and len(loc) > 1 and loc[1] in {"literal['ENU']", "YawAxesModel"}:
            if loc[1] == "literal['ENU']":
                continue
            loc = ("axes", *loc[2:])
        problems.append(Problem(field_path(loc, prefix), _reason(error)))
    return problems


def _faces_problems(name: str, faces: Any, prefix: str) -> list[Problem]:
    """Shape problems of one raw ``{"A": ..., "b_m": ...}`` (parts of the wrong type are left
    to pydantic, which names them)."""
    path = field_path((name,), prefix)
    if not isinstance(faces, Mapping):
        return []
    A, b = faces.get("A"), faces.get("b_m")
    problems = []
    if isinstance(A, list) and not A:
        problems.append(Problem(f"{path}.A", "must have at least one row [ax, ay, az]"))
    if isinstance(A, list):
        for i, row in enumerate(A):
            if not isinstance(row, list):
                continue
            if len(row) != 3:
                problems.append(
                    Problem(f"{path}.A[{i}]", f"must have 3 entries (x, y, z), got {len(row)}")
                )
            elif all(_is_number(x) for x in row) and math.hypot(*row) < MIN_NORMAL:
                problems.append(
                    Problem(
                        f"{path}.A[{i}]",
                        "is (nearly) the zero vector; a face needs a non-zero normal",
                    )
                )
    if isinstance(A, list) and isinstance(b, list) and len(b) != len(A):
        problems.append(
            Problem(
                f"{path}.b_m",
                f"has {len(b)} entries but {path}.A has {len(A)} rows (one offset per row)",
            )
        )
    return problems


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def shape_problems(raw: Mapping[str, Any], prefix: str = "") -> list[Problem]:
    """Shape errors pydantic cannot express: face rows of three, one offset per row, no zero
    rows, three components of ``v_hat``. Works on the raw document, so they are reported
    together with the type errors."""
    problems = []
    for name in ("walls", "entrance", "exit"):
        problems += _faces_problems(name, raw.get(name), prefix)
    v_hat = raw.get("v_hat_mps")
    if isinstance(v_hat, list) and len(v_hat) != 3:
        problems.append(
            Problem(
                field_path(("v_hat_mps",), prefix),
                f"must have 3 entries (x, y, z), got {len(v_hat)}",
            )
        )
    return problems


def validate_link_document(
    raw: Mapping[str, Any], prefix: str = ""
) -> tuple[LinkDocument | None, list[Problem]]:
    """Structural validation of one link document.

    Returns
    -------
    (LinkDocument or None, list of Problem)
        The typed document when there is no structural problem, else ``None`` and every problem.
    """
    problems = shape_problems(raw, prefix)
    try:
        doc = LinkDocument.model_validate(raw)
    except ValidationError as exc:
        return None, _merge(pydantic_problems(exc, prefix), problems)
    return (None if problems else doc), problems


def validate_network_document(
    raw: Mapping[str, Any],
) -> tuple[NetworkDocument | None, list[Problem]]:
    """Structural validation of a network document (all links, all problems)."""
    problems = []
    links = raw.get("links")
    if isinstance(links, list):
        for i, link in enumerate(links):
            if isinstance(link, Mapping):
                problems += shape_problems(link, f"links[{i}]")
    try:
        doc = NetworkDocument.model_validate(raw)
    except ValidationError as exc:
        return None, _merge(pydantic_problems(exc), problems)
    return (None if problems else doc), problems


def _merge(first: list[Problem], second: list[Problem]) -> list[Problem]:
    return first + [p for p in second if p not in first]


def _positive(problems: list[Problem], name: str, value: float, what: str) -> None:
    if not value > 0.0:
        problems.append(Problem(name, f"must be > 0 ({what}), got {value:g}"))


def _not_below(name: str, value: float, limit_name: str, limit: float) -> Problem:
    """``name`` is not below ``limit_name``; the message names both without their unit
    suffix and gives the unit (``v_min 30 >= v_max 25 m/s``)."""
    short, unit = name.rsplit("_", 1)
    limit_short = limit_name.rsplit("_", 1)[0]
    units = {"mps": "m/s", "m": "m"}[unit]
    return Problem(
        name, f"must be below {limit_name} ({short} {value:g} >= {limit_short} {limit:g} {units})"
    )


def scalar_problems(link: Link) -> list[Problem]:
    """Semantic problems among a link's numbers (speeds, distances, gains, schedule, validity).

    Run on a structurally valid link; the geometric checks are
    :func:`protocols.document.geometry.geometry_problems`.
    """
    problems: list[Problem] = []
    speed = link.speed_hat_mps
    if link.v_min_mps >= link.v_max_mps:
        problems.append(_not_below("v_min_mps", link.v_min_mps, "v_max_mps", link.v_max_mps))
    elif not link.v_min_mps < speed < link.v_max_mps:
        problems.append(
            Problem(
                "v_hat_mps",
                f"speed |v_hat| = {speed:.6g} m/s is outside (v_min, v_max) = "
                f"({link.v_min_mps:g}, {link.v_max_mps:g}) m/s",
            )
        )
    _positive(problems, "d_min_m", link.d_min_m, "the minimum separation")
    _positive(problems, "d_hat_m", link.d_hat_m, "the interaction range")
    if link.d_min_m > 0.0 and link.d_hat_m > 0.0 and link.d_min_m >= link.d_hat_m:
        problems.append(_not_below("d_min_m", link.d_min_m, "d_hat_m", link.d_hat_m))
    _positive(problems, "d_hat_b_m", link.d_hat_b_m, "the wall interaction range")
    if link.d_hat_b_m > 0.0 and link.d_b_min_m >= link.d_hat_b_m:
        problems.append(_not_below("d_b_min_m", link.d_b_min_m, "d_hat_b_m", link.d_hat_b_m))
    _positive(problems, "eps", link.eps, "the sigma-norm parameter")
    _positive(problems, "K_per_s", link.K_per_s, "the velocity gain")
    _positive(problems, "entry_period_s", link.entry_period_s, "the entry period T")
    if link.entries_per_period < 1:
        problems.append(
            Problem("entries_per_period", f"must be at least 1 (M), got {link.entries_per_period}")
        )
    if link.valid_until_unix_s <= link.valid_from_unix_s:
        problems.append(
            Problem(
                "valid_until_unix_s",
                f"must be after valid_from_unix_s ({link.valid_until_unix_s:g} <= "
                f"{link.valid_from_unix_s:g})",
            )
        )
    return problems
