"""``skylane demo``: the paper's experiment through the real ground, SITL and executors."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import click

from skylane.commands.options import CommandError, FaultFlags, fault_options


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--minutes", default=10.0, show_default=True, type=click.FloatRange(0.5, 600),
              help="Simulated minutes.")  # fmt: skip
@click.option("--speedup", default=None, type=click.FloatRange(0.1, 100),
              help="Simulated seconds per wall second (default 3 with the transports; "
              "ignored with --fast, which runs as fast as it can).")  # fmt: skip
@click.option("--out", "out", default="demo-out", show_default=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Directory for report.json, report.md and the plots.")  # fmt: skip
@click.option("--vehicles-per-period", "per_period", default=2, show_default=True,
              type=click.IntRange(1, 12), help="M: vehicles entering per period.")  # fmt: skip
@click.option("--period-s", default=20.0, show_default=True, type=click.FloatRange(5, 600),
              help="T: the entry period, seconds.")  # fmt: skip
@click.option("--fast", is_flag=True, help="Lockstep in one process, no sockets (same SITL, "
              "executor step functions and ground logic), for long runs.")  # fmt: skip
@click.option("--seed", default=0, show_default=True, type=int, help="Scenario seed.")
@click.option("--link", "link_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Link document (default examples/paper-link.json).")  # fmt: skip
@click.option("--hosts", default=2, show_default=True, type=click.IntRange(1, 16),
              help="Executor-host processes (each runs several executors).")  # fmt: skip
@click.option("--rogue-at-s", type=float, default=None,
              help="Also fly a never-admitted rogue across the link from this time.")  # fmt: skip
@click.option("--swap-at-s", type=float, default=None,
              help="Swap the protocol to v_hat = [15, 0, 0] at this simulated time.")  # fmt: skip
@click.option("--web", "web", metavar="[HOST:]PORT", default=None,
              help="Serve the ground's live picture on PORT (127.0.0.1 unless HOST is "
              "given; 0: a free port, printed), as `skylane ground --web` does; the token, "
              "if any, from $SKYLANE_WEB_TOKEN. The run folder keeps the picture for "
              "`skylane replay OUT`.")  # fmt: skip
@click.option("--router", is_flag=True,
              help="Run a `skylane router` process as the Zenoh hub that the ground, the "
              "executors and the rogue dial (as one region of docs/scaling.md); without it "
              "the ground's session is the hub.")  # fmt: skip
@click.option("--chaos", "chaos", multiple=True, metavar="PART@T[+DOWN]",
              help="kill -9 PART (ground, host<i>, router with --router) at simulated T s "
              "and start it again DOWN s later (default 5; repeatable): the report says "
              "what happened when (docs/reliability.md).")  # fmt: skip
@click.option("--wind", "wind", metavar="PEAK[@START-END]", default=None,
              help="Gusts on the SITL's physics: seeded 1-cosine gusts of up to PEAK m/s "
              "(random horizontal directions) between START and END simulated s (default "
              "the whole run), ramping in and out (sitl.wind), e.g. 2@60-300. "
              "--fast only.")  # fmt: skip
@click.option("--wind-ramp-s", type=click.FloatRange(min=0.0), default=None,
              help="How long the gusts take to build up to PEAK and to die down again, s "
              "(default a quarter of the --wind window each).")  # fmt: skip
@click.option("--admission", "admission", default="fixed", show_default=True,
              type=click.Choice(["fixed", "adaptive", "both"]),
              help="fixed: admit by the certified lambda and the requests' kappa; adaptive: "
              "also by the lambda and kappa the link's traffic shows (a high percentile "
              "over a sliding window, never looser than the certificate: "
              "docs/admission.md); both (--fast): the two runs of one seed into OUT/fixed "
              "and OUT/adaptive, side by side in OUT/comparison.md and "
              "OUT/adaptive-admission.png.")  # fmt: skip
@fault_options()
def demo(
    minutes: float,
    speedup: float | None,
    out: Path,
    per_period: int,
    period_s: float,
    fast: bool,
    seed: int,
    link_path: Path | None,
    hosts: int,
    rogue_at_s: float | None,
    swap_at_s: float | None,
    faults: FaultFlags,
    web: str | None = None,
    chaos: tuple[str, ...] = (),
    router: bool = False,
    wind: str | None = None,
    admission: str = "fixed",
    wind_ramp_s: float | None = None,
) -> None:
    """Fly the paper's experiment: groups of M fixed-wings admitted every T seconds into the
    link, through a ground station, a SITL and one executor per vehicle over Zenoh and
    MAVLink; then write the report and plots into OUT.

    Fault injection (--loss, --delay-ms, --jitter-ms, --duplicate, --reorder): a seeded model
    of a bad radio link on the MAVLink path (both directions of every vehicle's UDP socket
    in the SITL) and on the vehicle states each executor receives over Zenoh; delays are in
    simulated time. E.g. ``skylane demo --loss 0.2 --jitter-ms 50``."""
    from protocols import load_link
    from skylane.demo.orchestrator import run
    from skylane.demo.types import DEFAULT_LINK, DemoOptions

    fault_config = faults.config(default_seed=seed)
    if fault_config is not None and fast:
        raise CommandError(
            "--loss, --delay-ms, --jitter-ms, --duplicate and --reorder act on the transports "
            "(UDP and Zenoh); --fast has none"
        )
    link_path = link_path or DEFAULT_LINK
    load_link(link_path)  # a bad file is one clear error before anything starts
    opts = DemoOptions(
        minutes=minutes,
        speedup=speedup if speedup is not None else 3.0,
        out=out,
        per_period=per_period,
        period_s=period_s,
        fast=fast,
        seed=seed,
        hosts=hosts,
        link_path=link_path,
        rogue_at_s=rogue_at_s,
        swap_at_s=swap_at_s,
        faults=fault_config,
        web=None if web is None else _web_address(web),
        chaos=_chaos_steps(chaos, fast, router),
        router=_router(router, fast),
        wind=_wind(wind, fast, 60.0 * minutes, seed, wind_ramp_s),
        admission=admission,
    )
    if admission == "both":
        _both(opts, run)
        return
    try:
        report = _run_with_progress(opts, run)
    except RuntimeError as exc:
        raise CommandError(f"demo failed: {exc}") from None
    _summary(report, out)


def _both(opts: Any, run: Any) -> None:
    """``--admission both``: the fixed and the adaptive run of one scenario, compared."""
    import shlex
    import sys
    from dataclasses import replace

    from skylane.demo.admission_report import comparison_markdown, plot_comparison

    if not opts.fast:
        raise CommandError("--admission both compares two --fast runs: add --fast")
    reports = {}
    for mode in ("fixed", "adaptive"):
        try:
            reports[mode] = _run_with_progress(
                replace(opts, admission=mode, out=opts.out / mode), run
            )
        except RuntimeError as exc:
            raise CommandError(f"demo ({mode}) failed: {exc}") from None
        click.echo(f"{mode}: ", nl=False)
        _summary(reports[mode], opts.out / mode, strict=False)
    plot_comparison(reports["fixed"], reports["adaptive"], opts.out / "adaptive-admission.png")
    command = "skylane " + shlex.join(sys.argv[1:])
    text = comparison_markdown(reports["fixed"], reports["adaptive"], command)
    (opts.out / "comparison.md").write_text(text)
    click.echo(f"comparison: {opts.out / 'comparison.md'}")


def _summary(report: dict[str, Any], out: Path, *, strict: bool = True) -> None:
    """The run's one-line summary; a run with violations is an error when ``strict``."""
    ok = not report["violations"]

    def num(key: str, fmt: str = ".2f") -> str:
        value = report.get(key)
        return "-" if value is None else format(value, fmt)

    click.echo(
        f"{report['mode']}: {report['simulated_s']:.0f} s simulated in {report['wall_s']:.0f} s; "
        f"entered {report['entered']}, exited {report['exited']} "
        f"({report['rate_per_hour']:g}/h); min separation {num('min_separation_m')} m, "
        f"speed [{num('min_speed_mps')}, {num('max_speed_mps')}] m/s, "
        f"max H {num('max_hamiltonian', '.3g')} (c* {report['c_star']:.4g}); "
        f"{len(report['violations'])} violations, {len(report['alerts'])} alerts"
    )
    if report.get("faults"):
        click.echo(fault_line(report["faults"]))
    click.echo(f"report: {out / 'report.md'}")
    if not ok and strict:
        raise CommandError(f"{len(report['violations'])} C1-C3 violations (see {out}/report.md)")


