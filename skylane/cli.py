"""The ``skylane`` command line.

Subcommands are imported lazily (``COMMANDS``, by name: no command module imports this one)
so that ``skylane link check`` does not pay for importing Zenoh or matplotlib, and
``skylane --help`` imports none of them (``SHORT_HELP`` holds each one's sentence). Every
error a user can cause (a :class:`protocols.errors.UserError`, an ``OSError`` naming a file
or an address, a click usage error, a command whose optional dependencies are not installed)
becomes one clear line on stderr, or one line per problem of a rejected document, and exit
status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import logging
import re
import sys
from importlib import metadata

import click

from protocols.errors import ProtocolRejected, UserError

# name -> "module:attribute" of a click command or group
COMMANDS: dict[str, str] = {
    "capacity": "skylane.commands.capacity:capacity",
    "ground": "skylane.commands.ground:ground",
    "journal": "skylane.commands.journal:journal",
    "keys": "skylane.commands.keys:keys",
    "link": "skylane.commands.link:link",
    "log": "skylane.commands.log:log",
    "sitl": "skylane.commands.sitl:sitl",
    "onboard": "skylane.commands.onboard:onboard",
    "demo": "skylane.commands.demo:demo",
    "protocol": "skylane.commands.protocol:protocol",
    "replay": "skylane.commands.replay:replay",
    "router": "skylane.commands.router:router",
}

# name -> the one sentence `skylane --help` shows (without importing the command); a command
# missing here shows the first sentence of its docstring
SHORT_HELP: dict[str, str] = {
    "capacity": "Compute a link's certified (Prop. 3) and simulated capacity.",
    "demo": "Fly the paper's experiment and write its report and plots.",
    "ground": "Run the ground station: broadcast, admission and monitoring.",
    "journal": "List or export the events of a ground station's journal.",
    "keys": "Make Ed25519 and MAVLink signing keys and print their ids.",
    "link": "Validate link and network files and report their safety constants.",
    "log": "Summarise and plot a flight from an executor's flight log.",
    "onboard": "Run the executor beside one autopilot (companion computer).",
    "protocol": "Sign protocol documents and verify them as a vehicle would.",
    "replay": "Replay a finished demo run in the web map.",
    "router": "Run a Zenoh router (zenohd's engine) for a region's ground and aircraft.",
    "sitl": "Run the kinematic SITL that stands in for ArduPilot or PX4.",
}

# the pip extra each command needs beyond the base install (pyproject.toml's
# [project.optional-dependencies]), and the modules each extra brings; a command not named
# here runs on the base install (`pip install skylane`, the onboard set)
COMMAND_EXTRA: dict[str, str] = {
    "capacity": "sim",
    "demo": "sim",
    "ground": "ground",
    "journal": "ground",
    "link": "ground",
    "log": "sim",
    "replay": "ground",
}
EXTRA_MODULES: dict[str, frozenset[str]] = {
    "ground": frozenset({"rich", "aiohttp"}),
    "sim": frozenset({"rich", "matplotlib"}),
    "dev": frozenset({"mavsdk", "MAVProxy", "pytest", "hypothesis"}),
}

#: the protocol documents and wire formats this version reads and writes (skylane --version)
_SCHEMAS = (
    "protocols.document.schema:LINK_SCHEMA",
    "protocols.document.schema:NETWORK_SCHEMA",
    "protocols.wire.signing:SIGNED_SCHEMA",
    "protocols.wire.state:SCHEMA",
    "onboard.flightlog.schema:SCHEMA",
)

# a full stop that ends a sentence: not one of an abbreviation (Prop. 3, e.g., eq. 1)
_SENTENCE_END = re.compile(
    r"(?<!\bProp)(?<!\be\.g)(?<!\bi\.e)(?<!\beq)(?<!\bcf)\.(?=\s+[A-Z]|\s*$)"
)


class MissingExtra(UserError):
    """A command needs an optional dependency that is not installed: which extra brings it."""

    def __init__(self, command: str, module: str) -> None:
        who = f"skylane {command}" if command else "skylane"
        extra = extra_for(command, module)
        if extra is None:
            text = (f"{who} needs the Python module {module!r}, which is not installed (the "
                    f"install is incomplete: reinstall skylane)")  # fmt: skip
        else:
            text = f"{who} needs the '{extra}' extra: pip install 'skylane[{extra}]'"
        super().__init__(text)


def extra_for(command: str, module: str) -> str | None:
    """The extra that brings ``module`` (top-level name) to ``command``, or None when no
    extra has it (then it belongs to the base install, or to no one)."""
    top = module.split(".")[0]
    own = COMMAND_EXTRA.get(command)
    if own is not None and top in EXTRA_MODULES[own]:
        return own
    return next((extra for extra, mods in EXTRA_MODULES.items() if top in mods), None)


def first_sentence(text: str | None) -> str:
    """The first sentence of a docstring's first paragraph, whole (click's own short help
    cuts at the first full stop, ``Certified (Prop.``, and at 45 characters)."""
    para = " ".join((text or "").strip().split("\n\n")[0].split())
    end = _SENTENCE_END.search(para)
    return para if end is None else para[: end.end()]


def _sentences(command: click.Command) -> click.Command:
    """Give ``command`` and its subcommands their first sentence as short help."""
    if command.short_help is None:
        command.short_help = first_sentence(command.help)
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            _sentences(sub)
    return command


def _project_module(name: str | None) -> bool:
    top = (name or "").split(".")[0]
    return top in {"protocols", "sitl", "onboard", "ground", "skylane", "tests"}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is None or _project_module(exc.name):
                raise
            raise MissingExtra(cmd_name, exc.name) from exc
        command: click.Command = getattr(module, attr)
        return _sentences(command)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            text = SHORT_HELP.get(name)
            if text is None:
                command = self.get_command(ctx, name)
                text = "" if command is None else first_sentence(command.help)
            rows.append((name, text))
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _version(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if not value or ctx.resilient_parsing:
        return
    schemas = []
    for target in _SCHEMAS:
        module_name, attr = target.split(":")
        schemas.append(str(getattr(importlib.import_module(module_name), attr)))
    click.echo(f"skylane {metadata.version('skylane')} (speaks {', '.join(schemas)})")
    ctx.exit()


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
@click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=_version,
              help="Show the version and the schemas it speaks, then exit.")  # fmt: skip
@click.pass_context
def cli(ctx: click.Context, debug: bool, verbose: int) -> None:
    """skylane: fly small unmanned aircraft through links under broadcast control protocols."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )


def _command_named(args: list[str]) -> str:
    """The subcommand ``args`` run (the first word that names one), for an error line."""
    return next((a for a in args if a in COMMANDS), "")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        try:
            cli.main(args=args, prog_name="skylane", standalone_mode=False)
        except ModuleNotFoundError as exc:  # a command's lazy import of an optional extra
            if debug or exc.name is None or _project_module(exc.name):
                raise
            raise MissingExtra(_command_named(args), exc.name) from exc
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("skylane: aborted", err=True)
        return 130
    except click.ClickException as exc:
        if debug:
            raise
        exc.show()
        return exc.exit_code
    except UserError as exc:
        if debug:
            raise
        # a rejected document's lines begin with the file they are about (FILE: field:
        # reason, as a compiler's); every other error is skylane's own line
        prefix = "" if isinstance(exc, ProtocolRejected | MissingExtra) else "skylane: "
        for line in exc.lines():
            click.echo(prefix + line, err=True)
        return 2
    except OSError as exc:
        if debug:
            raise
        click.echo(f"skylane: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
