"""Benchmark the autopilot link against mavsdk alone, in the same run.

The PX4 emulator (with the hexarotor physics) runs in a child process, so this
process's CPU is the client's only: the asyncio loop, MAVSDK's C++ threads and
the executor threads. Two phases, each against the same emulator:

- ``mavsdk``: mavsdk alone — the same eight telemetry subscriptions with
  trivial consumers, offboard started, ``set_position_ned`` at 50 Hz.
- ``link``: :class:`drivers.autopilot.client.AutopilotLink` with every
  subscription fanned out to a counting sink (and, in ``link+raw``, the raw
  MAVLink recorder too), the watchdog, and ``set_position_setpoint_ned`` at 50 Hz.

Latency is from the producer's call to the emulator's receipt of the
SET_POSITION_TARGET_LOCAL_NED carrying that value (both on CLOCK_MONOTONIC),
first receipt of each value (MAVSDK's 20 Hz resends are ignored).

    python tools/bench/autopilot.py [--seconds 10] [--rate 50]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

SCENARIO = ROOT / "config" / "scenarios" / "paper-two-arrays.toml"


# ---- the emulator side (child process) --------------------------------------------------------


async def serve_emulator(port: int, out: Path) -> None:
    from drivers.autopilot.emulator import Guidance, Px4Emulator, SetpointReceipt
    from pipebotd.config import load_scenario
    from pipebotd.hil.multirotor import Hexarotor
    from pipebotd.hil.world import World

    world = World(load_scenario(SCENARIO))
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(("127.0.0.1", port), airframe, guidance, heartbeat_hz=1.0)
    first_seen: dict[float, int] = {}

    def on_setpoint(r: SetpointReceipt) -> None:
        key = round(float(r.position_ned[0]), 4)
        first_seen.setdefault(key, r.t_mono_ns)

    px4.on_setpoint = on_setpoint

    async def physics() -> None:
        while True:
            await asyncio.sleep(0.01)
            world.step(0.01)

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(px4.run()), tg.create_task(physics())]
        await stop.wait()
        for t in tasks:
            t.cancel()
    out.write_text(
        json.dumps({"first_seen": list(first_seen.items()), "setpoints": px4.stats.setpoints})
    )


# ---- the client side --------------------------------------------------------------------------


class Phase:
    def __init__(self, name: str, base: float) -> None:
        self.name = name
        self.base = base
        self.sent: dict[float, int] = {}
        self.cpu_s = 0.0
        self.wall_s = 0.0
        self.messages = 0

    def value(self, k: int) -> float:
        return round(self.base + 0.001 * k, 4)


async def produce(
    phase: Phase, seconds: float, rate_hz: float, send: Callable[[float], None]
) -> None:
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    cpu0, wall0 = time.process_time(), time.monotonic()
    next_t = loop.time()
    k = 0
    while time.monotonic() - wall0 < seconds:
        north = phase.value(k)
        phase.sent[north] = time.monotonic_ns()
        send(north)
        k += 1
        next_t += period
        await asyncio.sleep(max(0.0, next_t - loop.time()))
    phase.cpu_s = time.process_time() - cpu0
    phase.wall_s = time.monotonic() - wall0


async def mavsdk_alone(port: int, phase: Phase, seconds: float, rate_hz: float) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import PositionNedYaw

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        ActionAsync(system)
        tel = TelemetryAsync(system)
        off = OffboardAsync(system)
        await tel.set_rate_landed_state(5.0)

        async def consume(gen: Any) -> None:
            async for _ in gen:
                phase.messages += 1

        async with asyncio.TaskGroup() as tg:
            subs = [
                tel.subscribe_position_velocity_ned(),
                tel.subscribe_attitude_euler(),
                tel.subscribe_landed_state(),
                tel.subscribe_armed(),
                tel.subscribe_flight_mode(),
                tel.subscribe_battery(),
                tel.subscribe_health(),
                tel.subscribe_status_text(),
            ]
            tasks = [tg.create_task(consume(g)) for g in subs]
            await off.set_position_ned(PositionNedYaw(phase.base, 0.0, -0.2, 0.0))
            await off.start()
            pending: set[asyncio.Future[Any]] = set()

            def send(north: float) -> None:
                fut = asyncio.ensure_future(
                    off.set_position_ned(PositionNedYaw(north, 0.0, -0.2, 0.0))
                )
                pending.add(fut)
                fut.add_done_callback(pending.discard)

            await produce(phase, seconds, rate_hz, send)
            await asyncio.gather(*pending)
            await off.stop()
            for t in tasks:
                t.cancel()
    finally:
        mavsdk.destroy()


async def with_link(
    port: int, phase: Phase, seconds: float, rate_hz: float, record_mavlink: bool
) -> None:
    from drivers.autopilot.client import AutopilotLink

    def sink(topic: str, msg: object) -> None:
        phase.messages += 1

    link = AutopilotLink(
        f"udpin://127.0.0.1:{port}",
        publish=sink,
        setpoint_rate_hz=rate_hz,
        setpoint_watchdog_s=0.5,
        record_mavlink=record_mavlink,
    )
    async with asyncio.TaskGroup() as tg:
        runner = tg.create_task(link.run())
        await link.wait_ready(10.0)
        link.set_position_setpoint_ned(phase.base, 0.0, -0.2, 0.0)
        await link.start_offboard()
        await produce(
            phase,
            seconds,
            rate_hz,
            lambda north: link.set_position_setpoint_ned(north, 0.0, -0.2, 0.0),
        )
        await link.stop_offboard()
        runner.cancel()


def latencies_ms(phase: Phase, first_seen: dict[float, int]) -> list[float]:
    return [(first_seen[v] - t) / 1e6 for v, t in phase.sent.items() if v in first_seen]


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


async def main_async(args: argparse.Namespace) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import free_udp_port

    port = free_udp_port()
    out = Path(tempfile.mkdtemp()) / "receipts.json"
    child = subprocess.Popen(
        [sys.executable, __file__, "--serve-emulator", str(port), str(out)],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    phases = [Phase("mavsdk", 10.0), Phase("link", 20.0), Phase("link+raw", 30.0)]
    try:
        await asyncio.sleep(0.5)
        for phase in phases:
            if phase.name == "mavsdk":
                await mavsdk_alone(port, phase, args.seconds, args.rate)
            else:
                await with_link(
                    port, phase, args.seconds, args.rate, record_mavlink=phase.name == "link+raw"
                )
            await asyncio.sleep(0.5)
    finally:
        child.send_signal(signal.SIGTERM)
        child.wait(timeout=10)
    receipts = json.loads(out.read_text())
    first_seen = {float(k): int(t) for k, t in receipts["first_seen"]}
    base_cpu = phases[0].cpu_s / phases[0].wall_s
    print(
        f"autopilot link benchmark: {args.rate:.0f} Hz setpoints for {args.seconds:.0f} s "
        f"per phase, PX4-like telemetry (LOCAL_POSITION_NED 30 Hz, ATTITUDE 30 Hz, …)"
    )
    print(
        f"{'phase':10} {'sent':>5} {'recv':>5} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'CPU %':>6} {'vs mavsdk':>9} {'samples':>8}"
    )
    for phase in phases:
        lat = latencies_ms(phase, first_seen)
        cpu = phase.cpu_s / phase.wall_s
        print(
            f"{phase.name:10} {len(phase.sent):5d} {len(lat):5d} "
            f"{statistics.median(lat):7.2f} {pct(lat, 0.99):7.2f} {max(lat):7.2f} "
            f"{100 * cpu:6.1f} {cpu / base_cpu:8.2f}x {phase.messages:8d}"
        )
    print(
        "CPU % is of one core, this process only (loop + MAVSDK threads + executor);"
        " the emulator runs in a child process."
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--serve-emulator", nargs=2, metavar=("PORT", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.serve_emulator:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(serve_emulator(int(args.serve_emulator[0]), Path(args.serve_emulator[1])))
        return
    asyncio.run(main_async(args))


if __name__ == "__main__":
    main()
