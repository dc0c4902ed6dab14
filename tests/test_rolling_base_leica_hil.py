"""Both emulators served by the HIL launcher; faults flipped through its control socket."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from drivers.leica.client import TotalStationClient, TotalStationFix
from drivers.rolling_base.client import RollingBaseClient, RollingBaseTelemetry
from pipebotd.config.scenario import Scenario
from pipebotd.hil.devices import PtyDevice
from pipebotd.hil.launcher import HilControl, HilServer
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # the HIL server's emulators on ptys


def count(seen: list[tuple[str, object]], topic: str, kind: type) -> int:
    return sum(1 for t, m in seen if t == topic and isinstance(m, kind))


async def test_base_and_station_under_pipebot_hil(paper_scenario: Scenario, hil_dir: Path) -> None:
    world = World(paper_scenario)
    arr = world.arrays[0]
    world.vehicle.position_e = arr.to_e([0.5, 0.0, 0.174])
    world.vehicle.contact = "array"
    world.vehicle.array_index = 0
    server = HilServer(world, hil_dir)
    assert {d.name for d in server.devices if isinstance(d, PtyDevice)} >= {
        "rolling-base",
        "total-station",
    }
    seen: list[tuple[str, object]] = []

    def publish(topic: str, msg: object) -> None:
        seen.append((topic, msg))

    async with asyncio.TaskGroup() as tg:
        hil = tg.create_task(server.run())
        await asyncio.wait_for(server.ready.wait(), 5)
        ports = server.port_map()
        ctl = HilControl(ports["control"])
        s = paper_scenario.total_station_e
        # generous deadlines: the suite runs on loaded machines (the test is not about them)
        base = RollingBaseClient(ports["rolling-base"], 115200, publish, request_timeout_s=1.0)
        station = TotalStationClient(
            ports["total-station"],
            115200,
            publish,
            poll_hz=10.0,
            station_e=(s[0], s[1], s[2]),
            request_timeout_s=1.0,
            reacquire_interval_s=0.3,
        )
        station.set_attitude(0.0, 0.0, 0.0)
        tasks = [tg.create_task(base.run()), tg.create_task(station.run())]
        try:
            await base.wait_connected(5)
            await station.wait_tracking(5)
            # roll 1 s along the array: the launcher's physics moves the vehicle
            await base.enable()
            loop = asyncio.get_running_loop()
            drives = 0
            end = loop.time() + 1.0
            while loop.time() < end:
                await base.command(0.15, 0.0)
                drives += 1
                await asyncio.sleep(0.05)  # the test's timing: the daemon's 20 Hz commands
            x = arr.to_p(world.vehicle.position_e)[0]
            assert 0.58 < x < 0.7
            await base.command(0.0, 0.0)
            # decelerated and stopped; fixes of the resting base
            await wait_until(
                lambda: (t := base.telemetry) is not None and t.roller_speed_m_s == 0.0,
                5.0,
                message="the rollers stop",
            )

            def fix_at_rest() -> bool:
                f = station.latest_fix
                return (
                    f is not None
                    and f.quality == "good"
                    and bool(
                        np.linalg.norm(np.array(f.position_e) - world.vehicle.position_e) < 0.005
                    )
                )

            await wait_until(fix_at_rest, 5.0, message="a good fix of the resting base")

            # the command stream goes missing: the board stops by itself
            await ctl.request(
                {"cmd": "fault", "device": "rolling-base", "set": {"ignore_commands": True}}
            )
            await wait_until(
                lambda: (t := base.telemetry) is not None and t.state == "timed_out",
                5.0,
                message="the board times out",
            )
            await ctl.request(
                {"cmd": "fault", "device": "rolling-base", "set": {"ignore_commands": False}}
            )

            # lost prism through the world switch, then back
            await ctl.request({"cmd": "world", "set": {"prism_blocked": True}})
            await wait_until(
                lambda: (f := station.latest_fix) is not None and f.quality == "lost",
                5.0,
                message="the fix is lost",
            )
            await ctl.request({"cmd": "world", "set": {"prism_blocked": False}})
            await wait_until(
                lambda: (f := station.latest_fix) is not None and f.quality == "good",
                5.0,
                message="the fix is good again",
            )

            # unplug / replug the total station
            await ctl.request({"cmd": "unplug", "device": "total-station"})
            await wait_until(lambda: not station.tracking, 5.0, message="tracking lost")
            await ctl.request({"cmd": "replug", "device": "total-station"})
            await station.wait_tracking(5)
            # both streams flowed the whole time (the station at 10 Hz, the board faster)
            await wait_until(
                lambda: (
                    count(seen, "total-station/fix", TotalStationFix) > 20
                    and count(seen, "rolling-base/telemetry", RollingBaseTelemetry) > 100
                ),
                10.0,
                message=lambda: f"fixes and telemetry streamed ({len(seen)} messages)",
            )
        finally:
            for t in tasks:
                t.cancel()
            hil.cancel()
    fixes = [m for t, m in seen if t == "total-station/fix" and isinstance(m, TotalStationFix)]
    tel = [
        m for t, m in seen if t == "rolling-base/telemetry" and isinstance(m, RollingBaseTelemetry)
    ]
    assert len(fixes) > 20 and len(tel) > 100
    # the recording holds every frame each way
    raw_tx = [m for t, m in seen if t == "rolling-base/raw" and getattr(m, "direction", "") == "tx"]
    assert len(raw_tx) >= drives + 2 and math.isfinite(tel[-1].supply_v)
