"""Both emulators served by the HIL launcher; faults flipped through its control socket."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np

from drivers.leica.client import TotalStationClient, TotalStationFix
from drivers.rolling_base.client import RollingBaseClient, RollingBaseTelemetry
from pipebotd.config.scenario import Scenario
from pipebotd.hil.devices import PtyDevice
from pipebotd.hil.launcher import HilControl, HilServer
from pipebotd.hil.world import World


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
        base = RollingBaseClient(ports["rolling-base"], 115200, publish, request_timeout_s=0.1)
        station = TotalStationClient(
            ports["total-station"],
            115200,
            publish,
            poll_hz=10.0,
            station_e=(s[0], s[1], s[2]),
            request_timeout_s=0.3,
            reacquire_interval_s=0.3,
        )
        station.set_attitude(0.0, 0.0, 0.0)
        tasks = [tg.create_task(base.run()), tg.create_task(station.run())]
        try:
            await base.wait_connected(5)
            await station.wait_tracking(5)
            # roll 1 s along the array: the launcher's physics moves the vehicle
            await base.enable()
            for _ in range(20):
                await base.command(0.15, 0.0)
                await asyncio.sleep(0.05)
            x = arr.to_p(world.vehicle.position_e)[0]
            assert 0.58 < x < 0.7
            await base.command(0.0, 0.0)
            await asyncio.sleep(0.8)  # decelerated and stopped; fixes of the resting base
            fix = station.latest_fix
            assert fix is not None and fix.quality == "good"
            assert np.linalg.norm(np.array(fix.position_e) - world.vehicle.position_e) < 0.005

            # the command stream goes missing: the board stops by itself
            await ctl.request(
                {"cmd": "fault", "device": "rolling-base", "set": {"ignore_commands": True}}
            )
            await asyncio.sleep(0.6)
            assert base.telemetry is not None and base.telemetry.state == "timed_out"
            await ctl.request(
                {"cmd": "fault", "device": "rolling-base", "set": {"ignore_commands": False}}
            )

            # lost prism through the world switch, then back
            await ctl.request({"cmd": "world", "set": {"prism_blocked": True}})
            await asyncio.sleep(0.8)
            fix = station.latest_fix
            assert fix is not None and fix.quality == "lost"
            await ctl.request({"cmd": "world", "set": {"prism_blocked": False}})
            await asyncio.sleep(1.0)
            fix = station.latest_fix
            assert fix is not None and fix.quality == "good"

            # unplug / replug the total station
            await ctl.request({"cmd": "unplug", "device": "total-station"})
            await asyncio.sleep(0.3)
            assert not station.tracking
            await ctl.request({"cmd": "replug", "device": "total-station"})
            await station.wait_tracking(5)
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
    assert len(raw_tx) >= 22 and math.isfinite(tel[-1].supply_v)
