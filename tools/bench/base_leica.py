"""Benchmark: total-station fix latency and poll rate, rolling-base command round trips.

Everything runs over real ptys at 115200 baud against the emulators, on one event loop,
as in the daemon. The baseline, measured in the same run, is a raw pty echo round trip
through the same SerialLink transport with a frame of the same size. A pty does not
pace bytes at the baud rate; the wire-time bound at 115200 baud is printed beside the
measured rate.

    python tools/bench/base_leica.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from drivers.common.emulator import ByteEmulator  # noqa: E402
from drivers.common.transport import SerialLink  # noqa: E402
from drivers.leica.client import TotalStationClient, TotalStationFix  # noqa: E402
from drivers.leica.codec import Coordinate, GeoComReply, GeoComRequest, Rpc  # noqa: E402
from drivers.leica.emulator import StationModel, TotalStationEmulator  # noqa: E402
from drivers.rolling_base.client import RollingBaseClient, RollingBaseTelemetry  # noqa: E402
from drivers.rolling_base.codec import Drive, Frame  # noqa: E402
from drivers.rolling_base.emulator import RollingBaseEmulator  # noqa: E402
from pipebotd.config import load_scenario  # noqa: E402
from pipebotd.hil.pty import PtyPort  # noqa: E402
from pipebotd.hil.world import World  # noqa: E402

BAUD = 115200


class Echo(ByteEmulator):
    def feed(self, data: bytes) -> None:
        self.send(data)


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def line(name: str, xs_us: list[float], base_us: float | None = None) -> str:
    med = statistics.median(xs_us)
    out = f"  {name:<44} median {med:8.1f} µs  p95 {pct(xs_us, 0.95):8.1f} µs  n={len(xs_us)}"
    if base_us:
        out += f"  ×{med / base_us:5.2f} baseline"
    return out


async def echo_baseline(d: Path, size: int, n: int) -> list[float]:
    port = PtyPort(f"echo{size}", Echo(), d, BAUD)
    port.open()
    got = asyncio.Event()
    buf = bytearray()

    def on_data(b: bytes) -> None:
        buf.extend(b)
        if len(buf) >= size:
            got.set()

    link = SerialLink("echo", port.path, BAUD, on_data)
    await link.open()
    out: list[float] = []
    payload = bytes(range(65, 65 + 26)) * (size // 26 + 1)
    for _ in range(n):
        buf.clear()
        got.clear()
        t0 = time.perf_counter_ns()
        link.write(payload[:size])
        async with asyncio.timeout(1):
            await got.wait()
        out.append((time.perf_counter_ns() - t0) / 1000)
    await link.close()
    await asyncio.sleep(0.01)
    port.close()
    return out


async def leica(
    d: Path, world: World, seconds: float, poll_hz: float
) -> tuple[list[float], float, int]:
    s = world.scenario.total_station_e
    emu = TotalStationEmulator(world, model=StationModel(station_e=(s[0], s[1], s[2])))
    port = PtyPort(f"ts{int(poll_hz)}", emu, d, BAUD)
    port.open()
    latencies: list[float] = []
    fixes: list[TotalStationFix] = []

    def publish(topic: str, msg: object) -> None:
        if isinstance(msg, TotalStationFix):
            latencies.append((time.monotonic_ns() - msg.t_rx_mono_ns) / 1000)
            fixes.append(msg)

    client = TotalStationClient(
        port.path, BAUD, publish, poll_hz=poll_hz, station_e=(s[0], s[1], s[2])
    )
    client.set_attitude(0.0, 0.0, 0.0)
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(emu.run()), tg.create_task(client.run())]
        await client.wait_tracking(5)
        n0, t0 = len(fixes), time.monotonic()
        await asyncio.sleep(seconds)
        rate = (len(fixes) - n0) / (time.monotonic() - t0)
        good = sum(f.quality == "good" for f in fixes[n0:])
        for t in tasks:
            t.cancel()
    emu.cancel_pending()
    port.close()
    return latencies[n0:], rate, good


async def base(d: Path, world: World, n: int) -> tuple[list[float], list[float]]:
    emu = RollingBaseEmulator(world, step_physics=True)
    port = PtyPort("rolling-base", emu, d, BAUD)
    port.open()
    waiting: dict[int, tuple[int, asyncio.Future[int]]] = {}

    def publish(topic: str, msg: object) -> None:
        if isinstance(msg, RollingBaseTelemetry):
            w = waiting.pop(msg.last_cmd_seq, None)
            if w is not None and not w[1].done():
                w[1].set_result(msg.t_rx_mono_ns)

    client = RollingBaseClient(port.path, BAUD, publish)
    acks: list[float] = []
    trips: list[float] = []
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(emu.run()), tg.create_task(client.run())]
        await client.wait_connected(5)
        await client.enable()
        loop = asyncio.get_running_loop()
        for i in range(n):
            fut: asyncio.Future[int] = loop.create_future()
            seq = (client._seq + 1) & 0xFF
            waiting[seq] = (0, fut)
            t0 = time.monotonic_ns()
            await client.command(0.05 if i % 2 else -0.05, 0.0)
            acks.append((time.monotonic_ns() - t0) / 1000)
            async with asyncio.timeout(1):
                t_tel = await fut
            trips.append((t_tel - t0) / 1000)
            await asyncio.sleep(0.013)  # de-phase from the 50 Hz telemetry
        for t in tasks:
            t.cancel()
    emu.cancel_pending()
    port.close()
    return acks, trips


def wire_us(nbytes: int) -> float:
    return nbytes * 10 / BAUD * 1e6


async def main(seconds: float) -> None:
    world = World(load_scenario(ROOT / "config/scenarios/paper-two-arrays.toml"))
    world.vehicle.contact = "air"
    req = GeoComRequest(Rpc.TMC_GetCoordinate, ("100", "1"), 1234).to_bytes()
    rep = GeoComReply(
        0,
        Coordinate(
            -3.000266, 20.00035, -1.480249, 123456, -3.000266, 20.00035, -1.480249, 123456
        ).values(),
        1234,
    ).to_bytes()
    drive = Frame(1, Drive(100, 0)).to_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        echo_geo = await echo_baseline(d, len(req), 300)
        echo_base = await echo_baseline(d, len(drive), 300)
        lat50, rate50, good50 = await leica(d, world, seconds, 50.0)
        _, rate_max, _ = await leica(d, world, seconds, 2000.0)
        acks, trips = await base(d, world, 150)
    b_geo = statistics.median(echo_geo)
    b_base = statistics.median(echo_base)
    print(f"base_leica benchmark — ptys, {BAUD} baud, emulators in the same loop")
    print("baseline (same run): raw pty echo round trip through SerialLink")
    print(line(f"echo {len(req)} B (GeoCOM request size)", echo_geo))
    print(line(f"echo {len(drive)} B (DRIVE frame size)", echo_base))
    print("total station")
    print(line("fix latency: reply received → fix published", lat50, b_geo))
    print(f"  poll rate at poll_hz=50: {rate50:6.1f} Hz reached ({good50} good fixes)")
    period_us = 1e6 / rate_max
    print(
        f"  poll rate unthrottled:   {rate_max:6.1f} Hz reached  "
        f"(exchange period {period_us:.0f} µs = ×{period_us / b_geo:.1f} echo baseline)"
    )
    exch = len(req) + len(rep)
    print(
        f"  wire-time bound at {BAUD} baud: {exch} B per exchange → {1e6 / wire_us(exch):5.1f} Hz"
    )
    print("rolling base")
    print(line("command → ACK round trip", acks, b_base))
    print(line("command → telemetry echoing its seq (50 Hz)", trips, b_base))
    print(f"  wire time DRIVE+ACK at {BAUD} baud: {wire_us(len(drive) + 9):.0f} µs")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3.0)
    asyncio.run(main(p.parse_args().seconds))
