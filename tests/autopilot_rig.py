"""The real mavsdk against the PX4 emulator and the hexarotor physics, over UDP loopback."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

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
) -> AsyncIterator[Rig]:
    world = World(scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(
        ("127.0.0.1", port), airframe, guidance, heartbeat_hz=heartbeat_hz, params=params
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
