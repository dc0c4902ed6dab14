"""Benchmark: the arm's 50 Hz HerkuleX cycle (one S_JOG to 3 servos + 3 position reads).

Runs the real client against the chain emulator over a real pty and prints:

* the bytes of one cycle and their wire time at 10 bits/byte (8N1), hence the
  bus utilisation of a 50 Hz cycle and the highest wire-limited cycle rate at
  115200 and 666,666 baud;
* the measured cycle time at 50 Hz (software: client + pty + emulator);
* the highest cycle rate reached back-to-back, per baud setting;
* a baseline measured in the same run: the same bytes exchanged by a bare
  pyserial-asyncio stream loop (no client), and the client's ratio to it.

A pty does not throttle to the baud rate: its bytes move as fast as the kernel
copies them, so the measured rates are software limits, not wire limits. The
wire-limited figures are computed from the byte counts; on the robot the lower
of the two applies (plus each servo's turnaround, not modelled here).

    python tools/bench/arm_bus.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TypeVar

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import serial_asyncio  # noqa: E402

from drivers.herkulex.client import HerkulexBus  # noqa: E402
from drivers.herkulex.codec import (  # noqa: E402
    BROADCAST_ID,
    JogFlag,
    PacketReader,
    Ram,
    ReadAck,
    RegisterRead,
    SJog,
    SJogEntry,
)
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim  # noqa: E402
from pipebotd.hil.pty import PtyPort  # noqa: E402

IDS = (1, 2, 3)
BAUDS = (115200, 666666)
T = TypeVar("T")


def cycle_bytes() -> tuple[int, int]:
    """(bytes host → servos, bytes servos → host) of one cycle."""
    jog = SJog(10, tuple(SJogEntry(i, 512, JogFlag.GREEN) for i in IDS)).to_bytes()
    read = RegisterRead(1, Ram.CALIBRATED_POSITION, 2).to_bytes()
    ack = ReadAck(1, Ram.CALIBRATED_POSITION, b"\x00\x02", 0, 0x42).to_bytes()
    return len(jog) + len(IDS) * len(read), len(IDS) * len(ack)


def wire_time_s(n_bytes: int, baud: int) -> float:
    return n_bytes * 10 / baud


class _Physics:
    def __init__(self, emu: HerkulexEmulator) -> None:
        self.emu = emu

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        last = loop.time()
        while True:
            await asyncio.sleep(0.01)
            now = loop.time()
            self.emu.step(None, now - last)
            last = now


async def _with_chain(
    directory: Path, baud: int, body: Callable[[PtyPort], Awaitable[T]], paced: bool = False
) -> T:
    emu = HerkulexEmulator([ServoSim(i, f"j{i}", baud=baud) for i in IDS])
    if paced:
        # Emulate the UART: each reply waits for the wire time of its request and
        # itself, plus a third of the S_JOG's (which has no reply of its own).
        tx, rx = cycle_bytes()
        emu.faults.delay_s = wire_time_s(tx + rx, baud) / len(IDS)
    port = PtyPort(f"herkulex{baud}", emu, directory, baud)
    port.open()
    physics = asyncio.create_task(_Physics(emu).run())
    try:
        return await body(port)
    finally:
        physics.cancel()
        await asyncio.gather(physics, return_exceptions=True)
        emu.cancel_pending()
        port.close()


async def _client_cycles(
    port: PtyPort, baud: int, rate_hz: float | None, seconds: float
) -> tuple[list[float], float, int]:
    bus = HerkulexBus(port.path, baud, request_timeout_s=0.2, retries=0)
    run = asyncio.create_task(bus.run())
    try:
        await bus.wait_connected(3.0)
        await bus.torque(BROADCAST_ID, "on")
        loop = asyncio.get_running_loop()
        durations: list[float] = []
        t_start = loop.time()
        next_t = t_start
        k = 0
        while loop.time() - t_start < seconds:
            if rate_hz is not None:
                next_t += 1.0 / rate_hz
            t0 = time.perf_counter()
            goal = 512 + (k % 40) - 20
            await bus.s_jog({i: goal for i in IDS}, playtime_ticks=2)
            await bus.read_positions(IDS)
            durations.append(time.perf_counter() - t0)
            k += 1
            if rate_hz is not None:
                await asyncio.sleep(max(0.0, next_t - loop.time()))
        elapsed = loop.time() - t_start
        return durations, k / elapsed, bus.timeouts
    finally:
        run.cancel()
        await asyncio.gather(run, return_exceptions=True)


async def _raw_cycles(port: PtyPort, baud: int, seconds: float) -> float:
    """Baseline: the same bytes with a bare stream, no matching, no timeouts, no publishing."""
    reader, writer = await serial_asyncio.open_serial_connection(url=port.path, baudrate=baud)
    try:
        jog = SJog(2, tuple(SJogEntry(i, 512, JogFlag.GREEN) for i in IDS)).to_bytes()
        reads = [RegisterRead(i, Ram.CALIBRATED_POSITION, 2).to_bytes() for i in IDS]
        packets = PacketReader()
        t_start = time.perf_counter()
        k = 0
        while time.perf_counter() - t_start < seconds:
            writer.write(jog)
            for r in reads:
                writer.write(r)
                got: list[object] = []
                while not got:
                    got = list(packets.feed(await reader.read(64)))
            k += 1
        return k / (time.perf_counter() - t_start)
    finally:
        writer.close()


async def main(seconds: float) -> None:
    tx, rx = cycle_bytes()
    total = tx + rx
    print("HerkuleX arm cycle: S_JOG to 3 servos + RAM_READ(58, 2) of each (ACK policy 1)")
    print(f"  bytes per cycle: {tx} out + {rx} in = {total}")
    for baud in BAUDS:
        wt = wire_time_s(total, baud)
        print(
            f"  wire time at {baud:>6} baud: {wt * 1000:.2f} ms/cycle"
            f" -> utilisation at 50 Hz {wt * 50 * 100:.1f} %,"
            f" wire-limited max {1 / wt:.0f} Hz"
        )
    with tempfile.TemporaryDirectory(prefix="arm-bench-") as d:
        directory = Path(d)

        async def at_50hz(port: PtyPort) -> tuple[list[float], float, int]:
            return await _client_cycles(port, 115200, 50.0, seconds)

        durations, rate, timeouts = await _with_chain(directory, 115200, at_50hz)
        wt = wire_time_s(total, 115200)
        ms = sorted(x * 1000 for x in durations)
        p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
        print(
            f"\n50 Hz for {seconds:.0f} s at 115200 (pty): {len(ms)} cycles,"
            f" {rate:.1f} Hz achieved, {timeouts} timeouts"
        )
        print(
            f"  measured cycle time: median {statistics.median(ms):.2f} ms, p99 {p99:.2f} ms,"
            f" max {ms[-1]:.2f} ms (wire would need {wt * 1000:.2f} ms)"
        )
        print(
            f"  measured busy fraction of the 20 ms period: {statistics.mean(ms) / 20 * 100:.1f} %"
            f" (software) vs {wt / 0.020 * 100:.1f} % (wire at 115200)"
        )
        print("\nback-to-back (highest rate reached):")
        for baud in BAUDS:

            async def flat_out(port: PtyPort, baud: int = baud) -> tuple[list[float], float, int]:
                return await _client_cycles(port, baud, None, seconds / 2)

            async def raw(port: PtyPort, baud: int = baud) -> float:
                return await _raw_cycles(port, baud, seconds / 2)

            _, client_rate, tmo = await _with_chain(directory, baud, flat_out)
            raw_rate = await _with_chain(directory, baud, raw)
            _, paced_rate, paced_tmo = await _with_chain(directory, baud, flat_out, paced=True)
            wire_max = 1 / wire_time_s(total, baud)
            print(
                f"  {baud:>6} baud: client {client_rate:.0f} Hz on the bare pty ({tmo} timeouts);"
                f" bare-stream baseline {raw_rate:.0f} Hz (client/baseline"
                f" {client_rate / raw_rate:.2f});\n"
                f"              wire-limited {wire_max:.0f} Hz computed; client with the"
                f" emulator pacing replies to wire time: {paced_rate:.0f} Hz"
                f" ({paced_rate / wire_max * 100:.0f} % of the wire limit, {paced_tmo} timeouts)"
            )
    print(
        "\nnotes: a pty does not throttle to the baud rate, so the bare-pty rates are software"
        "\nlimits; the wire-limited rates are computed from byte counts (10 bits/byte, no servo"
        "\nturnaround). The paced run delays each reply by asyncio.sleep, whose epoll timeout is"
        "\nrounded up to whole milliseconds, so it under-reports (badly at 666,666 baud)."
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    asyncio.run(main(p.parse_args().seconds))
