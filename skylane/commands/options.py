"""Fault-injection options shared by ``skylane sitl`` and ``skylane demo``.

The flags build a :class:`protocols.wire.faults.FaultConfig`; click's ranges turn a bad value
(``--loss 1.5``) into one line and exit 2 before anything starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import click

from protocols.wire.faults import FaultConfig

F = TypeVar("F", bound=Callable[..., Any])

FAULT_PARAMS = ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder", "fault_seed")


def _finite(ctx: click.Context, param: click.Parameter, value: float) -> float:
    if not math.isfinite(value):  # click's ranges let NaN through
        raise click.BadParameter(f"{value} is not a finite number")
    return value


def fault_options(seed_help: str) -> Callable[[F], F]:
    """The ``--loss --delay-ms --jitter-ms --duplicate --reorder --fault-seed`` options."""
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
        for option in reversed(options):
            f = option(f)
        return f

    return wrap


def fault_config(
    loss: float,
    delay_ms: float,
    jitter_ms: float,
    duplicate: float,
    reorder: float,
    fault_seed: int | None,
    default_seed: int,
) -> FaultConfig | None:
    """The configuration of the flags, or None when they ask for a perfect link."""
    seed = default_seed if fault_seed is None else fault_seed
    cfg = FaultConfig(loss, delay_ms, jitter_ms, duplicate, reorder, seed=seed % 2**63)
    return cfg if cfg.active else None
