"""Benchmark: an operator `status` round trip over the Unix socket, against a raw echo;
and how long pipelining clients stall the event loop.

The baseline is a bare asyncio Unix-socket server that echoes one line; the
operator server parses the JSON request, asks the handler (the real task
manager's status), records request and reply, and encodes the answer.

Loop stall: while one (then eight) clients each write 3000 ``status`` lines at
once, a ticker task on the server's loop wakes every 1 ms; its largest gap is the
longest stretch the loop was held (the daemon's 50 Hz control loops and failsafe
monitor wait that long). Against the same ticker on an idle loop (baseline), and
with the rate limit out of the way (``rate_hz`` huge) to show the yield alone.
Also: how long an ``abort`` from another client takes to be answered meanwhile.
Run from the repo root: python tools/bench/operator_socket.py
"""

from __future__ import annotations

import asyncio
import inspect
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from mission_plans import inspection_plan  # noqa: E402

from pipebotd.mission import task_manager as tm  # noqa: E402
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus  # noqa: E402
from pipebotd.operator.server import OperatorServer  # noqa: E402
from pipebotd.operator.status import mission_status  # noqa: E402

N = 2000


class Handler:
    def __init__(self) -> None:
        cfg = tm.TaskConfig()
        self.state, _ = tm.step(
            tm.initial_state(tm.build_phases(inspection_plan(2), cfg), cfg), tm.Start()
        )

    async def status(self) -> OperatorStatus:
        return mission_status(
            self.state, position_e=(1.0, 2.0, 3.0), fix_quality="fine", battery_fraction=0.8
        )

    async def pause(self) -> str:
        return "ok"

    resume = abort = return_home = pause

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        return "ok"


async def round_trips(path: Path, line: bytes) -> list[float]:
    reader, writer = await asyncio.open_unix_connection(str(path))
    times = []
    for _ in range(N):
        t0 = time.perf_counter()
        writer.write(line)
        await reader.readline()
        times.append(time.perf_counter() - t0)
    writer.close()
    await writer.wait_closed()
    return times


async def main() -> None:
    with tempfile.TemporaryDirectory(prefix="opbench") as d:
        echo_path = Path(d) / "echo.sock"

        async def echo(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            while line := await reader.readline():
                writer.write(line)
                await writer.drain()
            writer.close()

        echo_server = await asyncio.start_unix_server(echo, path=str(echo_path))
        base = await round_trips(echo_path, b'{"request":"status"}\n')
        echo_server.close()
        await echo_server.wait_closed()

        records = 0

        def record(topic: str, msg: object) -> None:
            nonlocal records
            records += 1

        unlimited: dict[str, object] = (
            {"rate_hz": 1e9, "burst": 1_000_000_000}
            if "rate_hz" in inspect.signature(OperatorServer).parameters
            else {}
        )
        async with OperatorServer(Path(d) / "op.sock", Handler(), record, **unlimited) as server:
            op = await round_trips(server.path, b'{"request":"status"}\n')
        assert records == 2 * N

    def fmt(ts: list[float]) -> str:
        q = statistics.quantiles(ts, n=100)
        return f"p50 {q[49] * 1e6:6.0f} µs  p99 {q[98] * 1e6:6.0f} µs"

    print(f"raw echo        : {fmt(base)}")
    print(f"operator status : {fmt(op)}")
    print(
        f"ratio (p50)     : {statistics.median(op) / statistics.median(base):.1f}x "
        f"over {N} round trips"
    )
    await stalls()


FLOOD = 3000


async def ticker(stop: asyncio.Event, gaps: list[float]) -> None:
    t = time.perf_counter()
    while not stop.is_set():
        await asyncio.sleep(0.001)
        now = time.perf_counter()
        gaps.append(now - t)
        t = now


async def flood(path: Path, n: int) -> int:
    """Write n status lines at once, read every reply; the count of ok replies."""
    reader, writer = await asyncio.open_unix_connection(str(path), limit=1 << 20)
    writer.write(b'{"request":"status"}\n' * n)
    ok = 0
    try:
        for _ in range(n):
            line = await reader.readline()
            if not line:
                break  # hung up on (flooding)
            ok += b'"ok":true' in line
        writer.close()
        await writer.wait_closed()
    except ConnectionError:
        pass
    return ok


async def abort_latency(path: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    reader, writer = await asyncio.open_unix_connection(str(path))
    writer.write(b'{"request":"abort"}\n')
    reply = await reader.readline()
    writer.close()
    await writer.wait_closed()
    return time.perf_counter() - t0, "answered" if b'"ok":true' in reply else "REFUSED"


async def stall_case(path: Path, clients: int) -> tuple[float, float, int, tuple[float, str]]:
    """(max loop gap, p99 gap, ok replies, abort latency) with ``clients`` flooding."""
    stop = asyncio.Event()
    gaps: list[float] = []
    tick = asyncio.create_task(ticker(stop, gaps))
    t0 = time.perf_counter()
    floods = [asyncio.create_task(flood(path, FLOOD)) for _ in range(clients)]
    await asyncio.sleep(0.01)
    abort_s = await abort_latency(path)
    oks = await asyncio.gather(*floods)
    wall = time.perf_counter() - t0
    stop.set()
    await tick
    q = statistics.quantiles(gaps, n=100) if len(gaps) > 1 else [gaps[0]] * 99
    del wall
    return max(gaps), q[98], sum(oks), abort_s


async def stalls() -> None:
    # Each case leaves the mission aborted: abort is answered, not refused (it is idempotent).
    params = inspect.signature(OperatorServer).parameters
    print(f"\n-- loop stall while clients pipeline {FLOOD} status requests each --")
    stop = asyncio.Event()
    gaps: list[float] = []
    tick = asyncio.create_task(ticker(stop, gaps))
    await asyncio.sleep(1.0)
    stop.set()
    await tick
    idle_max = max(gaps)
    idle_p99 = statistics.quantiles(gaps, n=100)[98]
    print(
        f"baseline idle loop, 1 ms ticker: max gap {idle_max * 1e3:7.1f} ms "
        f"(p99 {idle_p99 * 1e3:5.1f} ms); noisy on a shared machine"
    )
    variants: list[tuple[str, dict[str, object]]] = [("server defaults", {})]
    if "rate_hz" in params:
        variants.append(("no rate limit (yield only)", {"rate_hz": 1e9, "burst": 1_000_000_000}))
    for label, kw in variants:
        for clients in (1, 8):
            with tempfile.TemporaryDirectory(prefix="opbench") as d:
                async with OperatorServer(
                    Path(d) / "op.sock", Handler(), lambda t, m: None, **kw
                ) as server:
                    mx, p99, ok, abort_s = await stall_case(server.path, clients)
            print(
                f"{label:<27} {clients} client(s): loop max gap {mx * 1e3:7.1f} ms "
                f"(p99 {p99 * 1e3:5.1f} ms, {mx / idle_max:5.1f}x idle), "
                f"{ok} ok of {clients * FLOOD}, abort {abort_s[1]} in {abort_s[0] * 1e3:6.1f} ms"
            )


if __name__ == "__main__":
    asyncio.run(main())
