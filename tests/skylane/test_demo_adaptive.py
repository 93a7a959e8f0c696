"""`skylane demo --wind --admission` (issue 19 item 3): the options, the run's reading, the plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skylane.cli import main


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_documents_wind_and_admission(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "demo", "--help")
    assert code == 0
    assert "--wind" in out and "--admission" in out and "adaptive" in out


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--fast", "--wind", "gusty"), "--wind"),
        (("--fast", "--wind", "40"), "peak"),
        (("--fast", "--wind", "3@200-100"), "window"),
        (("--wind", "3"), "--fast"),
        (("--admission", "both"), "--fast"),
        (("--fast", "--admission", "loose"), "loose"),
        (("--fast", "--wind-ramp-s", "10"), "--wind"),
        (("--fast", "--wind", "2@0-100", "--wind-ramp-s", "80"), "ramp"),
    ],
)
def test_bad_wind_or_admission_is_one_clear_line(
    capsys: pytest.CaptureFixture[str], args: tuple[str, ...], words: str, tmp_path: Path
) -> None:
    code, _, err = run_cli(capsys, "demo", "--out", str(tmp_path), *args)
    assert code == 2
    assert words in err and "Traceback" not in err
    assert not (tmp_path / "report.json").exists()


@pytest.mark.timeout(240)
def test_an_adaptive_run_in_gusts_reads_them_and_plots(tmp_path: Path) -> None:
    from dataclasses import asdict

    from sitl.wind import parse_gusts
    from skylane.demo.orchestrator import run
    from skylane.demo.types import DemoOptions

    wind = asdict(parse_gusts("3@0-30", duration_s=30.0, seed=2))
    opts = DemoOptions(minutes=0.5, fast=True, out=tmp_path, seed=2, wind=wind,
                       admission="adaptive")  # fmt: skip
    report = run(opts)
    sec = report["admission"]
    assert sec["mode"] == "adaptive" and sec["wind"]["peak_mps"] == 3.0
    cols = sec["reading_columns"]
    reading = np.array([[np.nan if x is None else x for x in r] for r in sec["reading"]])
    assert reading[:, cols.index("gust_mps")].max() > 0.5  # the SITL flew in gusts
    # the entrants flew off the states they asked with, and the admission used what flew
    assert sec["max_kappa"] is not None and sec["max_kappa"] > 0.05
    assert sec["max_lambda_s"] > sec["certified_lambda_s"]  # H did not decay as Prop. 1 says
    assert sec["min_rate_per_hour"] < 360.0  # so it admitted by less than the 2 per 20 s
    used = reading[:, cols.index("lambda_used_s")]
    assert np.all(used >= sec["certified_lambda_s"] - 1e-9)  # never looser than certified
    rate = reading[:, cols.index("rate_per_hour")]
    assert np.all(rate <= reading[:, cols.index("certified_rate_per_hour")] + 1e-9)
    assert (tmp_path / "admission.png").stat().st_size > 10_000
    assert "admission.png" in (tmp_path / "report.md").read_text()
