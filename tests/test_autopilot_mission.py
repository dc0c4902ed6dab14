"""The emulated PX4's mission protocol: pymavlink as a ground station, and MAVSDK's mission_raw.

Missions and geofences go up and come back as PX4 serves them (MISSION_COUNT /
MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK, MISSION_REQUEST_LIST, MISSION_CLEAR_ALL),
with PX4's retries, timeout and ACK types.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
from autopilot_rig import GroundStation, emulated_px4, physics
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator import Guidance, Px4Emulator
from drivers.autopilot.emulator.mission import PROTOCOL_TIMEOUT_S, RETRY_TIMEOUT_S
from pipebotd.config.scenario import Scenario
from pipebotd.hil.multirotor import Hexarotor
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT
REL_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT

SQUARE = [(374100000, -60020000), (374100000, -60010000), (374120000, -60010000),
          (374120000, -60020000)]  # fmt: skip
"""1e-7 degrees around the paper scenario's home (37.4109, -6.0017)."""


def fence_items(n_vertices: int = 4) -> list[tuple[int, int, int, float, int, int, float]]:
    """(seq, frame, command, param1, x, y, z) of one inclusion polygon."""
    return [(i, GLOBAL_INT, INCLUSION, float(n_vertices), x, y, 0.0) for i, (x, y) in
            enumerate(SQUARE[:n_vertices])]  # fmt: skip


def item_int(gcs: GroundStation, item: tuple[Any, ...], mission_type: int) -> Any:
    seq, frame, command, p1, x, y, z = item
    return gcs.mav.mission_item_int_encode(
        1, 1, seq, frame, command, 0, 1, p1, 0.0, 0.0, 0.0, x, y, z, mission_type
    )


async def upload(
    gcs: GroundStation, items: list[tuple[Any, ...]], mission_type: int
) -> tuple[Any, list[int]]:
    """A ground station's upload: answer each request with its item, return the ACK and seqs."""
    acks = len(gcs.by_type["MISSION_ACK"])
    seen = len(gcs.by_type["MISSION_REQUEST_INT"])
    gcs.send(gcs.mav.mission_count_encode(1, 1, len(items), mission_type))
    requested: list[int] = []
    async with asyncio.timeout(5.0):
        while len(gcs.by_type["MISSION_ACK"]) == acks:
            if len(gcs.by_type["MISSION_REQUEST_INT"]) > seen:
                req = gcs.by_type["MISSION_REQUEST_INT"][seen]
                seen += 1
                assert req.mission_type == mission_type
                assert (req.target_system, req.target_component) == (255, 190)
                requested.append(req.seq)
                gcs.send(item_int(gcs, items[req.seq], mission_type))
                continue
            gcs.changed.clear()
            await gcs.changed.wait()
    return gcs.by_type["MISSION_ACK"][acks], requested


async def download(gcs: GroundStation, mission_type: int) -> list[Any]:
    counts = len(gcs.by_type["MISSION_COUNT"])
    gcs.send(gcs.mav.mission_request_list_encode(1, 1, mission_type))
    count = await gcs.next("MISSION_COUNT", after=counts)
    assert count.mission_type == mission_type
    items = []
    for seq in range(count.count):
        n = len(gcs.by_type["MISSION_ITEM_INT"])
        gcs.send(gcs.mav.mission_request_int_encode(1, 1, seq, mission_type))
        items.append(await gcs.next("MISSION_ITEM_INT", after=n))
    gcs.send(gcs.mav.mission_ack_encode(1, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type))
    return items


async def test_pymavlink_uploads_and_downloads_a_geofence_and_a_mission(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        ack, requested = await upload(gcs, fence_items(), FENCE)
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, FENCE)
        assert requested == [0, 1, 2, 3]
        fence = await download(gcs, FENCE)
        assert [(m.seq, m.command, m.param1, m.x, m.y, m.mission_type) for m in fence] == [
            (i, INCLUSION, 4.0, x, y, FENCE) for i, (x, y) in enumerate(SQUARE)
        ]
        mission = [(0, REL_INT, WAYPOINT, 0.0, 374110000, -60015000, 3.0),
                   (1, REL_INT, WAYPOINT, 0.0, 374111000, -60015000, 3.0)]  # fmt: skip
        ack, _ = await upload(gcs, mission, MISSION)
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, MISSION)
        down = await download(gcs, MISSION)
        assert [(m.frame, m.command, m.x, m.y, m.z) for m in down] == [
            (REL_INT, WAYPOINT, 374110000, -60015000, 3.0),
            (REL_INT, WAYPOINT, 374111000, -60015000, 3.0),
        ]
        assert len(px4.mission.lists[FENCE]) == 4  # a mission upload leaves the fence

        n = len(gcs.by_type["MISSION_ACK"])
        gcs.send(gcs.mav.mission_clear_all_encode(1, 1, FENCE))
        ack = await gcs.next("MISSION_ACK", after=n)
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, FENCE)
        assert await download(gcs, FENCE) == []
        assert len(px4.mission.lists[MISSION]) == 2


