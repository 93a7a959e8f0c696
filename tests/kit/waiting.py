"""Waiting on a condition in a test: poll it until it holds, or fail naming what was awaited.

Transport tests (design.md section 6) run short real-time exchanges and wait on conditions,
never on a bare sleep "to let things settle". Import as ``from tests.kit.waiting import
wait_for`` (``tests/`` is a namespace package; pyproject puts the repository on the path).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable, Generator
from typing import Any, TypeVar

T = TypeVar("T")

# what was awaited: a phrase, or a function that describes the state at the timeout
What = str | Callable[[], str]


def _polls(cond: Callable[[], Any], timeout_s: float, what: What) -> Generator[None, None, Any]:
    """Check ``cond`` once per step; return its first truthy value, or raise at the timeout.

    The one place of the rule, shared by :func:`wait_for` and :func:`async_wait_for`
    (which differ only in how they sleep between steps).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            said = what() if callable(what) else what
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {said}")
        yield


def wait_for(
    cond: Callable[[], Any],
    timeout_s: float = 10.0,
    what: What = "the condition",
    *,
    poll_s: float = 0.01,
) -> Any:
    """Poll ``cond`` every ``poll_s`` seconds until it returns a truthy value, and return it.

    Parameters
    ----------
    cond : callable
        Checked at once, then after every ``poll_s`` s (on the caller's thread).
    timeout_s : float
        Seconds of wall time before giving up.
    what : str or callable
        What is awaited, for the failure message (a callable is asked at the timeout, to
        describe the state then).
    poll_s : float
        Seconds between checks.

    Raises
    ------
    AssertionError
        ``cond`` stayed falsy for ``timeout_s`` s; the message names ``what``.
    """
    polls = _polls(cond, timeout_s, what)
    try:
        while True:
            next(polls)
            time.sleep(poll_s)
    except StopIteration as done:
        return done.value


async def async_wait_for(
    cond: Callable[[], Any],
    timeout_s: float = 10.0,
    what: What = "the condition",
    *,
    poll_s: float = 0.02,
) -> Any:
    """:func:`wait_for` inside an event loop: sleeps with ``asyncio.sleep`` so that the tasks
    that make ``cond`` true run meanwhile."""
    polls = _polls(cond, timeout_s, what)
    try:
        while True:
            next(polls)
            await asyncio.sleep(poll_s)
    except StopIteration as done:
        return done.value


async def first(stream: AsyncIterator[T], cond: Callable[[T], bool], timeout_s: float) -> T:
    """The first item of an async stream (a MAVSDK subscription) for which ``cond`` holds;
    TimeoutError after ``timeout_s``, AssertionError if the stream ends first."""

    async def scan() -> T:
        async for item in stream:
            if cond(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(scan(), timeout_s)