def _chaos_steps(texts: tuple[str, ...], fast: bool, router: bool = False) -> tuple[Any, ...]:
    """``--chaos`` steps, each checked here (one clear line)."""
    from skylane.demo.chaos import parse_step

    if texts and fast:
        raise CommandError("--chaos kills processes; --fast runs in one")
    try:
        steps = tuple(parse_step(t) for t in texts)
    except ValueError as exc:
        raise CommandError(f"--chaos {exc}") from None
    if not router and any(s.part == "router" for s in steps):
        raise CommandError("--chaos router@...: there is a router only with --router")
    return steps


def _wind(
    text: str | None, fast: bool, duration_s: float, seed: int, ramp_s: float | None = None
) -> dict[str, Any] | None:
    """``--wind`` checked here (one clear line), as sitl.wind.GustConfig fields."""
    from dataclasses import asdict

    from sitl.wind import parse_gusts

    if text is None:
        if ramp_s is not None:
            raise CommandError("--wind-ramp-s shapes the --wind gusts: give --wind too")
        return None
    if not fast:
        raise CommandError("--wind acts on the lockstep SITL: use it with --fast")
    try:
        return asdict(parse_gusts(text, duration_s=duration_s, seed=seed, ramp_s=ramp_s))
    except ValueError as exc:
        raise CommandError(f"--wind {exc}") from None


