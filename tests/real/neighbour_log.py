"""What an executor heard of the other vehicles, read from its ``-v`` log.

``skylane onboard`` logs every 5 s of its clock (onboard.runner.Runner.log_tally)::

    v1: neighbours heard: zenoh:v2 n=412 gap 0.31 s age 0.05 s missing 0/50 steps, ...;
    steps up to 0.04 s apart

(one line). ``n`` counts the sightings so far; since the line before, ``gap`` is the longest
time between two and ``missing`` the steps at which the neighbour was not in the executor's
table (and so not in its potential field); ``age`` is the time since the last sighting
(executor seconds); the steps' spacing is in wall seconds (a stall of the executor itself).
A flight asserts with :func:`check_heard` that every executor heard every other vehicle
while it flew the link and had it in its table at most of its steps (a neighbour it never
or seldom saw is the failure this guards against); the timings are printed, not judged.
"""

from __future__ import annotations

import math
import re

_HEARD = re.compile(r"(\w+):(\S+) n=(\d+) gap ([\d.]+) s age ([\d.]+) s missing (\d+)/(\d+) steps")
_STEPS = re.compile(r"steps up to ([\d.]+) s apart")
#: the least share of an executor's steps (while FOLLOWING) with a neighbour in its table
MIN_SEEN_SHARE = 0.5


def neighbours_heard(log: str, name: str) -> list[dict[str, tuple[int, float, float, int, int]]]:
    """The ``neighbours heard`` lines of executor ``name`` from its first FOLLOWING on: per
    line, ``source:id`` -> (sightings so far, longest gap, age, missing steps, steps)."""
    lines = log.splitlines()
    start = next((k for k, x in enumerate(lines) if f"{name}: FOLLOWING" in x), len(lines))
    return [
        {
            f"{m[0]}:{m[1]}": (int(m[2]), float(m[3]), float(m[4]), int(m[5]), int(m[6]))
            for m in _HEARD.findall(x)
        }
        for x in lines[start:]
        if f"{name}: neighbours heard:" in x
    ]


def check_heard(
    logs: dict[str, str],
    source: str = "zenoh",
    in_range: dict[str, dict[str, bool]] | None = None,
) -> dict[str, dict[str, float]]:
    """Assert that every executor (``logs``: name -> its log so far) heard every other one over
    ``source`` while FOLLOWING and had it in its neighbour table at MIN_SEEN_SHARE of its steps
    or more. Returns per vehicle the least count, the least share of steps with each
    neighbour in the table, the longest gap and the largest last age heard (executor s), and
    the longest time between two of its steps (wall s).

    ``in_range`` (name -> other -> always in range): with neighbourhood keys (issue 16) an
    executor subscribes only to the cells within its radius R, so only the others that came
    within R are asked for: heard, and in the table at MIN_SEEN_SHARE of the steps if they
    stayed within R all along. None: every other one, always (all within R)."""
    out: dict[str, dict[str, float]] = {}
    problems = []
    for name, log in logs.items():
        lines = neighbours_heard(log, name)
        near = in_range.get(name, {}) if in_range is not None else {n: True for n in logs}
        others = [f"{source}:{n}" for n in logs if n != name and n in near]
        if not others:
            continue
        last: dict[str, tuple[int, float, float, int, int]] = {}
        for line in lines:  # each neighbour's latest tally (one out of range drops out)
            last.update(line)
        missing = [k for k in others if k not in last]
        if missing:
            problems.append(f"{name} never heard {missing} while FOLLOWING ({len(lines)} lines)")
            continue
        seen = {}
        for k in (k for k in others if near[k.split(":", 1)[1]]):
            steps = sum(line[k][4] for line in lines if k in line)
            absent = sum(line[k][3] for line in lines if k in line)
            seen[k] = 1.0 - absent / steps if steps else 0.0
        gaps = {k: max(line[k][1] for line in lines if k in line) for k in others}
        step_gaps = [float(m) for x in log.splitlines() if "neighbours heard" in x
                     for m in _STEPS.findall(x)]  # fmt: skip
        out[name] = {
            "least_n": min(last[k][0] for k in others),
            "seen_share": round(min(seen.values(), default=math.nan), 3),
            "max_gap_s": max(gaps.values()),
            "age_s": max(last[k][2] for k in others),
            "max_step_gap_wall_s": max(step_gaps, default=math.nan),
        }
        if seen and min(seen.values()) < MIN_SEEN_SHARE:
            problems.append(f"{name} had its neighbours in its table at only {seen} of steps")
    print(f"neighbours heard: {out}")
    assert not problems, "; ".join(problems)
    return out
