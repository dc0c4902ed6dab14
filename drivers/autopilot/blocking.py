"""MAVSDK's blocking C calls on threads of their own, each awaited with a timeout.

mavsdk 4.x's asyncio wrappers run every blocking call of the C library (``hold``,
``arm``, ``set_rate_*``, ``offboard.start``, …) with ``run_in_executor(None, …)``:
on the default executor. A call whose link died never returns (its promise is
dropped with the ``Mavsdk`` instance), so on a dead link such calls pile up in the
default executor, starve ``asyncio.to_thread`` for everyone else, and hang
``asyncio.run``'s shutdown, which joins the default executor's threads without a
timeout (one test teardown waited 116 s on ``set_rate_landed_state``; a Ctrl-C'd
dry-run never exited, stuck in ``action.hold()``).

:class:`BlockingCalls` runs those same C calls on a few *daemon* threads of its own:

- every call is awaited under its own timeout; a call that times out is abandoned
  (its thread stays blocked in C; the result, if it ever comes, is dropped);
- at most ``max_threads`` calls are in C at once: beyond that a call fails at once
  with :class:`CallsExhausted` instead of queueing behind the blocked ones;
- daemon threads neither block interpreter exit nor ``asyncio.run``'s shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import queue
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def plugin_sync(plugin: Any) -> Any:
    """The blocking plugin behind a mavsdk 4.x asyncio wrapper (``XAsync._plugin``): its
    calls are the ones the wrapper would put on the default executor."""
    return plugin._plugin


def plugin_call(plugin: Any, name: str, *args: Any) -> Callable[[], Any]:
    """``plugin``'s blocking ``name(*args)``, bound now (the link may close before it runs)."""
    return functools.partial(getattr(plugin_sync(plugin), name), *args)


_Job = tuple[Callable[[], Any], asyncio.AbstractEventLoop, "asyncio.Future[Any]"]


class CallsExhausted(RuntimeError):
    """Every thread is blocked in an earlier call that never returned (a dead link)."""


class BlockingCalls:
    def __init__(self, max_threads: int = 4, name: str = "mavsdk-call") -> None:
        self.max_threads = max_threads
        self.name = name
        self._jobs: queue.SimpleQueue[_Job] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._threads = 0
        self._busy = 0
        self.timeouts = 0
        """Calls abandoned after their timeout (their thread may still be in C)."""
        self.refused = 0
        """Calls refused because every thread was blocked."""

    @property
    def blocked(self) -> int:
        """Calls in C right now (running or abandoned, not returned yet)."""
        return self._busy

    async def call(self, fn: Callable[[], T], timeout_s: float) -> T:
        """``fn()`` on one of the threads; TimeoutError after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[T] = loop.create_future()
        with self._lock:
            if self._busy >= self.max_threads:
                self.refused += 1
                raise CallsExhausted(
                    f"{self._busy} earlier MAVSDK call(s) still blocked (the link is dead?)"
                )
            self._busy += 1
            if self._threads < self._busy:
                self._threads += 1
                threading.Thread(
                    target=self._worker, name=f"{self.name}-{self._threads}", daemon=True
                ).start()
        self._jobs.put((fn, loop, fut))
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        except TimeoutError:
            self.timeouts += 1
            raise

    def _worker(self) -> None:
        while True:
            fn, loop, fut = self._jobs.get()
            result: Any = None
            error: BaseException | None = None
            try:
                result = fn()
            except BaseException as exc:  # handed to the awaiting task
                error = exc
            finally:
                with self._lock:
                    self._busy -= 1
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody waits
                loop.call_soon_threadsafe(_settle, fut, result, error)
            del fn, fut, result, error


def _settle(fut: asyncio.Future[Any], result: Any, error: BaseException | None) -> None:
    if fut.done():  # abandoned after its timeout
        return
    if error is not None:
        fut.set_exception(error)
    else:
        fut.set_result(result)
