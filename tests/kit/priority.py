"""CPU priority of a child process and of its whole session, for tests that share two cores.

Linux groups the processes of one session into an autogroup (``sched_autogroup_enabled``, on
here) and shares the CPU fairly between autogroups first: a thread's nice value only ranks it
against the threads of its own autogroup (sched(7), "The autogroup feature"). A child started
with ``start_new_session=True`` is a session of its own, so ``os.nice`` in it changes nothing
against the other sessions; :func:`set_session_nice` sets the autogroup's nice as well, from
the parent, once the child runs.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def set_session_nice(pid: int, nice: int) -> None:
    """Nice ``pid``'s autogroup and ``pid`` itself (threads it starts later inherit it).

    Best effort: a negative nice needs root (CI runs as root), a kernel without autogroups has
    no ``/proc/PID/autogroup``, and a child that has already exited has neither.
    """
    with contextlib.suppress(OSError):
        Path(f"/proc/{pid}/autogroup").write_text(f"{nice}\n")
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, nice)
