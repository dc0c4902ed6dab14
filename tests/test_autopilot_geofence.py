"""PX4's own geofence: the link uploads it through MAVSDK and reads it back; the emulated PX4
enforces it with GF_ACTION when the vehicle leaves it, whatever the link does."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from autopilot_rig import flying_rig, produce_setpoints

from drivers.autopilot.client import CommandRejected
from drivers.autopilot.emulator import AutoMode, MainMode
from drivers.autopilot.emulator.geofence import fence_violation
from drivers.autopilot.emulator.mission import FENCE, MissionItem
from pipebotd.config.scenario import Scenario
from tests.waiting import wait_until

pytestmark = pytest.mark.hil

SQUARE_NE = [(-3.0, -3.0), (-3.0, 3.0), (3.0, 3.0), (3.0, -3.0)]
HOME = (37.4109, -6.0017, 10.0)


def _item(command: int, n: float, lat: float, lon: float) -> MissionItem:
    return MissionItem(6, command, 0, 1, n, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 0)


def test_fence_violation_is_px4s_inside_test() -> None:
    d = 3.0 / 111_000  # ~3 m in degrees of latitude (and, roughly, of longitude here)
    square = [
        _item(5001, 4, HOME[0] + a * d, HOME[1] + b * d / 0.794)
        for a, b in ((-1, -1), (-1, 1), (1, 1), (1, -1))
    ]
    assert fence_violation(square, (0.0, 0.0, -1.0), HOME, 0.0, 0.0) is None
    assert fence_violation(square, (4.0, 0.0, -1.0), HOME, 0.0, 0.0) == (
        "outside the inclusion fence"
    )
    assert fence_violation(square, (0.0, 0.0, -5.0), HOME, 0.0, 4.0) == ("more than 4 m above home")
    assert fence_violation([], (0.0, 20.0, -1.0), HOME, 10.0, 0.0) == "more than 10 m from home"
    hole = [_item(5004, 1.0, HOME[0], HOME[1])]  # an exclusion circle of 1 m at home
    assert fence_violation(square + hole, (0.5, 0.0, -1.0), HOME, 0.0, 0.0) == (
        "inside an exclusion zone"
    )
    assert fence_violation(square + hole, (2.0, 0.0, -1.0), HOME, 0.0, 0.0) is None


async def test_the_link_sets_px4s_geofence_and_px4_lands_on_a_breach(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        link, px4 = rig.link, rig.px4
        await link.set_geofence(SQUARE_NE, 4.0, 5)
        assert [(i.command, i.param1) for i in px4.mission.lists[FENCE]] == [(5001, 4.0)] * 4
        assert (px4.params["GF_ACTION"], px4.params["GF_MAX_VER_DIST"]) == (5, 4.0)
        assert rig.events("geofence_set")

        await link.arm()
        await link.takeoff(2.0)
        here = link.position_ned
        assert here is not None
        link.set_position_setpoint_ned(*here, 0.0)
        await link.start_offboard()
        producer = asyncio.create_task(produce_setpoints(link, (*here, 0.0), 20.0))
        try:
            await wait_until(lambda: px4.main_mode == MainMode.OFFBOARD, 5.0)
            # A gust carries the vehicle 5 m east, out of the fence: PX4 lands it there.
            rig.world.vehicle.position_e = rig.world.vehicle.position_e + np.array([5.0, 0.0, 0.0])
            await wait_until(lambda: px4.sub_mode == AutoMode.LAND, 3.0)
            assert any(t.startswith("Geofence violated") for t in px4.statustexts)
            await wait_until(lambda: link.flight_mode == "LAND", 3.0)
            await wait_until(lambda: px4.landed, 15.0)
        finally:
            producer.cancel()


async def test_a_fence_px4_cannot_hold_is_refused(paper_scenario: Scenario, udp_port: int) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        many = [(float(i % 9), float(i // 9)) for i in range(65)]  # PX4 holds 64 fence items
        with pytest.raises(CommandRejected):
            await rig.link.set_geofence(many, 4.0, 5)
        assert rig.px4.mission.lists[FENCE] == []
