"""deploy/*.service: systemd accepts them (``systemd-analyze verify`` where it is installed,
else a parse of the unit syntax), and they keep the service rules of docs/deploy.md:
restart on failure, a dedicated user, a read-only system but for state and logs, the
journal, and the example config of deploy/ as the command's --config."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNITS = {"skylane-onboard.service": "onboard", "skylane-ground.service": "ground"}
INSTALLED = "/opt/skylane/bin/skylane"
#: the skylane console script of this interpreter, standing in for the installed one
HERE = str(Path(sys.executable).with_name("skylane"))


def unit_problems(path: Path) -> list[str]:
    """What systemd says is wrong with the unit file ``path`` (``[]``: nothing); without
    systemd-analyze, what a parse of its sections and ``Key=value`` lines finds."""
    analyze = shutil.which("systemd-analyze")
    if analyze is not None:
        proc = subprocess.run([analyze, "verify", str(path)], capture_output=True, text=True,
                              timeout=60)  # fmt: skip
        lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
        return lines or ([] if proc.returncode == 0 else [f"exit {proc.returncode}"])
    problems = []
    section = ""
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.strip()
        if not text or text.startswith(("#", ";")):
            continue
        if text.startswith("["):
            section = text
            if section not in ("[Unit]", "[Service]", "[Install]"):
                problems.append(f"{path.name}:{n}: unknown section {section}")
        elif "=" not in text or not section:
            problems.append(f"{path.name}:{n}: not Key=value in a section")
    return problems


def _parsed(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(path.read_text())
    return parser


def _runnable_copy(path: Path, tmp_path: Path) -> Path:
    """The unit with its ExecStart on this interpreter's skylane (verify checks it exists)."""
    copy = tmp_path / path.name
    copy.write_text(path.read_text().replace(INSTALLED, HERE))
    return copy


@pytest.mark.parametrize("name", sorted(UNITS))
def test_systemd_accepts_the_unit(name: str, tmp_path: Path) -> None:
    assert unit_problems(_runnable_copy(DEPLOY / name, tmp_path)) == []


def test_the_check_finds_a_broken_unit(tmp_path: Path) -> None:
    bad = tmp_path / "bad.service"
    bad.write_text(f"[Service]\nExecStart={HERE} onboard\nRestart=sometimes\nFrobnicate=1\n")
    problems = " ".join(unit_problems(bad))
    if shutil.which("systemd-analyze"):
        assert "sometimes" in problems and "Frobnicate" in problems
    else:
        bad.write_text("[Servic]\nExecStart\n")
        assert len(unit_problems(bad)) == 2


@pytest.mark.parametrize(("name", "command"), sorted(UNITS.items()))
def test_the_unit_keeps_the_service_rules(name: str, command: str) -> None:
    service = _parsed(DEPLOY / name)["Service"]
    assert service["ExecStart"] == f"{INSTALLED} {command} --config /etc/skylane/{command}.toml"
    assert (DEPLOY / f"{command}.toml").exists()
    assert service["Restart"] == "on-failure"
    assert service["User"] == "skylane"
    assert service["ProtectSystem"] == "strict"
    writable = set(service["ReadWritePaths"].split())
    assert writable == {"/var/lib/skylane", "/var/log/skylane"}
    assert service["StateDirectory"] == service["LogsDirectory"] == "skylane"
    assert service["StandardOutput"] == service["StandardError"] == "journal"
    assert service["NoNewPrivileges"] == "yes"
    # the user the unit runs as is the one deploy/skylane.sysusers.conf makes
    users = [ln.split()[1] for ln in (DEPLOY / "skylane.sysusers.conf").read_text().splitlines()
             if ln.startswith("u ")]  # fmt: skip
    assert users == ["skylane"]
