"""Several ``skylane`` child processes in one test, each with its output lines kept.

:class:`Children` starts ``python -m skylane ARGS`` children (:data:`tests.kit.processes.SKYLANE`)
whose stdout and stderr are read line by line on threads into lists, so that a test waits
on a line (``child.wait_line(r"listening on (\\S+)")``: the router's endpoint, the ground's
web address) without blocking on a pipe, and shows what a child said when it fails. Leaving
the ``with`` block kills and reaps every child that still runs, in the reverse order of
their start.
"""

from __future__ import annotations

import re
import subprocess
import threading
from collections.abc import Callable
from typing import IO, Any

from tests.kit.processes import SKYLANE
from tests.kit.waiting import wait_for


class Child:
    """One child process; ``out`` and ``err`` are its stdout and stderr lines so far."""

    def __init__(self, name: str, proc: subprocess.Popen[str]) -> None:
        self.name = name
        self.proc = proc
        self.out: list[str] = []
        self.err: list[str] = []
        self._lock = threading.Lock()
        for stream, into in ((proc.stdout, self.out), (proc.stderr, self.err)):
            threading.Thread(target=self._read, args=(stream, into), daemon=True).start()

    def _read(self, stream: IO[str] | None, into: list[str]) -> None:
        assert stream is not None
        for line in stream:
            with self._lock:
                into.append(line.rstrip("\n"))

    def lines(self) -> list[str]:
        """stdout then stderr, as read so far."""
        with self._lock:
            return [*self.out, *self.err]

    def find(self, pattern: str) -> re.Match[str] | None:
        """The first line (stdout, then stderr) in which ``pattern`` is found."""
        rx = re.compile(pattern)
        return next((m for line in self.lines() if (m := rx.search(line))), None)

    def tail(self, n: int = 30) -> str:
        """The last ``n`` lines of each stream, for a failure message."""
        with self._lock:
            return (
                f"--- {self.name} (exit {self.proc.poll()}) stdout:\n" + "\n".join(self.out[-n:])
                + f"\n--- {self.name} stderr:\n" + "\n".join(self.err[-n:])
            )  # fmt: skip

    def wait_line(
        self, pattern: str, timeout_s: float = 30.0, also: Callable[[], str] | None = None
    ) -> re.Match[str]:
        """Wait for a line matching ``pattern``; fails at once if the child exits first."""

        def found() -> re.Match[str] | None:
            m = self.find(pattern)
            if m is None and self.proc.poll() is not None:
                m = self.find(pattern)  # the last lines may have come with the exit
                if m is None:
                    raise AssertionError(f"{self.name} exited before {pattern!r}\n{self.tail()}")
            return m

        def what() -> str:
            return f"{pattern!r} from {self.name}\n{self.tail()}" + (f"\n{also()}" if also else "")

        match: re.Match[str] = wait_for(found, timeout_s, what, poll_s=0.05)
        return match


class Children:
    """The children of one test (a context manager): :meth:`start` each, all killed at the end."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.env = env
        self.started: list[Child] = []

    def start(self, name: str, *args: str, **popen: Any) -> Child:
        """``python -m skylane ARGS`` as ``name``, its output read as text lines."""
        proc: subprocess.Popen[str] = subprocess.Popen(
            [*SKYLANE, *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=popen.pop("env", self.env),
            **popen,
        )
        child = Child(name, proc)
        self.started.append(child)
        return child

    def report(self) -> str:
        """Every child's last lines (for a failure message)."""
        return "\n".join(c.tail() for c in self.started)

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *_exc: object) -> None:
        for child in reversed(self.started):
            if child.proc.poll() is None:
                child.proc.kill()
        for child in self.started:
            child.proc.wait()
