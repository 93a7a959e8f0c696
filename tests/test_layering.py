"""The house's shape, read from source with ast (design.md section 1, issue 15).

- which package may import which (and, inside ``protocols``, which sub-package);
- no import cycle between project modules (function-local imports count);
- no folder of more than ``MAX_MODULES_PER_FOLDER`` modules side by side;
- no module over ``MAX_LINES`` lines unless ``ALLOW`` says why, none over ``HARD_MAX_LINES``.

Each check is a function of a root folder, so the tests at the end can show it catching a
case built in a temporary tree.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"protocols", "sitl", "onboard", "ground", "skylane"}
THIRD_PARTY_ALLOWED: dict[str, set[str]] = {
    # pure math: numpy/scipy, structural validation, geodesy and signatures, nothing with I/O
    "protocols": {"numpy", "scipy", "pydantic", "pymap3d", "cryptography", "numba"},
    "sitl": {"numpy", "scipy", "pymavlink", "pymap3d", "click"},
    "onboard": {"numpy", "scipy", "pymavlink", "zenoh", "pymap3d", "click"},
    "ground": {"numpy", "scipy", "zenoh", "rich", "click", "aiohttp"},  # aiohttp: ground.web
    "skylane": None,  # type: ignore[dict-item]  # anything
}
PROJECT_ALLOWED = {
    "protocols": {"protocols"},
    "sitl": {"sitl", "protocols"},
    "onboard": {"onboard", "protocols"},
    "ground": {"ground", "protocols"},
    "skylane": PROJECT,
}
# Inside protocols: the documents (the link model, its schema, loading and strict JSON)
# stand on the errors alone; the math and trust-and-wire stand on the documents, not on each
# other. Each entry is a module or package with everything below it, except ``protocols``,
# which is its __init__ alone (it re-exports the link model and the loader).
_ON_DOCUMENTS = {"protocols.document", "protocols.errors", "protocols"}
PROTOCOLS_LAYERS: dict[str, set[str]] = {
    "protocols.document": {"protocols.document", "protocols.errors"},
    "protocols.control": {"protocols.control", *_ON_DOCUMENTS},
    "protocols.wire": {"protocols.wire", *_ON_DOCUMENTS},
}
STDLIB = set(sys.stdlib_module_names) | {"__future__"}
IO_MODULES = {"socket", "asyncio", "zenoh", "pymavlink", "time", "selectors", "serial"}

MAX_MODULES_PER_FOLDER = 15
MAX_LINES = 500
HARD_MAX_LINES = 650
#: modules allowed past MAX_LINES (never past HARD_MAX_LINES): path -> why one module
ALLOW: dict[str, str] = {}


# ------------------------------------------------------------------------- package table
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
                top in {"zenoh", "pymavlink", "socket", "aiohttp"}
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


# ------------------------------------------------------------------ the module graph
def module_files(root: Path = ROOT, packages: set[str] = PROJECT) -> dict[str, Path]:
    """Every project module by dotted name (a package is its ``__init__.py``)."""
    out: dict[str, Path] = {}
    for package in sorted(packages):
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _owner(name: str, modules: dict[str, Path]) -> str | None:
    """The project module a dotted import names: itself, or its longest known prefix
    (``import a.b.C`` of a class cannot be, but ``a.b`` of ``a.b.c.d`` with no file is)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def _base(module: str, path: Path, level: int) -> str:
    """The package a relative import of ``level`` dots in ``module`` starts from."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for _ in range(level - 1):
        package = package.rpartition(".")[0]
    return package


def module_imports(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``module`` imports anywhere in its file (function bodies too).

    ``import a.b`` and ``from a.b import x`` reach ``a.b``; ``from a.b import c`` reaches
    ``a.b.c`` as well when that is a module of its own.
    """
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _base(module, path, node.level)
                origin = f"{base}.{node.module}" if node.module else base
            else:
                origin = node.module or ""
            targets = [origin, *(f"{origin}.{alias.name}" for alias in node.names)]
            targets = targets[:1] + [t for t in targets[1:] if t in modules]
        else:
            continue
        found |= {owner for t in targets if (owner := _owner(t, modules)) is not None}
    return found


def import_graph(root: Path = ROOT, packages: set[str] = PROJECT) -> dict[str, set[str]]:
    modules = module_files(root, packages)
    return {name: module_imports(name, path, modules) for name, path in modules.items()}


def _components(graph: dict[str, set[str]]) -> Iterator[list[str]]:
    """Strongly connected components (Tarjan, iterative: no recursion limit to meet)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    for start in sorted(graph):
        if start in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, edges = work[-1]
            for nxt in edges:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.get(nxt, ())))))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    yield sorted(component)


def import_cycles(root: Path = ROOT, packages: set[str] = PROJECT) -> list[list[str]]:
    """Every group of modules that import each other, and every module importing itself."""
    graph = import_graph(root, packages)
    return sorted(c for c in _components(graph) if len(c) > 1 or c[0] in graph.get(c[0], set()))


def test_no_import_cycle_between_modules() -> None:
    assert import_cycles() == []


def layer_violations(root: Path = ROOT) -> list[str]:
    """Imports between protocols' sub-packages that PROTOCOLS_LAYERS does not allow."""
    graph = import_graph(root, {"protocols"})
    bad = []
    for module, targets in sorted(graph.items()):
        layer = next((lay for lay in PROTOCOLS_LAYERS if module.startswith(lay + ".")), None)
        if layer is None:
            continue
        allowed = PROTOCOLS_LAYERS[layer]
        for target in sorted(targets):
            below = (a != "protocols" and target.startswith(a + ".") for a in allowed)
            if target not in allowed and not any(below):
                bad.append(f"{module} must not import {target}")
    return bad