def _router(router: bool, fast: bool) -> bool:
    if router and fast:
        raise CommandError("--router is a Zenoh process; --fast has no transports")
    return router


def _web_address(text: str) -> str:
    """``--web`` checked here (one clear line), passed on as HOST:PORT."""
    from ground.web.address import parse_web_address

    a = parse_web_address(text)
    if not a.loopback and not os.environ.get("SKYLANE_WEB_TOKEN"):
        click.echo(f"skylane demo: warning: the web map on {a.host} is reachable from other "
                   "machines and has no token ($SKYLANE_WEB_TOKEN)", err=True)  # fmt: skip
    return f"[{a.host}]:{a.port}" if ":" in a.host else f"{a.host}:{a.port}"


def fault_line(f: dict[str, Any]) -> str:
    """One line of what the fault injection did (see skylane.demo.report)."""
    parts = [f"faults ({f['config']}):"]
    for name, c in (("MAVLink from vehicles", f.get("mavlink_from_vehicles")),
                    ("MAVLink to vehicles", f.get("mavlink_to_vehicles")),
                    ("Zenoh states", f.get("zenoh_states"))):  # fmt: skip
        if c:
            parts.append(
                f"{name} {c['admitted']} in, {c['dropped']} dropped "
                f"({100 * c['loss_fraction']:.1f}%), {c['duplicated']} duplicated, "
                f"{c['reordered']} reordered, delay mean {c['delay_mean_ms']:.1f} "
                f"max {c['delay_max_ms']:.1f} ms;"
            )
    parts.append(f"{f.get('stale_states', 0)} stale states dropped, "
                 f"{f.get('held_steps', 0)} steps holding setpoints, "
                 f"{f.get('stream_requests', 0)} stream re-requests; "
                 f"{f.get('failsafes', 0)} failsafes")  # fmt: skip
    return " ".join(parts)


def _run_with_progress(opts: Any, run: Any) -> dict[str, Any]:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("sim {task.completed:.0f}/{task.total:.0f} s"),
        TextColumn("wall"),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(
            "fast" if opts.fast else "transports", total=60.0 * opts.minutes, info="starting"
        )

        def show(p: Any) -> None:
            bar.update(
                task,
                completed=min(p.sim_s, p.duration_s),
                info=f"entered {p.entered} exited {p.exited} inside {p.inside}"
                + (f" [red]violations {p.violations}" if p.violations else ""),
            )

        report = run(opts, show)
        bar.update(task, completed=60.0 * opts.minutes, info="report written")
    return dict(report)
