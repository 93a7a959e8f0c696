"""A run's picture on disk, for ``skylane replay``: ``web-scene.json`` and ``web-frames.jsonl``.

The demo's ground writes the same frames a live page is pushed (:mod:`ground.web.frame`),
one line per period of simulated time, into its run folder; :func:`load_recording` reads
them back (the page plays them with play/pause, speed and a time slider).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

from .address import WebError
from .picture import StationPicture

SCENE_FILE = "web-scene.json"
FRAMES_FILE = "web-frames.jsonl"
RECORD_PERIOD_S = 0.2  # 5 Hz, as the live page


class Recorder:
    """Appends a frame of ``picture`` every ``period_s`` of the run's time (a context manager).

    Parameters
    ----------
    run_dir : Path
    picture : StationPicture
    epoch_unix_s : float
        The run's time 0 (the replay's slider counts from it).
    append : bool
        Continue the frames already there (a ground restarted in the same run) instead of
        starting them afresh.
    """

    def __init__(
        self,
        run_dir: Path,
        picture: StationPicture,
        epoch_unix_s: float,
        period_s: float = RECORD_PERIOD_S,
        *,
        append: bool = False,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.picture = picture
        self.picture.extra["epoch_unix_s"] = epoch_unix_s
        self.period_s = period_s
        self._next_s = -1e300
        self._out: IO[str] | None = None
        self.frames = 0
        self.append = append

    def __enter__(self) -> Recorder:
        self.open()
        return self

    def open(self) -> None:
        """Start the files (``with Recorder(...)`` does it)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._out = (self.run_dir / FRAMES_FILE).open("a" if self.append else "w")
        self._write_scene()

    def _write_scene(self) -> None:
        scene = self.picture.scene()
        tmp = self.run_dir / (SCENE_FILE + ".tmp")
        tmp.write_text(json.dumps(scene, allow_nan=False))
        tmp.replace(self.run_dir / SCENE_FILE)

    def maybe(self, now_unix_s: float) -> None:
        """Record a frame if a period has passed since the last one."""
        if self._out is None or now_unix_s < self._next_s:
            return
        self._next_s = now_unix_s + self.period_s
        versions = dict(self.picture.scene_versions)
        self.picture.scene()
        if self.picture.scene_versions != versions:
            self._write_scene()  # a swap: the newest geometry
        frame = self.picture.frame()
        self._out.write(json.dumps(frame, separators=(",", ":"), allow_nan=False) + "\n")
        self._out.flush()  # whole lines on disk: a ground killed mid-run leaves a readable file
        self.frames += 1

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._out is not None:
            self._out.close()
            self._out = None


def find_run(path: Path) -> Path:
    """The folder holding the recording: ``path`` itself or its ``run/`` (a demo's --out).

    Raises
    ------
    WebError
        Neither holds one.
    """
    for d in (Path(path), Path(path) / "run"):
        if (d / SCENE_FILE).is_file() and (d / FRAMES_FILE).is_file():
            return d
    raise WebError(
        f"{path}: no recorded picture ({SCENE_FILE} and {FRAMES_FILE}, written by "
        "`skylane demo` into OUT/run/)"
    )


def load_recording(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(scene, frames) of the run at ``path`` (see :func:`find_run`); the scene says replay.

    Raises
    ------
    WebError
        No recording, or a line that is not a frame (its number named).
    """
    run = find_run(path)
    try:
        scene = json.loads((run / SCENE_FILE).read_text())
    except ValueError as exc:
        raise WebError(f"{run / SCENE_FILE}: not JSON ({exc})") from None
    frames = []
    with (run / FRAMES_FILE).open() as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                doc = json.loads(line)
            except ValueError:
                if n > 1 and not line.endswith("\n"):  # the run was cut mid-line
                    break
                raise WebError(f"{run / FRAMES_FILE}:{n}: not a JSON frame") from None
            if not isinstance(doc, dict) or "aircraft" not in doc:
                raise WebError(f"{run / FRAMES_FILE}:{n}: not a frame")
            frames.append(doc)
    if not frames:
        raise WebError(f"{run / FRAMES_FILE}: no frame recorded")
    scene["mode"] = "replay"
    return scene, frames
