"""The chaos tests (marker ``chaos``) kill and restart processes during a demo run of
several wall minutes: they run with ``make chaos`` (``pytest -m chaos tests/chaos``) and are
skipped in the default suite, which must stay within its time budget."""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if "chaos" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="a chaos test: run it with `make chaos`")
    for item in items:
        if item.get_closest_marker("chaos") is not None:
            item.add_marker(skip)