async def test_refusals_carry_px4s_ack_types(paper_scenario: Scenario, udp_port: int) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        await upload(gcs, fence_items(), FENCE)
        ack, _ = await upload(gcs, fence_items(2), FENCE)  # a polygon needs 3 vertices
        assert ack.type == mavlink.MAV_MISSION_ERROR
        ack, _ = await upload(gcs, fence_items(), MISSION)  # fence vertices in a mission
        assert ack.type == mavlink.MAV_MISSION_ERROR
        local = [(0, mavlink.MAV_FRAME_LOCAL_NED, WAYPOINT, 0.0, 1, 2, 3.0)]
        ack, _ = await upload(gcs, local, MISSION)
        assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        unsupported = [(0, REL_INT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT, 0.0, 1, 2, 3.0)]
        ack, _ = await upload(gcs, unsupported, MISSION)
        assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED
        n = len(gcs.by_type["MISSION_ACK"])
        gcs.send(gcs.mav.mission_count_encode(1, 1, 65, FENCE))
        assert (await gcs.next("MISSION_ACK", after=n)).type == mavlink.MAV_MISSION_NO_SPACE
        # None of the failed uploads touched the stored fence.
        assert [(i.x, i.y) for i in px4.mission.lists[FENCE]] == SQUARE


async def test_an_unanswered_request_is_retried_then_the_transfer_times_out(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        t0 = time.monotonic()
        gcs.send(gcs.mav.mission_count_encode(1, 1, 4, FENCE))
        first = await gcs.next("MISSION_REQUEST_INT", after=0)
        again = await gcs.next("MISSION_REQUEST_INT", after=1)
        assert first.seq == again.seq == 0
        assert time.monotonic() - t0 >= RETRY_TIMEOUT_S
        await wait_until(
            lambda: any(m.text == "Operation timeout" for m in gcs.by_type["STATUSTEXT"]),
            PROTOCOL_TIMEOUT_S + 3,
        )
        assert time.monotonic() - t0 >= PROTOCOL_TIMEOUT_S
        assert "Operation timeout" in px4.statustexts
        ack, requested = await upload(gcs, fence_items(), FENCE)  # idle again: a new upload
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED and requested == [0, 1, 2, 3]


@contextlib.asynccontextmanager
async def mavsdk_mission_raw(
    scenario: Scenario, port: int
) -> AsyncIterator[tuple[Px4Emulator, MissionRawAsync]]:
    world = World(scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(("127.0.0.1", port), airframe, guidance, heartbeat_hz=5.0)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(px4.run()), tg.create_task(physics(world))]
            try:
                await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
                system = await mavsdk.first_autopilot(timeout_s=5.0)
                assert system is not None
                mission_raw = MissionRawAsync(system)
                try:
                    yield px4, mission_raw
                finally:
                    mission_raw.destroy()
            finally:
                for t in tasks:
                    t.cancel()
    finally:
        mavsdk.destroy()


async def test_mavsdk_mission_raw_uploads_and_downloads_a_geofence_and_a_mission(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with mavsdk_mission_raw(paper_scenario, udp_port) as (px4, mission_raw):
        fence = [
            RawItem(i, GLOBAL_INT, INCLUSION, 0, 1, 4.0, 0.0, 0.0, 0.0, x, y, 0.0, FENCE)
            for i, (x, y) in enumerate(SQUARE)
        ]
        async with asyncio.timeout(10.0):
            await mission_raw.upload_geofence(fence)
        assert [(i.command, i.x, i.y) for i in px4.mission.lists[FENCE]] == [
            (INCLUSION, x, y) for x, y in SQUARE
        ]
        async with asyncio.timeout(10.0):
            down = await mission_raw.download_geofence()
        assert [(i.seq, i.command, i.param1, i.x, i.y) for i in down] == [
            (i, INCLUSION, 4.0, x, y) for i, (x, y) in enumerate(SQUARE)
        ]
        mission = [
            RawItem(i, REL_INT, WAYPOINT, int(i == 0), 1, 0.0, 0.5, 0.0, 0.0, x, -60015000, 3.0)
            for i, x in enumerate((374110000, 374111000, 374112000))
        ]
        async with asyncio.timeout(10.0):
            await mission_raw.upload_mission(mission)
            down = await mission_raw.download_mission()
        assert [(i.command, i.x, i.z) for i in down] == [
            (WAYPOINT, x, 3.0) for x in (374110000, 374111000, 374112000)
        ]
        async with asyncio.timeout(10.0):
            await mission_raw.clear_mission()
        assert px4.mission.lists[MISSION] == [] and len(px4.mission.lists[FENCE]) == 4