def test_protocols_sub_packages_import_only_their_layers() -> None:
    assert layer_violations() == []


# --------------------------------------------------------------------- size of the rooms
def wide_folders(root: Path = ROOT, packages: set[str] = PROJECT) -> list[str]:
    """Folders holding more than MAX_MODULES_PER_FOLDER modules (``__init__.py`` aside)."""
    bad = []
    for package in sorted(packages):
        for folder in sorted({p.parent for p in (root / package).rglob("*.py")}):
            n = sum(1 for p in folder.glob("*.py") if p.name != "__init__.py")
            if n > MAX_MODULES_PER_FOLDER:
                bad.append(f"{folder.relative_to(root)}: {n} modules side by side")
    return bad


def long_modules(
    root: Path = ROOT, packages: set[str] = PROJECT, allow: dict[str, str] = ALLOW
) -> list[str]:
    """Modules over MAX_LINES lines not in ``allow``, and any over HARD_MAX_LINES."""
    bad = []
    for package in sorted(packages):
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            n = len(path.read_text().splitlines())
            if n > HARD_MAX_LINES:
                bad.append(f"{rel}: {n} lines (no module over {HARD_MAX_LINES})")
            elif n > MAX_LINES and rel not in allow:
                bad.append(f"{rel}: {n} lines (over {MAX_LINES}, not on the allow-list)")
    return bad


def test_no_folder_holds_more_than_15_modules() -> None:
    assert wide_folders() == []


def test_no_module_is_too_long() -> None:
    assert long_modules() == []


def test_the_allow_list_names_existing_long_modules_with_a_reason() -> None:
    for rel, why in ALLOW.items():
        assert why.strip(), rel
        assert len((ROOT / rel).read_text().splitlines()) > MAX_LINES, f"{rel}: not long now"


# ----------------------------------------------- each check catches a case it is given
def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_a_cycle_through_a_function_local_import_is_caught(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "sitl/__init__.py": "",
            "sitl/core.py": "from sitl import udp_io\n",  # `from pkg import submodule`
            "sitl/udp_io.py": "def serve():\n    from .core import Sitl\n    return Sitl\n",
            "sitl/leaf.py": "import sitl.core\nfrom sitl.core import Sitl\n",  # no way back
            "sitl/selfish.py": "def again():\n    import sitl.selfish\n",
        },
    )
    graph = import_graph(tmp_path, {"sitl"})
    assert graph["sitl.core"] == {"sitl", "sitl.udp_io"}
    assert graph["sitl.udp_io"] == {"sitl.core"}
    assert import_cycles(tmp_path, {"sitl"}) == [
        ["sitl.core", "sitl.udp_io"],
        ["sitl.selfish"],
    ]


def test_an_import_across_protocols_layers_is_caught(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "protocols/__init__.py": "from protocols.document.link import Link\n",
            "protocols/errors.py": "",
            "protocols/document/__init__.py": "",
            "protocols/document/link.py": "from protocols.errors import Problem\n",
            "protocols/document/loader.py": "def f():\n    from protocols.wire import canonical\n",
            "protocols/wire/__init__.py": "",
            "protocols/wire/canonical.py": "from protocols import Link\n",
            "protocols/control/__init__.py": "",
            "protocols/control/apf.py": "from protocols.wire.canonical import x\n",
        },
    )
    assert layer_violations(tmp_path) == [
        "protocols.control.apf must not import protocols.wire.canonical",
        "protocols.document.loader must not import protocols.wire",
        "protocols.document.loader must not import protocols.wire.canonical",
    ]


def test_a_folder_of_16_modules_is_caught(tmp_path: Path) -> None:
    _write(tmp_path, {f"ground/m{k}.py": "" for k in range(15)} | {"ground/__init__.py": ""})
    _write(tmp_path, {f"ground/sub/m{k}.py": "" for k in range(16)})
    assert wide_folders(tmp_path, {"ground"}) == ["ground/sub: 16 modules side by side"]


def test_a_501_line_module_is_caught_unless_allowed_and_651_always(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "onboard/ok.py": "x = 1\n" * 500,
            "onboard/long.py": "x = 1\n" * 501,
            "onboard/huge.py": "x = 1\n" * 651,
        },
    )
    assert long_modules(tmp_path, {"onboard"}, {}) == [
        "onboard/huge.py: 651 lines (no module over 650)",
        "onboard/long.py: 501 lines (over 500, not on the allow-list)",
    ]
    allow = {"onboard/long.py": "one state machine", "onboard/huge.py": "even so"}
    assert long_modules(tmp_path, {"onboard"}, allow) == [
        "onboard/huge.py: 651 lines (no module over 650)"
    ]
