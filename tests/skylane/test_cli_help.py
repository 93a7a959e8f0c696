"""The top-level command line: each command's one sentence in ``--help`` (whole, without
importing the commands), ``--version`` with the schemas, and the one line that names the
extra a command needs when its optional dependency is missing."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import click
import pytest

from protocols.document.schema import LINK_SCHEMA, NETWORK_SCHEMA
from protocols.wire.signing import SIGNED_SCHEMA
from protocols.wire.state import SCHEMA as STATE_SCHEMA
from skylane import cli
from skylane.cli import COMMAND_EXTRA, COMMANDS, EXTRA_MODULES, SHORT_HELP, first_sentence, main

ROOT = Path(__file__).resolve().parents[2]


def _command_rows(out: str) -> dict[str, str]:
    """``Commands:`` of a help text: name -> its (re-joined) description."""
    rows: dict[str, str] = {}
    name = ""
    for line in out.split("Commands:\n", 1)[1].splitlines():
        if line.startswith("  ") and not line.startswith("   "):
            name, _, text = line.strip().partition(" ")
            rows[name] = text.strip()
        elif name and line.strip():
            rows[name] += " " + line.strip()
    return rows


def test_every_command_has_one_whole_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert set(SHORT_HELP) == set(COMMANDS)
    assert main(["--help"]) == 0
    rows = _command_rows(capsys.readouterr().out)
    assert set(rows) == set(COMMANDS)
    for name, text in rows.items():
        assert text == SHORT_HELP[name]
        assert text[0].isupper() and text.endswith(".") and "..." not in text, (name, text)
        assert first_sentence(text) == text, f"{name}: more than one sentence"


@pytest.mark.parametrize("group", ["ground", "keys", "link", "protocol"])
def test_subcommands_show_their_first_sentence_whole(
    group: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([group, "--help"]) == 0
    rows = _command_rows(capsys.readouterr().out)
    assert rows
    for name, text in rows.items():
        assert text.endswith(".") and not text.endswith("..."), (name, text)


@pytest.mark.parametrize(
    ("doc", "sentence"),
    [
        ("Certified (Prop. 3) and empirical capacity of FILE.\n\nMore.", None),
        ("Make a key pair; print its key id. Never overwrites a file.", "Make a key pair; "
         "print its key id."),
        ("Assign the route L1,L2,... on the ground, which publishes it on\n    "
         "skylane/<net>/route/V. Each link must follow.", "Assign the route L1,L2,... on the "
         "ground, which publishes it on skylane/<net>/route/V."),
        ("Give it, e.g. a TLS config. Then run.", "Give it, e.g. a TLS config."),
        ("", ""),
    ],
)  # fmt: skip
def test_first_sentence(doc: str, sentence: str | None) -> None:
    want = " ".join(doc.split("\n\n")[0].split()) if sentence is None else sentence
    assert first_sentence(doc) == want


def test_help_imports_no_command_module() -> None:
    code = (
        "import sys; from skylane.cli import main; main(['--help']); "
        "print(sorted(m for m in sys.modules if m.startswith('skylane.commands.')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT, check=True).stdout  # fmt: skip
    assert out.strip().splitlines()[-1] == "[]"


def test_version_names_the_schemas_it_speaks(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("skylane 0.") and "\n" not in out
    for schema in (LINK_SCHEMA, NETWORK_SCHEMA, SIGNED_SCHEMA, STATE_SCHEMA):
        assert schema in out


def test_a_command_whose_extra_is_missing_names_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``skylane link`` imports rich at the top: without it (None in sys.modules makes
    ``import rich`` fail as an uninstalled module does) the command line names the extra."""
    for name in [m for m in sys.modules if m == "rich" or m.startswith("rich.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "rich", None)
    monkeypatch.delitem(sys.modules, "skylane.commands.link", raising=False)
    assert main(["link", "check", str(ROOT / "examples" / "paper-link.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "skylane link needs the 'ground' extra: pip install 'skylane[ground]'"


@click.command()
def _plots() -> None:
    """A command that imports matplotlib only when it runs, as `skylane demo` does."""
    import matplotlib  # noqa: F401


def test_a_lazy_import_in_the_command_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(COMMANDS, "plots", f"{__name__}:_plots")
    monkeypatch.setitem(SHORT_HELP, "plots", "Plot.")
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert main(["-v", "plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "skylane plots needs the 'sim' extra: pip install 'skylane[sim]'"
    monkeypatch.setitem(sys.modules, "numpy_missing_for_test", None)
    missing = cli.MissingExtra("onboard", "numpy_missing_for_test")
    assert "not installed (the install is incomplete: reinstall skylane)" in str(missing)


def test_the_extras_agree_with_pyproject() -> None:
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    for extra, modules in EXTRA_MODULES.items():
        names = {r.split(";")[0].split("[")[0].split(">")[0].split("<")[0].strip().lower()
                 for r in extras[extra]}  # fmt: skip
        assert {m.lower() for m in modules} <= names, extra
    assert set(COMMAND_EXTRA.values()) <= set(extras)
    assert set(COMMAND_EXTRA) <= set(COMMANDS)
    # `make test` installs .[dev]: it must bring every other extra
    (itself,) = [r for r in extras["dev"] if r.startswith("skylane[")]
    assert set(itself[len("skylane[") : -1].replace(" ", "").split(",")) == set(extras) - {"dev"}
