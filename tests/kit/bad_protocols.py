"""The committed refusals of tests/data/bad-protocols/ and their generator, shared by the
verifier's tests (tests/protocols) and the in-flight ones (tests/onboard).

``CASES`` maps each file to the field and reason its refusal carries (``expected.json``);
``DEFAULTS`` holds the receiver's clock, flown version and trust directory to check it with.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tests.data import make_bad_protocols as generator

DATA = Path(__file__).resolve().parents[1] / "data"
BAD = DATA / "bad-protocols"
EXPECTED: dict[str, Any] = json.loads((BAD / "expected.json").read_text())
DEFAULTS: dict[str, Any] = EXPECTED["_defaults"]
CASES: dict[str, dict[str, Any]] = {k: v for k, v in EXPECTED.items() if not k.startswith("_")}

__all__ = ["BAD", "CASES", "DATA", "DEFAULTS", "EXPECTED", "generator", "good_envelope"]


def good_envelope() -> bytes:
    """The signed base document every bad case is derived from (the verifier accepts it)."""
    return json.dumps(generator.signed()).encode()
