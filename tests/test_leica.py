"""TotalStationClient and geocompy against the MS50 emulator over real ptys."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from drivers.common.sink import DeviceEvent, RawFrame
from drivers.leica.client import TotalStationClient, TotalStationFix, fix_quality
from drivers.leica.emulator import StationModel, TotalStationEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # MS50 emulator on a pty

ARM = (0.05, 0.0, 0.12)


@dataclass
class Rig:
    world: World
    emu: TotalStationEmulator
    port: PtyPort
    client: TotalStationClient
    published: list[tuple[str, object]] = field(default_factory=list)

    def fixes(self) -> list[TotalStationFix]:
        return [m for _, m in self.published if isinstance(m, TotalStationFix)]

    def events(self, kind: str) -> list[DeviceEvent]:
        return [m for _, m in self.published if isinstance(m, DeviceEvent) and m.kind == kind]

    async def next_fixes(self, n: int, timeout_s: float = 10.0) -> list[TotalStationFix]:
        start = len(self.fixes())
        await wait_until(
            lambda: len(self.fixes()) >= start + n, timeout_s, message=f"{n} more fixes"
        )
        return self.fixes()[start : start + n]


def make_emulator(world: World) -> TotalStationEmulator:
    station = tuple(world.scenario.total_station_e)
    return TotalStationEmulator(
        world, model=StationModel(station_e=(station[0], station[1], station[2]), lever_arm_b_m=ARM)
    )


@pytest.fixture(params=[False, True], ids=["plain", "crc"])
async def rig(
    request: pytest.FixtureRequest, paper_scenario: Scenario, hil_dir: Path
) -> AsyncIterator[Rig]:
    world = World(paper_scenario)
    world.vehicle.contact = "air"
    world.vehicle.position_e = np.array([3.0, 4.0, 3.0])
    emu = make_emulator(world)
    port = PtyPort("total-station", emu, hil_dir, 115200)
    port.open()
    published: list[tuple[str, object]] = []
    s = world.scenario.total_station_e
    client = TotalStationClient(
        port.path,
        115200,
        lambda t, m: published.append((t, m)),
        poll_hz=20.0,
        use_crc=bool(request.param),
        station_e=(s[0], s[1], s[2]),
        prism_lever_arm_b_m=ARM,
        request_timeout_s=0.2,
        reacquire_interval_s=0.2,
        reconnect_interval_s=0.05,
    )
    async with asyncio.TaskGroup() as tg:
        emu_task = tg.create_task(emu.run())
        client_task = tg.create_task(client.run())
        try:
            await client.wait_tracking(5.0)
            yield Rig(world, emu, port, client, published)
        finally:
            client_task.cancel()
            emu_task.cancel()
            emu.cancel_pending()
            port.close()


async def move(world: World, velocity: tuple[float, float, float], seconds: float) -> None:
    loop = asyncio.get_running_loop()
    t_end = loop.time() + seconds
    last = loop.time()
    while loop.time() < t_end:
        await asyncio.sleep(0.01)  # the test's timing: the prism moves at 100 Hz
        now = loop.time()
        world.vehicle.position_e = world.vehicle.position_e + np.array(velocity) * (now - last)
        last = now


async def test_tracking_fixes_are_good_and_in_the_site_frame(rig: Rig) -> None:
    yaw = math.radians(90)
    rig.world.vehicle.rpy_rad = np.array([0.0, 0.0, yaw])
    rig.client.set_attitude(0.0, 0.0, yaw)
    await rig.next_fixes(2)
    fixes = await rig.next_fixes(20)
    assert all(f.quality == "good" and f.rc == 0 and f.rc_name == "OK" for f in fixes)
    pos = np.array([f.position_e for f in fixes])
    err = pos - rig.world.vehicle.position_e
    # lever arm removed with the attitude: unbiased, ~1 cm 3-D RMS in flight
    assert np.linalg.norm(err.mean(axis=0)) < 0.01
    assert 0.002 < np.sqrt((err**2).sum(axis=1).mean()) < 0.03
    prism = np.array(fixes[-1].prism_e)
    assert prism[1] - rig.world.vehicle.position_e[1] == pytest.approx(0.05, abs=0.04)
    assert fixes[-1].instrument_time_ms > fixes[0].instrument_time_ms
    assert fixes[-1].t_rx_mono_ns > fixes[0].t_rx_mono_ns
    assert rig.events("locked") and rig.client.info is not None
    raw = [m for t, m in rig.published if t == "total-station/raw" and isinstance(m, RawFrame)]
    n_tx = len([m for m in raw if m.direction == "tx"])
    # every request plus one buffer-clearing LF per session; one may still be in flight
    assert 0 <= n_tx - (rig.emu.requests + rig.client.sessions) <= 1
    assert rig.client.info.name == "MS50"


async def test_landed_fixes_are_sub_millimetre(rig: Rig) -> None:
    rig.world.vehicle.contact = "array"
    rig.client.set_attitude(0.0, 0.0, 0.0)
    await rig.next_fixes(2)  # let a request in flight with the old state go by
    fixes = await rig.next_fixes(20)
    err = np.array([f.position_e for f in fixes]) - rig.world.vehicle.position_e
    assert np.sqrt((err**2).sum(axis=1).mean()) < 0.001


async def test_fast_prism_degrades_then_loses_lock_and_is_reacquired(rig: Rig) -> None:
    async def watch(speed: float) -> list[TotalStationFix]:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(move(rig.world, (speed, 0.0, 0.0), 0.6))
            await asyncio.sleep(0.3)  # the test's timing: fixes from the second half of the move
            got = await rig.next_fixes(4)
        return got

    degraded = await watch(3.0)
    assert any(f.rc == 1284 and f.quality == "degraded" for f in degraded)
    lost = await watch(8.0)
    assert any(f.quality != "good" for f in lost)
    assert rig.emu.lock_losses >= 1
    # at rest again: the client reacquires
    await wait_until(
        lambda: (f := rig.fixes()) and f[-1].quality == "good", 10.0, message="a good fix again"
    )
    fixes = await rig.next_fixes(5)
    assert fixes[-1].quality == "good"


async def test_blocked_line_of_sight_is_lost_until_it_clears(rig: Rig) -> None:
    await rig.next_fixes(2)
    rig.world.prism_blocked = True
    await asyncio.sleep(0.8)  # the test's timing: beyond the 0.3 s prediction
    fixes = await rig.next_fixes(3)
    assert all(f.quality == "lost" for f in fixes)
    assert {f.rc_name for f in fixes} <= {"TMC_DIST_ERROR", "TMC_ANGLE_OK"}
    assert any(e.detail in ("AUT_NO_TARGET",) for e in rig.events("no_target"))
    rig.world.prism_blocked = False
    await wait_until(
        lambda: (f := rig.fixes()) and f[-1].quality == "good", 10.0, message="a good fix again"
    )
    fixes = await rig.next_fixes(3)
    assert fixes[-1].quality == "good" and rig.client.reacquisitions >= 1


async def test_busy_instrument_gives_lost_fixes_with_the_code(rig: Rig) -> None:
    rig.emu.faults.update({"busy_next": 2})
    fixes = await rig.next_fixes(5)
    busy = [f for f in fixes if f.rc_name == "TMC_BUSY"]
    assert len(busy) == 2 and all(f.quality == "lost" and f.rc == 1293 for f in busy)
    assert fixes[-1].quality == "good"


async def test_garbage_is_skipped(rig: Rig) -> None:
    rig.emu.faults.update({"garbage_next": 10})
    fixes = await rig.next_fixes(15)
    assert sum(f.quality == "good" for f in fixes) >= 14


async def test_corruption_is_caught_by_the_crc_and_survived(rig: Rig) -> None:
    if not rig.client.use_crc:
        pytest.skip("the plain variant cannot detect a flipped digit; the CRC variant can")
    rig.emu.faults.update({"corrupt_next": 5})
    await rig.next_fixes(15, timeout_s=6.0)
    assert rig.client.bad_lines >= 1
    assert rig.fixes()[-1].quality == "good"


async def test_silent_instrument_restarts_the_session(rig: Rig) -> None:
    rig.emu.faults.update({"silent": True})
    await wait_until(
        lambda: rig.events("session_failed") and not rig.client.tracking,
        10.0,
        message="the session fails",
    )
    rig.emu.faults.update({"silent": False})
    await rig.client.wait_tracking(5.0)
    assert (await rig.next_fixes(2))[-1].quality == "good"
    assert rig.client.sessions >= 2


async def test_one_late_reply_is_dropped_and_no_fault(rig: Rig) -> None:
    """A poll answered 0.4 s late (its timeout 0.3 s): one miss, the late reply told
    apart by its transaction id and counted; the session goes on (the rule wants three)."""
    sessions, timeouts = rig.client.sessions, rig.client.timeouts
    rig.emu.faults.update({"late_next": 1, "late_s": 0.4})
    async with asyncio.timeout(5.0):
        while rig.client.late_replies < 1:
            await asyncio.sleep(0.01)
    assert rig.client.timeouts == timeouts + 1
    assert (await rig.next_fixes(3))[-1].quality == "good"
    assert rig.client.sessions == sessions and rig.client.tracking
    assert not rig.client.silent and not rig.events("session_failed")


async def test_unplug_and_replug(rig: Rig) -> None:
    rig.port.unplug()
    await wait_until(
        lambda: not rig.client.tracking and rig.events("disconnected"),
        5.0,
        message="disconnected",
    )
    rig.port.replug()
    await rig.client.wait_tracking(5.0)
    assert (await rig.next_fixes(2))[-1].quality == "good"


def test_quality_mapping() -> None:
    assert fix_quality(0) == "good"
    assert fix_quality(1284) == fix_quality(1285) == fix_quality(1283) == "degraded"
    for rc in (1288 - 3, 1290, 1292, 1293, 8710, 8711, 8725, 1799, 3077, 12345):
        if rc == 1285:
            continue
        assert fix_quality(rc) == "lost"


# ---------------------------------------------------------------- geocompy


def _geocompy_session(path: str, checksum: bool) -> list[object]:
    from geocompy.communication import open_serial
    from geocompy.geo import GeoCom
    from geocompy.geo.gcdata import EDMModeV2, Inclination, Measurement

    with open_serial(path, speed=115200, timeout=3) as line:
        tps = GeoCom(line, checksum=checksum, attempts=1)
        steps = [
            tps.tmc.set_edm_mode_v2(EDMModeV2.CONT_FAST),
            tps.aus.switch_user_atr(True),
            tps.aus.switch_user_lock(True),
            tps.aut.fine_adjust(0.1, 0.1),
            tps.aut.lock_in(),
            tps.tmc.do_measurement(Measurement.DISTANCE, Inclination.AUTO),
        ]
        assert all(bool(s) for s in steps), [str(s) for s in steps]
        status = tps.mot.get_lockon_status()
        coord = tps.tmc.get_coordinate(wait=1)
        name = tps.csv.get_instrument_name()
        return [status.params, coord.error, coord.params, name.params, coord.response]


@pytest.mark.parametrize("checksum", [False, True], ids=["plain", "crc"])
async def test_geocompy_reads_coordinates(
    checksum: bool, paper_scenario: Scenario, hil_dir: Path
) -> None:
    from geocompy.geo.gcdata import ATRLock
    from geocompy.geo.gctypes import GeoComCode

    world = World(paper_scenario)
    world.vehicle.position_e = np.array([3.5, 4.0, 1.7])
    world.vehicle.contact = "array"
    emu = make_emulator(world)
    port = PtyPort("total-station", emu, hil_dir, 115200)
    port.open()
    run: Callable[[], Awaitable[None]] = emu.run
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(run())
        try:
            status, error, params, name, response = await asyncio.wait_for(
                asyncio.to_thread(_geocompy_session, port.path, checksum), 30
            )
        finally:
            task.cancel()
            port.close()
    assert status is ATRLock.LOCK and error is GeoComCode.OK and name == "MS50"
    assert isinstance(params, tuple) and isinstance(response, str)
    coord = params[0]
    s = world.scenario.total_station_e
    expected = world.vehicle.position_e + np.array(ARM) - np.array(s)
    got = np.array([coord.e, coord.n, coord.h])
    assert np.linalg.norm(got - expected) < 0.003
    assert (response.count(",") == 11) is checksum  # the CRC field is there only with CRC


async def test_client_over_a_socket_relay(paper_scenario: Scenario) -> None:
    """A total station relayed from the ground station: ``socket://host:port``."""
    world = World(paper_scenario)
    emu = make_emulator(world)
    connected = asyncio.Event()

    async def relay(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        emu.attach(writer.write)
        connected.set()
        try:
            while data := await reader.read(4096):
                emu.feed(data)
        finally:
            emu.attach(None)
            writer.close()

    server = await asyncio.start_server(relay, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    fixes: list[TotalStationFix] = []
    s = world.scenario.total_station_e
    client = TotalStationClient(
        f"socket://127.0.0.1:{port}",
        115200,
        lambda t, m: fixes.append(m) if isinstance(m, TotalStationFix) else None,
        poll_hz=20.0,
        use_crc=True,
        station_e=(s[0], s[1], s[2]),
        prism_lever_arm_b_m=ARM,
    )
    client.set_attitude(0.0, 0.0, 0.0)
    async with server, asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(emu.run()), tg.create_task(client.run())]
        try:
            await client.wait_tracking(5.0)
            await wait_until(lambda: len(fixes) >= 5, 10.0, message="5 fixes over the socket")
        finally:
            for t in tasks:
                t.cancel()
            emu.cancel_pending()
    assert connected.is_set() and fixes[-1].quality == "good"
    assert np.linalg.norm(np.array(fixes[-1].position_e) - world.vehicle.position_e) < 0.003
