"""``skylane replay RUN_DIR --web PORT``: a finished demo run's picture in the web map, with
play/pause, speed and a time slider (the frames the run's ground recorded, see
:mod:`ground.web.recording`)."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

import click

from ground.web.address import WebAddress
from skylane.commands.web import serving, web_options


class _Recorded:
    """The web server's source for a replay: the recorded scene (frames go all at once)."""

    def __init__(self, scene: dict[str, Any], frames: list[dict[str, Any]]) -> None:
        self._scene, self._frames = scene, frames

    def scene(self) -> dict[str, Any]:
        return self._scene

    def frame(self) -> dict[str, Any]:
        return self._frames[-1]


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("run_dir", metavar="RUN_DIR",
                type=click.Path(exists=True, file_okay=False, path_type=Path))  # fmt: skip
@web_options("the recorded run", required=False)
@click.option("--judge", is_flag=True,
              help="Instead of serving the page: run today's ground monitor over the states the "
                   "run's ground received (ground-states.jsonl), every vehicle taken as admitted, "
                   "and print the alerts it raises, one a line, then a count by kind.")  # fmt: skip
def replay(
    run_dir: Path,
    web: WebAddress | None,
    web_token: str | None,
    web_rate_hz: float,
    tiles: str | None,
    judge: bool,
) -> None:
    """Replay a finished `skylane demo` run in the web map: RUN_DIR is the demo's --out (or
    its run/ folder), which holds the picture its ground recorded at 5 Hz (web-scene.json,
    web-frames.jsonl). The page has play/pause, a speed choice and a time slider in the
    run's simulated seconds. With --judge, judge the run's recorded states again instead
    (for a run recorded before a change of the monitor).

    Stop it with Ctrl-C (SIGINT) or SIGTERM.
    """
    if judge:
        _judge(run_dir)
        return
    if web is None:
        raise click.UsageError("give --web [HOST:]PORT to serve the run, or --judge")
    from ground.web.recording import load_recording

    scene, frames = load_recording(run_dir)
    if tiles is not None:
        scene["tiles"] = tiles
    body = json.dumps(frames, separators=(",", ":")).encode()
    t0 = scene.get("epoch_unix_s", frames[0]["t_unix_s"])
    span = frames[-1]["t_unix_s"] - t0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with serving(_Recorded(scene, frames), web, token=web_token, rate_hz=web_rate_hz,
                 who="skylane replay", recording=lambda: body):  # fmt: skip
        click.echo(
            f"skylane replay: {scene.get('network')}: {len(frames)} frames over {span:.0f} s "
            f"of the run ({len(body) / 1e6:.1f} MB); Ctrl-C to stop",
            err=True,
        )
        stop.wait()
    click.echo("skylane replay: stopped", err=True)


def _judge(run_dir: Path) -> None:
    from skylane.demo.rejudge import rejudge

    j = rejudge(run_dir)
    for a in j.alerts:
        click.echo(f"{a.t_unix_s:.1f} {a.kind} {a.vehicle} {a.link}: {a.reason}")
    counts = ", ".join(f"{k} {v}" for k, v in sorted(j.counts().items())) or "none"
    click.echo(f"skylane replay --judge: {j.states} states over {j.span_s:.0f} s; alerts: {counts}")
