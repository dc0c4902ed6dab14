"""MAVSDK's blocking calls on threads of their own: a dead link can neither exhaust the
default executor nor hang shutdown."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from drivers.autopilot.blocking import BlockingCalls, CallsExhausted
from tests.conftest import ROOT


async def test_a_call_that_never_returns_times_out_and_the_next_ones_still_run() -> None:
    calls = BlockingCalls(max_threads=2)
    release = threading.Event()
    t0 = time.monotonic()
    with pytest.raises(TimeoutError):
        await calls.call(release.wait, timeout_s=0.2)
    assert 0.2 <= time.monotonic() - t0 < 1.0
    assert calls.blocked == 1 and calls.timeouts == 1
    assert await calls.call(lambda: 41 + 1, timeout_s=1.0) == 42
    with pytest.raises(ZeroDivisionError):
        await calls.call(lambda: 1 / 0, timeout_s=1.0)
    release.set()
    deadline = time.monotonic() + 2.0
    while calls.blocked and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    assert calls.blocked == 0  # the late result was dropped, not delivered to anyone


async def test_blocked_threads_are_bounded_and_later_calls_refused_at_once() -> None:
    calls = BlockingCalls(max_threads=2)
    release = threading.Event()
    for _ in range(2):
        with pytest.raises(TimeoutError):
            await calls.call(release.wait, timeout_s=0.05)
    t0 = time.monotonic()
    with pytest.raises(CallsExhausted):
        await calls.call(lambda: None, timeout_s=5.0)
    assert time.monotonic() - t0 < 0.1 and calls.refused == 1
    # The default executor was never touched: asyncio.to_thread still works.
    assert await asyncio.wait_for(asyncio.to_thread(lambda: "free"), 1.0) == "free"
    release.set()


def test_a_call_stuck_for_ever_does_not_hang_asyncio_run_or_exit() -> None:
    code = textwrap.dedent(
        """
        import asyncio, threading
        from drivers.autopilot.blocking import BlockingCalls

        async def main():
            calls = BlockingCalls()
            try:
                await calls.call(threading.Event().wait, timeout_s=0.2)
            except TimeoutError:
                print("timed out", flush=True)

        asyncio.run(main())
        """
    )
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=20
    )
    assert out.returncode == 0 and out.stdout.strip() == "timed out", out.stderr
    assert time.monotonic() - t0 < 5.0
