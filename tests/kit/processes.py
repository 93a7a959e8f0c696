"""The ``skylane`` command line as a child process, in a test: started, stopped, never left.

``with skylane_process("ground", "--network", path, stderr=PIPE) as proc:`` runs
``python -m skylane ...`` with this interpreter; :func:`stop` sends SIGTERM (what Ctrl-C or a
service manager sends) and returns the exit status; leaving the block kills and reaps a child
that still runs, whatever the test did.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

SKYLANE = (sys.executable, "-m", "skylane")


@contextlib.contextmanager
def skylane_process(*args: str, **popen: Any) -> Iterator[subprocess.Popen[Any]]:
    """``python -m skylane ARGS`` as a child (``popen``: :class:`subprocess.Popen`'s options).

    Yields the process; on the way out, kills and reaps it if it still runs.
    """
    proc: subprocess.Popen[Any] = subprocess.Popen([*SKYLANE, *args], **popen)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def stop(proc: subprocess.Popen[Any], timeout_s: float = 15.0) -> int:
    """SIGTERM to ``proc``, then its exit status (within ``timeout_s`` seconds)."""
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=timeout_s)
