"""Shared fixtures. The paper's link (Table 1, corrected walls) is built from examples/."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="session")
def paper_link_path() -> Path:
    return EXAMPLES / "paper-link.json"


@pytest.fixture(scope="session")
def paper_link(paper_link_path: Path):  # type: ignore[no-untyped-def]
    from protocols import load_link

    return load_link(paper_link_path)
