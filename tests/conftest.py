"""Shared fixtures. The paper's link (Table 1, corrected walls) is built from examples/."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="session", autouse=True)
def _flight_logs_out_of_the_tree(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """``skylane onboard`` writes a flight log by default (./flightlogs/): in tests, and in
    the commands they start as child processes, into a temporary directory instead."""
    patch = pytest.MonkeyPatch()
    patch.setenv("SKYLANE_FLIGHT_LOG_DIR", str(tmp_path_factory.mktemp("flightlogs")))
    yield
    patch.undo()


@pytest.fixture(scope="session")
def paper_link_path() -> Path:
    return EXAMPLES / "paper-link.json"


@pytest.fixture(scope="session")
def paper_link(paper_link_path: Path):  # type: ignore[no-untyped-def]
    from protocols import load_link

    return load_link(paper_link_path)


@pytest.fixture(scope="session", autouse=True)
def _session_state_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The same for the session and module fixtures, which start before any test's own
    folder: the real copters' ground once resumed a journal left in ~/.local/state by an
    earlier run, and its routes engaged the copters out of step (CI of stop 23)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SKYLANE_STATE_DIR", str(tmp_path_factory.mktemp("session-state")))
        yield


@pytest.fixture(autouse=True)
def _own_state_dir(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every test's `skylane ground` (and its children) keeps its default journal (issue 18)
    in a folder of its own: none resumes another test's journal or waits for its lock."""
    monkeypatch.setenv("SKYLANE_STATE_DIR", str(tmp_path_factory.mktemp("state")))


# `make test` runs the suite but the real firmware on two xdist workers (`-n 2 --dist
# loadgroup`), then the real firmware alone. The tests that fly real firmware or whole demos
# through the transports are sensitive to a loaded host and some bind the firmware's fixed
# ports (PX4 instance 0 sends to udp 14540): whenever they run under xdist they share one
# group, so one worker runs them one after another while the other worker takes the rest.
SERIAL_DIRS = ("real", "conformance", "e2e")


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    tests_dir = Path(__file__).resolve().parent
    serial = pytest.mark.xdist_group("serial")
    for item in items:
        parts = Path(str(item.fspath)).resolve().relative_to(tests_dir).parts
        if parts[0] in SERIAL_DIRS or item.get_closest_marker("real_autopilot") is not None:
            item.add_marker(serial)
