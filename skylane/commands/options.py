"""What several ``skylane`` commands share: the click-side error, the Zenoh endpoint and
config options, the fault-injection flags, and the two shapes most options take.

A leaf: it imports click and ``protocols`` only, so that every command module (and
:mod:`skylane.cli`) can import it without a cycle.

- :class:`CommandError`: an error a command finds itself; one ``skylane: ...`` line and exit
  status 2, also under click's own runner.
- :func:`zenoh_option` and :func:`zenoh_settings`: ``--zenoh-connect``, ``--zenoh-listen``,
  ``--zenoh-config`` as ``ground``, its operator commands and ``onboard`` take them, and the
  :class:`protocols.wire.zenoh_config.ZenohSettings` they make.
- :func:`fault_options`: ``--loss --delay-ms --jitter-ms --duplicate --reorder
  --fault-seed`` of ``sitl`` and ``demo``, handed to the command as one :class:`FaultFlags`;
  click's ranges turn a bad value (``--loss 1.5``) into one line and exit 2 before anything
  starts.
- :func:`shown` (an option whose default the help shows) and :func:`path_option`.
- :func:`read_config` and :func:`config_option`: ``--config FILE.toml`` whose keys are the
  command's long flags (``onboard`` and ``ground``; the examples are in ``deploy/``).
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal, TypeVar, cast

import click

from protocols.errors import UserError
from protocols.wire.faults import FaultConfig
from protocols.wire.zenoh_config import ZenohSettings

F = TypeVar("F", bound=Callable[..., Any])

#: where ``skylane ground`` listens, and its operator commands connect, by default
DEFAULT_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"


class CommandError(UserError, click.ClickException):
    """An error the user caused, found by a command: ``skylane: MESSAGE``, exit status 2.

    A :class:`protocols.errors.UserError` like every other; it is also a click exception so
    that click's own runner (``CliRunner``, standalone mode) prints it as one line too.
    """

    exit_code = 2

    def __init__(self, message: str) -> None:
        click.ClickException.__init__(self, message)

    def show(self, file: Any = None) -> None:
        click.echo(f"skylane: {self.format_message()}", err=True)


# ------------------------------------------------------------------------- option shapes
def shown(*decls: str, default: Any, help: str, type: Any = None) -> Callable[[F], F]:
    """A click option whose default ``--help`` shows (``[default: 2.0]``)."""
    return click.option(*decls, type=type, default=default, show_default=True, help=help)


def path_option(
    *decls: str,
    help: str,
    required: bool = False,
    file_okay: bool = True,
    dir_okay: bool = True,
    metavar: str | None = None,
) -> Callable[[F], F]:
    """A click option that names a file or directory (a :class:`pathlib.Path`)."""
    path = click.Path(path_type=Path, file_okay=file_okay, dir_okay=dir_okay)
    return click.option(*decls, required=required, type=path, metavar=metavar, help=help)


# --------------------------------------------------------------------------------- Zenoh
ZenohOption = Literal["connect", "listen", "config"]


def zenoh_option(which: ZenohOption, help: str, *, metavar: str | None = None) -> Callable[[F], F]:
    """``--zenoh-connect`` / ``--zenoh-listen`` (repeatable) or ``--zenoh-config``.

    The parameters are ``zenoh_connect``, ``zenoh_listen`` (tuples of str) and
    ``zenoh_config``; :func:`zenoh_settings` turns them into one ``ZenohSettings``.
    ``metavar`` None keeps click's (``TEXT``, ``FILE``).
    """
    if which == "config":
        # a str, not a Path: onboard takes it from a TOML file too, as a str
        return click.option("--zenoh-config", "zenoh_config", metavar=metavar, help=help)
    return click.option(f"--zenoh-{which}", multiple=True, metavar=metavar, help=help)


def zenoh_settings(
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    *,
    default_connect: Sequence[str] = (),
    default_listen: Sequence[str] = (),
) -> ZenohSettings:
    """The session the Zenoh options ask for.

    With neither an endpoint nor a config file the command's defaults apply (``skylane
    ground`` listens on :data:`DEFAULT_ZENOH_ENDPOINT`, its operator commands connect to it);
    with a file its endpoints stand unless endpoints are given (see
    :func:`protocols.wire.zenoh_config.build_config`).

    Raises
    ------
    protocols.wire.endpoints.EndpointError
        An endpoint that does not read ``PROTOCOL/ADDRESS``.
    """
    if not connect and not listen and config_file is None:
        connect, listen = default_connect, default_listen
    return ZenohSettings(
        connect=tuple(connect),
        listen=tuple(listen),
        config_file=None if config_file is None else str(config_file),
    )


# -------------------------------------------------------------------------------- faults
@dataclass(frozen=True)
class FaultFlags:
    """The fault-injection flags as given: the model, and ``--fault-seed`` (None: unset)."""

    model: FaultConfig
    fault_seed: int | None = None

    def config(self, default_seed: int) -> FaultConfig | None:
        """The fault model the flags ask for (seeded by ``--fault-seed``, else
        ``default_seed``), or None when they ask for a perfect link."""
        seed = default_seed if self.fault_seed is None else self.fault_seed
        cfg = replace(self.model, seed=seed % 2**63)
        return cfg if cfg.active else None


#: the flags that set a FaultConfig field of the same name
FAULT_FIELDS = ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder")


def _finite(ctx: click.Context, param: click.Parameter, value: float) -> float:
    if not math.isfinite(value):  # click's ranges let NaN through
        raise click.BadParameter(f"{value} is not a finite number")
    return value


def fault_options(
    seed_help: str = "Seed of the fault injection (default --seed).",
) -> Callable[[F], F]:
    """The ``--loss --delay-ms --jitter-ms --duplicate --reorder --fault-seed`` options,
    given to the command as one keyword argument ``faults``, a :class:`FaultFlags`."""
    prob = click.FloatRange(0.0, 1.0)
    ms = click.FloatRange(0.0, 10_000.0)
    options = [
        click.option("--loss", type=prob, default=0.0, show_default=True,
                     callback=_finite,
                     help="Fault injection: probability a datagram or state is dropped."),
        click.option("--delay-ms", type=ms, default=0.0, show_default=True, callback=_finite,
                     help="Fault injection: fixed delay, simulated ms."),
        click.option("--jitter-ms", type=ms, default=0.0, show_default=True, callback=_finite,
                     help="Fault injection: extra delay uniform in [0, J] simulated ms "
                     "(reorders packets closer together than J)."),
        click.option("--duplicate", type=prob, default=0.0, show_default=True, callback=_finite,
                     help="Fault injection: probability a packet is delivered twice."),
        click.option("--reorder", type=prob, default=0.0, show_default=True, callback=_finite,
                     help="Fault injection: probability a packet is held back past the "
                     "next one."),
        click.option("--fault-seed", type=click.IntRange(0), default=None, help=seed_help),
    ]  # fmt: skip

    def wrap(f: F) -> F:
        @functools.wraps(f)
        def command(*args: Any, **kwargs: Any) -> Any:
            model = FaultConfig(**{name: kwargs.pop(name) for name in FAULT_FIELDS})
            flags = FaultFlags(model=model, fault_seed=kwargs.pop("fault_seed"))
            return f(*args, faults=flags, **kwargs)

        g = cast(F, command)
        for option in reversed(options):
            g = option(g)
        return g

    return wrap


# ------------------------------------------------------------------------ --config TOML
def read_config(path: str | Path, allowed: Collection[str]) -> dict[str, Any]:
    """The top-level table of the TOML file ``path``, every key one of ``allowed``.

    Raises
    ------
    CommandError
        The file cannot be read, is not TOML, or has a key not in ``allowed`` (one line
        naming the file and the keys).
    """
    try:
        with Path(path).open("rb") as f:
            doc = tomllib.load(f)
    except OSError as exc:
        raise CommandError(f"cannot read config {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CommandError(f"config {path} is not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise CommandError(f"config {path}: unknown keys {unknown} (keys are the long flags)")
    return doc


def long_flags(command: click.Command) -> dict[str, click.Option]:
    """The options a config file may set, by long flag without its dashes (``tick-s``):
    every option of ``command`` but ``--config`` and ``--help``."""
    flags: dict[str, click.Option] = {}
    for param in command.params:
        if not isinstance(param, click.Option):
            continue
        for opt in param.opts:
            if opt.startswith("--") and opt not in ("--config", "--help"):
                flags[opt[2:]] = param
    return flags


def _config_value(ctx: click.Context, option: click.Option, value: Any) -> Any:
    """``value`` from a config file as ``option`` takes it, checked by the option's type."""
    if option.is_flag:
        if not isinstance(value, bool):
            raise click.BadParameter("must be true or false")
        return value
    if isinstance(value, bool):
        raise click.BadParameter("must be a value, not true or false")
    if option.multiple:
        value = [value] if not isinstance(value, list) else value
    elif isinstance(value, list | dict):
        raise click.BadParameter("must be a single value")
    items = value if option.multiple else [value]
    textual = isinstance(option.type, click.Path | click.types.StringParamType)
    if textual and not all(isinstance(x, str) and x for x in items):
        raise click.BadParameter("must be a non-empty string")
    whole = isinstance(option.type, click.types.IntParamType)
    if whole and not all(isinstance(x, int) for x in items):
        raise click.BadParameter("must be a whole number")
    option.type_cast_value(ctx, value)  # BadParameter: the type's own message
    return value


def _load_config(ctx: click.Context, param: click.Parameter, path: str | None) -> None:
    if path is None or ctx.resilient_parsing:
        return
    flags = long_flags(ctx.command)
    defaults: dict[str, Any] = {}
    for key, value in read_config(path, flags).items():
        option = flags[key]
        try:
            defaults[str(option.name)] = _config_value(ctx, option, value)
        except click.BadParameter as exc:
            raise CommandError(f"config {path}: {key}: {exc.message}") from None
    ctx.default_map = {**(ctx.default_map or {}), **defaults}


def config_option(f: F) -> F:
    """``--config FILE``: a TOML file whose keys are the command's long flags (``tick-s =
    0.2``, ``zenoh-listen = ["tcp/0.0.0.0:7447"]``, ``no-view = true``); its values become
    the options' defaults, so a flag given on the command line wins. A bad file, an unknown
    key or a bad value is one line naming it, exit status 2. The command does not see the
    option (``expose_value=False``)."""
    return click.option(
        "--config",
        "config",
        metavar="FILE",
        is_eager=True,
        expose_value=False,
        callback=_load_config,
        help="TOML file whose keys are these long flags (deploy/ has a commented example); "
        "flags on the command line win.",
    )(f)
