"""The ``skylane`` command line.

Subcommands are imported lazily (``COMMANDS``, by name: no command module imports this one)
so that ``skylane link check`` does not pay for importing Zenoh or matplotlib. Every error a
user can cause (a :class:`protocols.errors.UserError`, an ``OSError`` naming a file or an
address, a click usage error) becomes one clear line on stderr, or one line per problem of a
rejected document, and exit status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import logging
import sys

import click

from protocols.errors import ProtocolRejected, UserError

# name -> "module:attribute" of a click command or group
COMMANDS: dict[str, str] = {
    "capacity": "skylane.commands.capacity:capacity",
    "ground": "skylane.commands.ground:ground",
    "keys": "skylane.commands.keys:keys",
    "link": "skylane.commands.link:link",
    "sitl": "skylane.commands.sitl:sitl",
    "onboard": "skylane.commands.onboard:onboard",
    "demo": "skylane.commands.demo:demo",
    "protocol": "skylane.commands.protocol:protocol",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        command: click.Command = getattr(importlib.import_module(module_name), attr)
        return command


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
@click.version_option(package_name="skylane")
@click.pass_context
def cli(ctx: click.Context, debug: bool, verbose: int) -> None:
    """skylane: fly small unmanned aircraft through links under broadcast control protocols."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        cli.main(args=args, prog_name="skylane", standalone_mode=False)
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
        prefix = "" if isinstance(exc, ProtocolRejected) else "skylane: "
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
