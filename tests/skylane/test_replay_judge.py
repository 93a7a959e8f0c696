"""``skylane replay RUN_DIR --judge``: today's monitor over a run's recorded ground states.

The run folders are built from the recorded lossy demo traces (tests/data): the trace after
the executor's reference fix raises no malfunction, the one before it does (as the monitor's
own tests find, ground/monitor)."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import pytest

from skylane.cli import main

ROOT = Path(__file__).resolve().parents[2]
Cap = pytest.CaptureFixture[str]


def _run_dir(tmp_path: Path, name: str) -> Path:
    run = tmp_path / "out" / "run"
    run.mkdir(parents=True)
    with gzip.open(ROOT / "tests" / "data" / f"lossy-states-{name}.jsonl.gz", "rb") as f:
        (run / "ground-states.jsonl").write_bytes(f.read())
    shutil.copy(ROOT / "examples" / "paper-link.json", run / "link.json")
    return tmp_path / "out"


def test_a_compliant_recorded_run_raises_no_alert(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(_run_dir(tmp_path, "after-fix")), "--judge"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("skylane replay --judge: ") and out[-1].endswith("alerts: none")


def test_the_run_before_the_executor_fix_is_judged_a_malfunction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(_run_dir(tmp_path, "before-fix")), "--judge"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert any(" malfunction " in line for line in out[:-1])
    assert "malfunction" in out[-1]


def test_a_folder_without_states_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(tmp_path), "--judge"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ground-states.jsonl" in err[0]


def test_neither_web_nor_judge_is_a_usage_error(tmp_path: Path) -> None:
    assert main(["replay", str(tmp_path)]) == 2
