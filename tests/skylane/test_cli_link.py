"""`skylane link check` on the examples and on bad files (exit status 2, one line per problem)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from skylane.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_json_of_the_paper_link_carries_the_closed_forms(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = run(
        capsys, "link", "check", str(EXAMPLES / "paper-link.json"), "--json", "--trials", "8"
    )
    assert code == 0
    doc = json.loads(out)
    for key in ("c1_star", "c2_star", "c3_star", "c_star", "r_star_m", "m_max"):
        assert key in doc
    assert_allclose(doc["c2_star"], 12.5)
    assert_allclose(doc["c3_star"], 19.30685, rtol=1e-6)  # log cosh 20
    assert_allclose(doc["c1_star"], 8.4855, atol=1e-4)
    assert_allclose(doc["c_star"], doc["c1_star"])
    assert_allclose(doc["r_star_m"], 10.488, atol=1e-3)
    assert doc["lambda_s"]["trials"] == 8
    lam = doc["lambda_s"]
    assert 0 < lam["median"] <= lam["p90"] <= lam["max"]
    # Prop. 3 by hand: kappa = 1/2 * 2^2 = 2, gamma = 0
    budget = doc["c_star"] * (1 - lam["max"] / 20.0)
    assert doc["m_max"] == int(budget // 2.0)
    assert_allclose(doc["certified_per_hour"], doc["m_max"] * 180.0)
    assert doc["junctions"] == []


def test_network_junction_verdicts(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys, "link", "check", str(EXAMPLES / "network-demo.json"), "--json", "--trials", "4"
    )
    assert code == 0
    verdicts = {(j["from"], j["to"]): j for j in json.loads(out)["junctions"]}
    direct = verdicts[("B1", "S2")]  # 12 -> 8 m/s without a ramp
    assert direct["verdict"] == "needs a ramp link" and direct["m_max"] <= 1
    assert_allclose(direct["kappa"], 0.5 * 4.0**2, rtol=1e-4)
    assert direct["suggested_v_hat_mps"] is not None
    for leg in (("T2", "R1"), ("R1", "S1")):  # 12 -> 10 -> 8 m/s through the ramp
        assert verdicts[leg]["m_max"] >= 2, verdicts[leg]


def test_tables_are_readable(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "link", "check", str(EXAMPLES / "paper-link.json"), "--trials", "4")
    assert code == 0
    assert "c3* = psi_b(d_b_min)" in out and "19.3069" in out and "-1.0000" in out


def test_a_bad_file_gives_one_line_per_problem_and_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    doc = json.loads((EXAMPLES / "paper-link.json").read_text())
    doc["walls"]["b_m"] = [40, -40, 40, -40]  # the paper's printed, empty tube
    doc["eps"] = -1
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    code, out, err = run(capsys, "link", "check", str(path))
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert any(line.startswith(f"{path}: walls.b_m: ") for line in lines), lines
    assert any(line.startswith(f"{path}: eps: ") for line in lines), lines
    assert "Traceback" not in err


@pytest.mark.parametrize("content", [None, "{", "[1, 2]"])
def test_missing_or_garbled_files_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, content: str | None
) -> None:
    path = tmp_path / "x.json"
    if content is not None:
        path.write_text(content)
    code, _, err = run(capsys, "link", "check", str(path))
    assert code == 2 and err.startswith(str(path)) and "Traceback" not in err
