"""``skylane log``: summarise one flight from its flight log, and plot it.

Reads ``skylane.flightlog/1`` files (``skylane onboard --flight-log``, docs/flight-logs.md)
through :mod:`onboard.flightlog.reader` and condenses them with
:mod:`onboard.flightlog.summary`. The plot needs matplotlib, imported only for ``--plot``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from skylane.commands.options import CommandError


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("files", nargs=-1, required=True, metavar="FILE...")
@click.option("--plot", "plot_path", metavar="OUT.png", help="Also plot the flight: speed "
              "against v_hat and the setpoint, course errors, the APF acceleration |u| and "
              "the phase, against time.")  # fmt: skip
def log(files: tuple[str, ...], plot_path: str | None) -> None:
    """Summarise a flight from its flight log (skylane onboard --flight-log).

    FILE is one run's log; the files it was rotated into (NAME.1.jsonl, ...) are read with
    it. Prints the time in each phase, the speed and course errors against the protocol's
    v_hat and against the guidance setpoint, the refusals (protocols rejected, commands
    NACKed) and the failsafes. A log cut short by a crash is read up to its last whole line,
    with a note. Anything else that is not a skylane.flightlog/1 file is one line, exit 2.
    """
    from onboard.flightlog.reader import read_flight_log
    from onboard.flightlog.summary import format_summary, summarise

    summary = summarise(read_flight_log(files))
    click.echo(format_summary(summary))
    if plot_path is not None:
        plot(summary, Path(plot_path))
        click.echo(f"plot: {plot_path}")


def plot(summary: Any, out: Path) -> None:
    """Four panels against time: speeds, course errors, |u|, phase (failsafes marked)."""
    try:
        import matplotlib
    except ImportError:
        raise CommandError(
            "--plot needs matplotlib (pip install 'skylane[sim]', or matplotlib)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = summary.series
    t0 = summary.t0_s
    t = [x - t0 for x in s["t"]]
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    ax = axes[0]
    ax.plot(t, _nan(s["speed"]), label="speed (|p| on the link, else ground)", lw=1)
    ax.plot(t, _nan(s["v_hat"]), label="|v_hat|", lw=1, ls="--")
    ax.plot(t, _nan(s["speed_set"]), label="speed setpoint", lw=0.8, alpha=0.8)
    ax.set_ylabel("m/s")
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    ax.plot(t, _nan(s["course_err"]), label="course from v_hat", lw=1)
    ax.plot(t, _nan(s["course_err_set"]), label="ground course - setpoint", lw=0.8, alpha=0.8)
    ax.set_ylabel("deg")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    ax.plot(t, _nan(s["u"]), label="APF acceleration |u|", lw=1)
    ax.set_ylabel("m/s^2")
    ax.legend(loc="best", fontsize=8)
    ax = axes[3]
    order = ["WAITING", "ENTERING", "FOLLOWING", "TRANSITION", "EXITED", "FAILSAFE"]
    levels = {p: i for i, p in enumerate(order)}
    first = summary.phases[0][1] if summary.phases else (s["phase"] or ["WAITING"])[0]
    times = [0.0] + [p[0] - t0 for p in summary.phases] + [summary.t1_s - t0]
    phases = [first] + [p[2] for p in summary.phases]
    ax.step(times, [levels.get(p, -1) for p in [*phases, phases[-1]]], where="post", lw=1)
    ax.set_yticks(range(len(order)), order, fontsize=8)
    ax.set_xlabel(f"s since {summary.header.get('flight')} started logging")
    for f in summary.failsafes:
        for a in axes:
            a.axvline(f["t"] - t0, color="red", lw=0.8, ls=":")
    fig.suptitle(f"flight {summary.header.get('flight')} ({summary.header.get('vehicle')})")
    fig.tight_layout()
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise CommandError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def _nan(values: list[Any]) -> list[float]:
    return [float("nan") if v is None else float(v) for v in values]
