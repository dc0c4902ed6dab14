"""Benchmark: messages/s through bus + recorder, against the raw mcap Writer in the same run.

Targets (issue: Foundation): ≥ 50,000 msgs/s of a typical 200-byte state message,
overhead ≤ 2× the raw writer, zero drops at 2,000 msgs/s sustained for 60 s.

    python tools/bench/recorder.py [--messages N] [--sustain-s S]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from mcap.writer import CompressionType, Writer

from pipebotd.bus import Bus, Message
from pipebotd.config.models import Recorder as RecorderConfig
from pipebotd.recorder import Recorder, schema_info


class BaseTelemetry(Message):
    """A typical ~200-byte state message."""

    t_mono_ns: int
    seq: int
    speed_m_s: float
    steering_rad: float
    position_p: tuple[float, float, float]
    servo_status: str
    supply_v: float
    at_array_end: bool


def make(i: int) -> BaseTelemetry:
    return BaseTelemetry(
        t_mono_ns=time.monotonic_ns(),
        seq=i,
        speed_m_s=0.1234567 + i * 1e-6,
        steering_rad=-0.0523598,
        position_p=(1.23456789, -0.01234567, 0.0),
        servo_status="ok:in_position",
        supply_v=11.87654,
        at_array_end=False,
    )


def raw_writer(n: int, msgs: list[BaseTelemetry]) -> float:
    info = schema_info(BaseTelemetry)
    buf = io.BytesIO()
    t0 = time.perf_counter()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start()
    sid = w.register_schema(info.name, "jsonschema", info.data)
    cid = w.register_channel("base/telemetry", "json", sid)
    for i in range(n):
        m = msgs[i]
        t = time.time_ns()
        w.add_message(cid, t, m.model_dump_json().encode(), t, sequence=i)
    w.finish()
    return n / (time.perf_counter() - t0)


def through_bus(n: int, msgs: list[BaseTelemetry], directory: Path) -> tuple[float, int]:
    bus = Bus()
    rec = Recorder(
        RecorderConfig(directory=directory, queue_size=max(200_000, n + 10)), name="bench"
    )
    rec.start()
    bus.add_listener(rec.listener)
    t0 = time.perf_counter()
    for i in range(n):
        bus.publish("base/telemetry", msgs[i])
    stats = rec.stop(timeout_s=120)
    rate = n / (time.perf_counter() - t0)
    return rate, stats.dropped


async def sustained(rate_hz: float, seconds: float, directory: Path) -> tuple[int, int, int]:
    bus = Bus()
    rec = Recorder(RecorderConfig(directory=directory), name="sustained")
    rec.start()
    bus.add_listener(rec.listener)
    loop = asyncio.get_running_loop()
    batch = 20  # publish in 100 Hz batches of 20
    period = batch / rate_hz
    t_end = loop.time() + seconds
    next_t = loop.time()
    sent = 0
    while loop.time() < t_end:
        for _ in range(batch):
            bus.publish("base/telemetry", make(sent))
            sent += 1
        next_t += period
        await asyncio.sleep(max(0.0, next_t - loop.time()))
    stats = await asyncio.to_thread(rec.stop)
    return sent, stats.written, stats.dropped + bus.total_drops


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--messages", type=int, default=200_000)
    p.add_argument("--sustain-s", type=float, default=60.0)
    args = p.parse_args()
    n = args.messages
    msgs = [make(i) for i in range(n)]
    size = len(msgs[0].model_dump_json())
    with tempfile.TemporaryDirectory() as d:
        raw = raw_writer(n, msgs)
        ours, dropped = through_bus(n, msgs, Path(d))
        print(f"message size: {size} bytes of JSON")
        print(f"raw mcap Writer (serialise + add_message): {raw:10,.0f} msgs/s")
        print(f"bus + recorder (publish → thread → file):  {ours:10,.0f} msgs/s  dropped {dropped}")
        print(
            f"overhead: {raw / ours:.2f}× the raw writer (target ≤ 2×); "
            f"target ≥ 50,000 msgs/s: {'met' if ours >= 50_000 else 'NOT met'}"
        )
        sent, written, drops = asyncio.run(sustained(2000.0, args.sustain_s, Path(d)))
        print(
            f"sustained 2,000 msgs/s for {args.sustain_s:.0f} s: sent {sent}, written {written}, "
            f"dropped {drops} (target 0)"
        )


if __name__ == "__main__":
    main()
