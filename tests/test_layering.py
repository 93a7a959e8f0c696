"""design.md section 1: which package may import which. Parsed from source with ast."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"protocols", "sitl", "onboard", "ground", "skylane"}
THIRD_PARTY_ALLOWED: dict[str, set[str]] = {
    # pure math: numpy/scipy, structural validation, geodesy and signatures, nothing with I/O
    "protocols": {"numpy", "scipy", "pydantic", "pymap3d", "cryptography"},
    "sitl": {"numpy", "scipy", "pymavlink", "pymap3d", "click"},
    "onboard": {"numpy", "scipy", "pymavlink", "zenoh", "pymap3d", "click"},
    "ground": {"numpy", "scipy", "zenoh", "rich", "click"},
    "skylane": None,  # type: ignore[dict-item]  # anything
}
PROJECT_ALLOWED = {
    "protocols": {"protocols"},
    "sitl": {"sitl", "protocols"},
    "onboard": {"onboard", "protocols"},
    "ground": {"ground", "protocols"},
    "skylane": PROJECT,
}
STDLIB = set(sys.stdlib_module_names) | {"__future__"}
IO_MODULES = {"socket", "asyncio", "zenoh", "pymavlink", "time", "selectors", "serial"}


def imports_of(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def violations(package: str, root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted((root / package).rglob("*.py")):
        for lineno, top in imports_of(path):
            where = f"{path.relative_to(root)}:{lineno}"
            if top in PROJECT:
                if top not in PROJECT_ALLOWED[package]:
                    bad.append(f"{where}: {package} must not import {top}")
            elif top in STDLIB:
                if package == "protocols" and top in IO_MODULES:
                    bad.append(f"{where}: protocols is pure and must not import {top}")
            elif (
                THIRD_PARTY_ALLOWED[package] is not None and top not in THIRD_PARTY_ALLOWED[package]
            ):
                bad.append(f"{where}: {package} must not import {top}")
            if (
                top in {"zenoh", "pymavlink", "socket"}
                and package != "skylane"
                and not path.name.endswith("_io.py")
            ):
                bad.append(f"{where}: {top} belongs only in a *_io.py module")
    return bad


@pytest.mark.parametrize("package", sorted(PROJECT))
def test_package_imports_only_what_design_allows(package: str) -> None:
    assert violations(package) == []


def test_the_check_catches_a_forbidden_import(tmp_path: Path) -> None:
    (tmp_path / "sitl").mkdir()
    (tmp_path / "sitl" / "bad.py").write_text("import onboard.executor\nimport zenoh\n")
    (tmp_path / "protocols").mkdir()
    (tmp_path / "protocols" / "clock.py").write_text("import time\nfrom pymavlink import mavutil\n")
    assert len(violations("sitl", tmp_path)) == 3  # onboard, zenoh not allowed, zenoh outside _io
    assert len(violations("protocols", tmp_path)) == 3  # time, pymavlink, pymavlink outside _io
