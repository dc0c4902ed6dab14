"""Benchmark: an operator `status` round trip over the Unix socket, against a raw echo.

The baseline is a bare asyncio Unix-socket server that echoes one line; the
operator server parses the JSON request, asks the handler (the real task
manager's status), records request and reply, and encodes the answer.
Run from the repo root: python tools/bench/operator_socket.py
"""

from __future__ import annotations

import asyncio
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

        async with OperatorServer(Path(d) / "op.sock", Handler(), record) as server:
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


if __name__ == "__main__":
    asyncio.run(main())
