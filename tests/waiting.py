"""Wait for a condition, not for a time: the one helper every test uses.

A fixed sleep "to let things happen" passes on an idle machine and fails on a busy
one; these poll the condition until it holds or a deadline passes, and then say
what did not happen. Deadlines are generous (a loaded CI machine is slow); a test
that is about timing itself (stay silent for 0.6 s, a servo's playtime) sleeps on
purpose and says so in a comment.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")

DEFAULT_TIMEOUT_S = 10.0
DEFAULT_INTERVAL_S = 0.01


class WaitTimeout(AssertionError):
    """The condition did not hold within the deadline (a test failure, not an error)."""


def _describe(message: str | Callable[[], str], timeout_s: float, last: object) -> str:
    text = message() if callable(message) else message
    return f"{text or 'condition'} not met within {timeout_s:g} s (last value {last!r})"


async def wait_until(
    predicate: Callable[[], T | Awaitable[T]],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    interval_s: float = DEFAULT_INTERVAL_S,
    message: str | Callable[[], str] = "",
) -> T:
    """Poll ``predicate`` (a function or a coroutine function) until it returns a truthy
    value, and return that value; raise :class:`WaitTimeout` after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        value = predicate()
        if isinstance(value, Awaitable):
            value = await value
        if value:
            return value  # type: ignore[return-value]
        if loop.time() >= deadline:
            raise WaitTimeout(_describe(message, timeout_s, value))
        await asyncio.sleep(interval_s)


def wait_until_sync(
    predicate: Callable[[], T],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    interval_s: float = DEFAULT_INTERVAL_S,
    message: str | Callable[[], str] = "",
) -> T:
    """:func:`wait_until` for code outside an event loop (subprocesses, threads, files)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise WaitTimeout(_describe(message, timeout_s, value))
        time.sleep(interval_s)
