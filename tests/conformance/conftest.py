"""The differential conformance suite: fixtures shared with tests/real, and its selection.

Tests marked ``conformance`` run the full client scenarios against the real firmware and
the emulation (several minutes); they are skipped unless selected, by ``-m conformance``
(``make conformance``) or ``SKYLANE_CONFORMANCE=1``. The rest of this folder (the
transcript comparison's unit tests and the MAVSDK sequence of issue 21) is in the default
suite. The firmware fixtures are tests/real's (imported, not copied).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.real import px4_kit
from tests.real.conftest import ardupilot_firmware, firmware  # noqa: F401


@pytest.fixture(scope="session")
def px4_firmware(firmware: Path) -> Path:  # noqa: F811
    """tests/real's fixture of that name imports px4_kit from its own folder; the same here."""
    why = px4_kit.available(firmware)
    if why:
        pytest.skip(why)
    return firmware


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    selected = "conformance" in (config.getoption("-m") or "") or (
        os.environ.get("SKYLANE_CONFORMANCE") == "1"
    )
    if selected:
        return
    skip = pytest.mark.skip(reason="the conformance suite runs with `make conformance`")
    for item in items:
        if item.get_closest_marker("conformance") is not None:
            item.add_marker(skip)
