"""deploy/onboard.toml and deploy/ground.toml: they load, every key in them is a flag the
command accepts (and every flag it accepts is in them, set or as a commented ``# key =``),
and an unknown key or a bad value is refused with one line and exit status 2."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import click
import pytest

from skylane.cli import main
from skylane.commands import onboard as onboard_cmd
from skylane.commands.ground import ground
from skylane.commands.options import CommandError, long_flags

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
COMMENTED_KEY = re.compile(r"^#\s*([a-z][a-z0-9-]*)\s*=", re.MULTILINE)


def _documented_keys(path: Path) -> set[str]:
    """The keys an example sets, and those it shows commented out (``# key = value``)."""
    return set(tomllib.loads(path.read_text())) | set(COMMENTED_KEY.findall(path.read_text()))


def _accepted(command: click.Command) -> set[str]:
    """The long flags a config file may set (hidden ones, older names, left out)."""
    return {k for k, opt in long_flags(command).items() if not opt.hidden}


COMMANDS = [("onboard", onboard_cmd.onboard), ("ground", ground)]


@pytest.mark.parametrize(("name", "command"), COMMANDS)
def test_every_key_of_the_example_is_a_flag_and_every_flag_is_in_it(
    name: str, command: click.Command
) -> None:
    path = DEPLOY / f"{name}.toml"
    keys = _documented_keys(path)
    flags = _accepted(command)
    assert keys - flags == set(), f"{path.name}: keys that are not flags"
    assert flags - keys == set(), f"{path.name}: flags the example does not show"
    text = path.read_text()
    for key in keys:  # each key has a comment right above it
        line = next(ln for ln in text.splitlines() if re.match(rf"^#?\s*{key}\s*=", ln))
        above = text.splitlines()[text.splitlines().index(line) - 1]
        assert above.startswith("#"), f"{path.name}: {key} has no comment above it"


def test_the_onboard_example_loads_with_the_commands_own_checks() -> None:
    path = DEPLOY / "onboard.toml"
    doc = onboard_cmd._from_toml(str(path))
    assert {"mavlink", "vehicle", "network"} <= set(doc)
    for key, value in doc.items():  # the checks `skylane onboard` runs on each value
        if key not in onboard_cmd._CLOCK_KEYS:
            onboard_cmd._convert(key, value, f"config {path}: ")
    # every commented key, uncommented, passes the same checks (the examples are valid)
    for line in path.read_text().splitlines():
        m = re.match(r"^#\s*([a-z][a-z0-9-]*\s*=.*)$", line)
        if m:
            ((key, value),) = tomllib.loads(m.group(1)).items()
            if key in onboard_cmd._CLOCK_KEYS:
                continue
            onboard_cmd._convert(key, value, "")


def test_the_ground_example_loads_and_the_command_line_wins() -> None:
    path = DEPLOY / "ground.toml"
    ctx = ground.make_context("ground", ["--config", str(path), "--tick-s", "0.5"])
    assert ctx.params["network_path"] == Path("/etc/skylane/network.json")
    assert ctx.params["zenoh_listen"] == ("tcp/0.0.0.0:7447",)
    assert ctx.params["no_view"] is True
    assert ctx.params["tick_s"] == 0.5  # the flag, not the file's (default) value


@pytest.mark.parametrize("name", ["onboard", "ground"])
def test_an_unknown_key_is_one_line_exit_2(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_text((DEPLOY / f"{name}.toml").read_text() + '\ncolour = "red"\n')
    assert main([name, "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"skylane: config {path}: unknown keys ['colour'] (keys are the long flags)"


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("tick-s = 5", "tick-s: 5.0 is not in the range 0.01<=x<=1.0"),
        ('tick-s = "fast"', "tick-s: 'fast' is not a valid float range"),
        ('no-view = "yes"', "no-view: must be true or false"),
        ("lambda-trials = 2.5", "lambda-trials: must be a whole number"),
        ("network = 3", "network: must be a non-empty string"),
        ('zenoh-listen = ["tcp/0.0.0.0:7447", 7]', "zenoh-listen: must be a non-empty string"),
        ("tick-s = [0.1, 0.2]", "tick-s: must be a single value"),
        ("tick-s = ", "is not valid TOML"),
    ],
)
def test_a_bad_ground_value_is_one_line_exit_2(
    toml: str, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "ground.toml"
    path.write_text(toml + "\n")
    assert main(["ground", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err, err


def test_a_missing_ground_config_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(CommandError, match="cannot read config"):
        ground.make_context("ground", ["--config", str(tmp_path / "nope.toml")])
