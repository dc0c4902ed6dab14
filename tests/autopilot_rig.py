"""The real mavsdk against the PX4 emulator and the hexarotor physics, over UDP loopback."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import defaultdict
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.client import AutopilotLink
from drivers.autopilot.emulator import Guidance, Px4Emulator
from drivers.common.sink import DeviceEvent
from pipebotd.config.scenario import Scenario
from pipebotd.hil.multirotor import Hexarotor
from pipebotd.hil.world import World


@dataclass
class Rig:
    world: World
    px4: Px4Emulator
    airframe: Hexarotor
    link: AutopilotLink
    seen: list[tuple[str, object]] = field(default_factory=list)

    def events(self, kind: str | None = None) -> list[DeviceEvent]:
        return [
            m
            for t, m in self.seen
            if isinstance(m, DeviceEvent) and (kind is None or m.kind == kind)
        ]

    def topics(self) -> set[str]:
        return {t for t, _ in self.seen}


async def physics(world: World, hz: float = 100.0, speedup: float = 1.0) -> None:
    """The world's clock; ``speedup`` > 1 flies faster than wall time (PX4's timers are not)."""
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(1.0 / hz)  # the world's clock
        now = loop.time()
        world.step(min(now - last, 0.05) * speedup)
        last = now


@contextlib.asynccontextmanager
async def flying_rig(
    scenario: Scenario,
    port: int,
    *,
    params: dict[str, float] | None = None,
    watchdog_s: float = 0.5,
    record_mavlink: bool = True,
    heartbeat_hz: float = 5.0,
    speedup: float = 2.0,
    gcs_port: int | None = None,
) -> AsyncIterator[Rig]:
    world = World(scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(
        ("127.0.0.1", port),
        airframe,
        guidance,
        heartbeat_hz=heartbeat_hz,
        params=params,
        gcs_target=None if gcs_port is None else ("127.0.0.1", gcs_port),
    )
    rig = Rig(world, px4, airframe, AutopilotLink("", connect_timeout_s=5.0))
    rig.link = AutopilotLink(
        f"udpin://127.0.0.1:{port}",
        publish=lambda t, m: rig.seen.append((t, m)),
        connect_timeout_s=5.0,
        setpoint_rate_hz=50.0,
        setpoint_watchdog_s=watchdog_s,
        command_timeout_s=5.0,
        record_mavlink=record_mavlink,
    )
    async with asyncio.TaskGroup() as tg:
        tasks = [
            tg.create_task(px4.run(), name="px4"),
            tg.create_task(physics(world, speedup=speedup), name="physics"),
            tg.create_task(rig.link.run(), name="link"),
        ]
        try:
            await rig.link.wait_ready(10.0)
            yield rig
        finally:
            for t in tasks:
                t.cancel()


async def produce_setpoints(
    link: AutopilotLink,
    target: tuple[float, float, float, float],
    duration_s: float,
    rate_hz: float = 20.0,
) -> None:
    """A controller streaming one target for a while."""
    loop = asyncio.get_running_loop()
    end = loop.time() + duration_s
    while loop.time() < end:
        link.set_position_setpoint_ned(*target)
        await asyncio.sleep(1.0 / rate_hz)  # the test's timing: a controller's setpoint rate


async def fly_to(
    link: AutopilotLink,
    target: tuple[float, float, float],
    yaw_rad: float,
    timeout_s: float,
    tolerance_m: float = 0.2,
    rate_hz: float = 20.0,
) -> None:
    """A controller streaming one target until the vehicle is there (or the time is up)."""
    async with asyncio.timeout(timeout_s):
        while True:
            link.set_position_setpoint_ned(*target, yaw_rad)
            here = link.position_ned
            if here is not None and math.dist(here, target) < tolerance_m:
                return
            await asyncio.sleep(1.0 / rate_hz)  # the test's timing: a controller's setpoint rate


# ---- a ground station: pymavlink on a UDP port, no MAVSDK ------------------------------

GCS_SYSID, GCS_COMPID = 255, 190


class GroundStation(asyncio.DatagramProtocol):
    """A minimal QGroundControl: listens on a UDP port, keeps what it hears by type."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.mav.robust_parsing = True
        self.by_type: dict[str, list[Any]] = defaultdict(list)
        self.first_bytes: set[int] = set()
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = None
        self.changed = asyncio.Event()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer = addr
        self.first_bytes.add(data[0])
        for msg in self.mav.parse_buffer(data) or []:
            self.by_type[msg.get_type()].append(msg)
        self.changed.set()

    def send(self, msg: Any) -> None:
        assert self.transport is not None and self.peer is not None
        self.transport.sendto(msg.pack(self.mav), self.peer)

    async def next(self, kind: str, timeout_s: float = 3.0, after: int | None = None) -> Any:
        start = len(self.by_type[kind]) if after is None else after
        async with asyncio.timeout(timeout_s):
            while len(self.by_type[kind]) <= start:
                self.changed.clear()
                await self.changed.wait()
        return self.by_type[kind][start]

    async def command(self, command: int, *params: float) -> Any:
        p = [*params, *([math.nan] * (7 - len(params)))]
        before = len(self.by_type["COMMAND_ACK"])
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        async with asyncio.timeout(2.0):
            while True:
                ack = await self.next("COMMAND_ACK", after=before)
                before += 1
                if ack.command == command:
                    return ack


@contextlib.asynccontextmanager
async def gcs_on(port: int) -> AsyncIterator[GroundStation]:
    loop = asyncio.get_running_loop()
    transport, gcs = await loop.create_datagram_endpoint(
        GroundStation, local_addr=("127.0.0.1", port)
    )
    try:
        yield gcs
    finally:
        transport.close()


@contextlib.asynccontextmanager
async def emulated_px4(
    scenario: Scenario, port: int, params: dict[str, float] | None = None
) -> AsyncIterator[tuple[Px4Emulator, World, GroundStation]]:
    world = World(scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(("127.0.0.1", port), airframe, guidance, heartbeat_hz=10.0, params=params)
    async with gcs_on(port) as gcs, asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(px4.run()), tg.create_task(physics(world))]
        try:
            await gcs.next("HEARTBEAT")
            yield px4, world, gcs
        finally:
            for t in tasks:
                t.cancel()
