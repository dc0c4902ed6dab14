"""Run ``pipebotd`` and time every event-loop callback: which ones take over 1 ms of CPU.

Issue 18 asks that nothing on the event loop takes more than 1 ms. This wraps
``asyncio.events.Handle._run`` (every callback, timer and task step the loop runs) with
two clocks: ``time.thread_time`` (CPU time of the loop's thread: what a slow core must
carry, and not inflated when a loaded machine takes the CPU away mid-callback) and
``time.perf_counter`` (wall time, for reference). A callback is named by what it runs:
a task step by its coroutine's qualified name, anything else by its function.

uvloop runs callbacks in C, out of this wrapper's reach, so the daemon runs on asyncio's
own loop here (same code; a little slower per callback than with uvloop: an upper bound).

    python tools/bench/slow_callbacks.py OUT.json -- --dry-run [pipebotd args]

Writes OUT.json (per callback name: count, total CPU, how many over 1 ms, max CPU and
wall) and prints those over 1 ms at exit. ``tools/bench/dry_run.py --slow-callbacks``
runs it for the paper dry-run.
"""

from __future__ import annotations

import asyncio
import atexit
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

LIMIT_S = 0.001


def callback_name(handle: asyncio.Handle) -> str:
    cb: Any = getattr(handle, "_callback", None)
    owner = getattr(cb, "__self__", None)
    if isinstance(owner, asyncio.Task):
        coro: Any = owner.get_coro()
        return f"task {getattr(coro, '__qualname__', repr(coro))}"
    func = getattr(cb, "__func__", cb)
    name = getattr(func, "__qualname__", None) or repr(func)
    module = getattr(func, "__module__", "") or ""
    return f"{module}.{name}" if module else name


class CallbackTimes:
    def __init__(self) -> None:
        self.stats: dict[str, list[float]] = {}
        """name → [count, total CPU s, over-limit count, max CPU s, max wall s]."""

    def record(self, name: str, cpu_s: float, wall_s: float) -> None:
        s = self.stats.get(name)
        if s is None:
            s = self.stats[name] = [0, 0.0, 0, 0.0, 0.0]
        s[0] += 1
        s[1] += cpu_s
        if cpu_s > LIMIT_S:
            s[2] += 1
        s[3] = max(s[3], cpu_s)
        s[4] = max(s[4], wall_s)

    def report(self, out: Path) -> None:
        rows = {
            name: {
                "count": int(s[0]),
                "cpu_total_s": s[1],
                "over_1ms": int(s[2]),
                "cpu_max_ms": s[3] * 1000,
                "wall_max_ms": s[4] * 1000,
            }
            for name, s in self.stats.items()
        }
        out.write_text(json.dumps(rows, indent=1, sort_keys=True))
        summarise(rows)


def summarise(rows: dict[str, dict[str, float]], top: int = 25) -> None:
    total = sum(r["count"] for r in rows.values())
    over = sum(r["over_1ms"] for r in rows.values())
    print(f"callbacks: {total}, over 1 ms of CPU: {over} ({over / max(total, 1) * 100:.3f} %)")
    slow = sorted((r for r in rows.items() if r[1]["over_1ms"]), key=lambda r: -r[1]["over_1ms"])
    print(f"  {'over 1 ms':>9} {'count':>8} {'max CPU ms':>10} {'max wall ms':>11}  callback")
    for name, r in slow[:top]:
        print(
            f"  {r['over_1ms']:9d} {r['count']:8d} {r['cpu_max_ms']:10.2f} "
            f"{r['wall_max_ms']:11.2f}  {name}"
        )


def install(times: CallbackTimes) -> None:
    original: Callable[[asyncio.Handle], None] = asyncio.events.Handle._run
    thread_time, perf_counter = time.thread_time, time.perf_counter

    def timed_run(self: asyncio.Handle) -> None:
        c0, w0 = thread_time(), perf_counter()
        try:
            original(self)
        finally:
            times.record(callback_name(self), thread_time() - c0, perf_counter() - w0)

    asyncio.events.Handle._run = timed_run  # type: ignore[method-assign]


def main() -> int:
    out, sep, *rest = sys.argv[1:]
    if sep != "--":
        raise SystemExit(__doc__)
    import pipebotd.app
    from pipebotd.cli import main as cli_main

    pipebotd.app.event_loop_factory = lambda: None  # asyncio's loop: its Handle._run is ours
    times = CallbackTimes()
    install(times)
    atexit.register(times.report, Path(out))
    return cli_main(rest)


if __name__ == "__main__":
    sys.exit(main())
